"""The mission state machine's phases and its event record.

IDLE → PREFLIGHT → TAKEOFF → COLLECT / TRANSIT → LAND → DONE, plus the safe
states HOLD, RTL and ABORT. Every transition is an :class:`Event`.
"""

from __future__ import annotations

import enum
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

__all__ = ["ALLOWED", "Event", "EventLog", "Phase", "TransitionError"]


class Phase(enum.StrEnum):
    IDLE = "IDLE"
    PREFLIGHT = "PREFLIGHT"
    TAKEOFF = "TAKEOFF"
    COLLECT = "COLLECT"
    TRANSIT = "TRANSIT"
    LAND = "LAND"
    DONE = "DONE"
    HOLD = "HOLD"
    RTL = "RTL"
    ABORT = "ABORT"


_FLYING = {Phase.TAKEOFF, Phase.COLLECT, Phase.TRANSIT, Phase.HOLD}
_SAFE = {Phase.HOLD, Phase.RTL, Phase.LAND, Phase.ABORT}
ALLOWED: dict[Phase, set[Phase]] = {
    Phase.IDLE: {Phase.PREFLIGHT, Phase.ABORT},
    Phase.PREFLIGHT: {Phase.TAKEOFF, Phase.ABORT, Phase.IDLE},
    Phase.TAKEOFF: {Phase.COLLECT, Phase.TRANSIT} | _SAFE,
    Phase.COLLECT: {Phase.TRANSIT, Phase.COLLECT} | _SAFE,
    Phase.TRANSIT: {Phase.COLLECT, Phase.TRANSIT} | _SAFE,
    Phase.HOLD: {Phase.TAKEOFF, Phase.COLLECT, Phase.TRANSIT} | _SAFE,  # resume what was held
    Phase.LAND: {Phase.DONE, Phase.ABORT, Phase.HOLD, Phase.RTL},
    Phase.RTL: {Phase.DONE, Phase.ABORT, Phase.LAND, Phase.HOLD},
    Phase.ABORT: {Phase.DONE, Phase.RTL, Phase.LAND},
    Phase.DONE: set(),
}


class TransitionError(ValueError):
    """A transition the state machine does not allow (a programming error, not a flight event)."""


@dataclass(frozen=True, slots=True)
class Event:
    t_s: float
    kind: str  # "phase", "failsafe", "replan", "link", "command", "sensor", ...
    text: str
    phase: Phase


class EventLog:
    """Phase holder and bounded event history; listeners get every event (logs, MQTT, STATUSTEXT)."""

    def __init__(self, clock: Callable[[], float], *, maxlen: int = 10_000) -> None:
        self._clock = clock
        self.phase = Phase.IDLE
        self.history: deque[Event] = deque(maxlen=maxlen)
        self._listeners: list[Callable[[Event], None]] = []

    def subscribe(self, listener: Callable[[Event], None]) -> None:
        self._listeners.append(listener)

    def emit(self, kind: str, text: str) -> Event:
        ev = Event(self._clock(), kind, text, self.phase)
        self.history.append(ev)
        for listener in self._listeners:
            listener(ev)
        return ev

    def enter(self, phase: Phase, why: str = "") -> Event | None:
        """Move to ``phase`` (no-op when already there); raises TransitionError if not allowed."""
        if phase == self.phase:
            return None
        if phase not in ALLOWED[self.phase]:
            raise TransitionError(f"{self.phase} -> {phase} is not allowed")
        old, self.phase = self.phase, phase
        return self.emit("phase", f"{old} -> {phase}" + (f": {why}" if why else ""))

    @property
    def flying(self) -> bool:
        return self.phase in _FLYING
