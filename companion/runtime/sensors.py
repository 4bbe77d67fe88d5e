"""The sensor nodes of one flight: bits received, and which SNs the planner is asked to serve.

An SN is *skipped* as soon as a replan finds no corridor for it (unservable now), *taken
back* after SERVABLE_AGAIN_REPLANS replans in a row found one, and *given up* for the
rest of the flight when its corridor keeps coming back and vanishing (MAX_TAKE_BACKS
returns that brought no data), at the mission time limit, or after waiting
UNSERVABLE_WAIT_S at the goal. Everything but :meth:`SensorService.run` is pure: it
needs no link, so the policy is tested on its own.
"""

from __future__ import annotations

import asyncio
import enum
import math
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from companion.link.connection import MavConnection
from companion.planning.types import Corridor, Unservable
from companion.runtime.phases import EventLog
from uavdc.errors import LinkLost
from uavdc.mission import Mission

__all__ = ["MAX_TAKE_BACKS", "SERVABLE_AGAIN_REPLANS", "UNSERVABLE_WAIT_S", "SensorService", "Shortfall",
           "ShortfallKind"]

# A skipped SN is taken back after this many replans in a row found a corridor for it.
SERVABLE_AGAIN_REPLANS = 3
# An SN whose corridor comes back this often and vanishes again before any data came in is given up:
# a jammer hovering at the edge of its range would otherwise send the vehicle back and forth until the
# mission time limit. A return that collected data does not count (a jammer sweeping past the SN).
MAX_TAKE_BACKS = 3
# At the goal, wait this long (vehicle s) for SNs that still miss data but are unservable now.
UNSERVABLE_WAIT_S = 60.0
# SENSOR_LINK's bits_received is a uint32 on the wire: anything beyond is garbage.
_MAX_BITS = 2.0**32


class ShortfallKind(enum.Enum):
    """Why an SN ended the flight short of its data."""

    UNSERVABLE = "the radio model shows it unservable"  # its last replan found no corridor (Algorithm 1)
    FLICKERING = "its corridor kept vanishing"  # given up after MAX_TAKE_BACKS returns without data
    TIME_LIMIT = "the mission time limit"  # given up when the time ran out (corridor or not at that moment)
    NO_READINGS = "no SENSOR_LINK reading ever arrived from it"  # the data radio is silent: nothing is known

    @property
    def verified(self) -> bool:
        """A shortfall the radio model explains; only these let a flight count as completed."""
        return self in (ShortfallKind.UNSERVABLE, ShortfallKind.FLICKERING)


@dataclass(frozen=True, slots=True)
class Shortfall:
    """An SN that ended the flight with less than its data: how much less, and why."""

    index: int
    sensor_id: str
    bits_short: float
    kind: ShortfallKind
    reason: str

    def describe(self) -> str:
        return f"{self.sensor_id} {self.bits_short / 1e3:.0f} kbit short ({self.kind.value}: {self.reason})"


