"""Jammer tracking from JAMMER_BEARING messages: see :mod:`companion.estimation.tracker`."""

from companion.estimation.config import TrackerConfig
from companion.estimation.tracker import JammerTracker, TrackerCounters, TrackStatus

__all__ = ["JammerTracker", "TrackStatus", "TrackerConfig", "TrackerCounters"]
