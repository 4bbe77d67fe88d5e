"""Jammer tracking from JAMMER_BEARING messages: see :mod:`companion.estimation.tracker`."""

from companion.estimation.config import TrackerConfig
from companion.estimation.tracker import JammerTracker, TrackerCounters, TrackInfo, TrackStatus

__all__ = ["JammerTracker", "TrackInfo", "TrackStatus", "TrackerConfig", "TrackerCounters"]