class SensorService:
    """Bits per SN (from SENSOR_LINK) and the skip / take-back / give-up policy; events go to ``events``."""

    def __init__(self, mission: Mission, events: EventLog) -> None:
        self._mission = mission
        self._events = events
        self.bits_required = np.array([s.data_bits for s in mission.sensors], dtype=float)
        self.bits_received = np.zeros(len(mission.sensors))
        self._unservable: dict[int, str] = {}
        self._corridor_streak: dict[int, int] = {}
        self._taken_back: dict[int, int] = {}  # how often each SN became servable again without progress
        self._bits_at_return: dict[int, float] = {}  # bits received from each SN when it was last taken back
        self._given_up: dict[int, ShortfallKind] = {}  # SNs skipped for good, and why
        self._heard: set[int] = set()  # SNs the data radio has reported on at least once
        self._goal_wait_since: float | None = None

    # -- what the link reports --------------------------------------------------------------------------

    def receive(self, sensor_id: int, bits: float) -> None:
        """One SENSOR_LINK report: the SN's cumulative bits (never lowered; absurd reports are ignored)."""
        i = int(sensor_id)
        if 0 <= i < len(self.bits_received) and math.isfinite(bits) and bits >= 0:
            self.bits_received[i] = max(self.bits_received[i], min(bits, _MAX_BITS))
            self._heard.add(i)

    @property
    def heard_any(self) -> bool:
        """Whether the data radio has reported on any SN yet."""
        return bool(self._heard)

    async def run(self, link: MavConnection, wall_s: Callable[[float], float]) -> None:
        """Follow SENSOR_LINK on ``link``; ``wall_s`` turns vehicle seconds into wall seconds."""
        while True:
            try:
                async for rx in link.messages("SENSOR_LINK"):
                    self.receive(rx.sensor_id, float(rx.bits_received))
            except LinkLost:
                await asyncio.sleep(wall_s(0.5))

    # -- what the planner is asked for ------------------------------------------------------------------

    @property
    def unservable(self) -> Mapping[int, str]:
        """SNs skipped now (or given up), with the reason."""
        return self._unservable

    def given_up(self, i: int) -> bool:
        return i in self._given_up

    def bits_remaining(self) -> np.ndarray:
        return np.maximum(self.bits_required - self.bits_received, 0.0)

    def planner_bits(self) -> np.ndarray:
        """Data still missing, with SNs that are unservable now left out (skipped, not demanded)."""
        bits = self.bits_remaining()
        bits[list(self._unservable)] = 0.0
        return bits

    def note_corridors(self, corridors: Iterable[Corridor | Unservable]) -> bool:
        """Track which SNs have no corridor in a replan's result; True when that set changed.

        An SN is skipped as soon as a replan finds no corridor for it, and taken back only after
        SERVABLE_AGAIN_REPLANS replans in a row found one: a corridor that flickers with the jammer
        estimates must not make the vehicle turn back and forth between targets.
        """
        changed = False
        rem = self.bits_remaining()
        for c in corridors:
            i = c.sensor_index
            if isinstance(c, Unservable) and rem[i] > 0 and i not in self._given_up:
                self._corridor_streak[i] = 0
                if i not in self._unservable:
                    self._events.emit("sensor", f"{c.sensor_id} unservable: {c.reason}; skipping it for now")
                    changed = True
                self._unservable[i] = c.reason
            elif isinstance(c, Corridor) and i in self._unservable and i not in self._given_up:
                self._corridor_streak[i] = self._corridor_streak.get(i, 0) + 1
                if self._corridor_streak[i] >= SERVABLE_AGAIN_REPLANS:
                    got = float(self.bits_received[i])
                    # The last return paid off if it brought at least one slot's worth at r_th.
                    progress = self._mission.radio.min_rate_bps * self._mission.planner.slot_s
                    if i in self._bits_at_return and got - self._bits_at_return[i] < progress:
                        self._taken_back[i] = self._taken_back.get(i, 0) + 1
                    if self._taken_back.get(i, 0) >= MAX_TAKE_BACKS:
                        self.give_up(i, f"its corridor vanished again after {MAX_TAKE_BACKS} returns without data",
                                     kind=ShortfallKind.FLICKERING)
                        continue
                    self._bits_at_return[i] = got
                    self._events.emit("sensor", f"{c.sensor_id} servable again")
                    del self._unservable[i]
                    changed = True
        return changed

    def give_up(self, i: int, why: str, *, kind: ShortfallKind = ShortfallKind.TIME_LIMIT) -> None:
        """Skip SN i for the rest of the flight (reported in the outcome with ``why``)."""
        # Out of time is out of time, even if the last replan happened to find no corridor for the SN: an
        # SN that is really unservable is skipped by the plans and waited for at the goal (settle_at_goal)
        # well before the limit, while a corridor missing at that one moment may be an estimate's doing.
        if i in self._given_up:
            return
        self._given_up[i] = kind
        self._unservable[i] = f"given up: {why}"
        self._events.emit("sensor", f"giving up on {self._mission.sensors[i].id}: {why}")

    def give_up_missing(self, why: str) -> None:
        """Give up every SN still missing data (the mission time limit)."""
        for i, r in enumerate(self.bits_remaining()):
            if r > 0:
                self.give_up(i, why)

    def settle_at_goal(self, at_goal: bool, now_s: float) -> bool:
        """Algorithm 5's stop, as far as the SNs go: at the goal and no SN left that could still be served.

        SNs still missing data but unservable now are waited for at the goal for UNSERVABLE_WAIT_S
        (a moving jammer may clear), then given up and reported.
        """
        missing = [i for i, r in enumerate(self.bits_remaining()) if r > 0 and i not in self._given_up]
        if not at_goal or any(i not in self._unservable for i in missing):
            self._goal_wait_since = None
            return False
        if not missing:
            return True
        if self._goal_wait_since is None:
            self._goal_wait_since = now_s
            names = ", ".join(self._mission.sensors[i].id for i in missing)
            self._events.emit("sensor", f"at the goal; waiting up to {UNSERVABLE_WAIT_S:.0f} s for {names}")
        if now_s - self._goal_wait_since >= UNSERVABLE_WAIT_S:
            names = ", ".join(self._mission.sensors[i].id for i in missing)
            self._events.emit("sensor", f"giving up on {names}: still unservable")
            return True
        return False

    def shortfalls(self) -> list[Shortfall]:
        """Every SN short of its data at the end of the flight, with why (see :class:`ShortfallKind`)."""
        out: list[Shortfall] = []
        for i, short in enumerate(self.bits_remaining()):
            if short <= 0:
                continue
            reason = self._unservable.get(i, "no reason")
            if i not in self._heard:
                kind = ShortfallKind.NO_READINGS
            elif i in self._given_up:
                kind = self._given_up[i]
            elif i in self._unservable:
                kind = ShortfallKind.UNSERVABLE
            else:
                kind, reason = ShortfallKind.TIME_LIMIT, "the flight ended with its corridor still open"
            out.append(Shortfall(i, self._mission.sensors[i].id, float(short), kind, reason))
        return out

    def outcome_rows(self) -> list[dict[str, Any]]:
        """Per SN, what the flight got: the rows of ``FlightOutcome.sensors`` and ``summary.json``."""
        return [{"id": s.id, "servable": i not in self._unservable, "reason": self._unservable.get(i),
                 "bits_required": s.data_bits, "bits_collected": float(self.bits_received[i])}
                for i, s in enumerate(self._mission.sensors)]
