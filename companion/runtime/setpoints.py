"""The setpoint stream: SET_POSITION_TARGET_LOCAL_NED at a steady rate, never waiting for the planner.

The streamer evaluates whatever *source* is current (a trajectory's B-spline or
a hold point; :mod:`companion.runtime.sources`) at the runtime clock's time, passes the result through the final
guard, converts mission frame -> the vehicle's local NED (one place:
:class:`uavdc.frames.FrameMap`) and sends position + velocity +
acceleration with yaw along the velocity (type_mask 2048: ignore yaw rate,
docs/mavlink.md). Swapping the source is an attribute assignment on the event loop, so
a new trajectory takes effect on the next tick with no jump (the planner starts
each trajectory from the state the old one commands at its start time).

The streamer keeps a record of its own gaps (vehicle time between two setpoints while
enabled, :class:`StreamGap`): an autopilot that leaves OFFBOARD right after one of ours
of about its offboard-loss timeout fell back because of *us*, not because of a pilot
(:mod:`companion.runtime.failsafes`). Nothing heavy runs on the event loop beside it
(measured: every other callback of a flight takes at most a few ms of CPU; the planner
is a separate, lower-priority process), so its gaps are the CPU the machine gave us.

A stream loop that comes back more than ``FREEZE_WALL_S`` late was frozen with its process
(stopped, or the whole host descheduled). The vehicle's clock may have paused with it (a
simulator on the same host), so the time the runtime clock extrapolates is not to be trusted
until it has heard the vehicle again: the stream tells the clock (:class:`ClockResync`) and,
until the clock has settled (``RESYNC_HOLD_MAX_WALL_S`` at most), sends its last setpoint
again, as it was (the autopilot keeps a live stream and a command it already had), rather
than one evaluated seconds ahead of the vehicle.
"""

from __future__ import annotations

import asyncio
import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from companion.runtime.guard import SetpointGuard
from companion.runtime.sources import HandoverSource, HoldSource, SetpointSource, SplineSource, Vec3
from uavdc.dialect import uavdc as mavlink
from uavdc.frames import FrameMap

# The source classes live in companion.runtime.sources; they are re-exported here for the modules
# that import them with the streamer.
__all__ = [
    "TYPE_MASK_POS_VEL_ACC_YAW",
    "HandoverSource",
    "HoldSource",
    "SetpointSource",
    "SetpointStreamer",
    "SplineSource",
    "StreamGap",
]

# docs/mavlink.md: position + velocity + acceleration with yaw; ignore yaw rate (bit 11).
TYPE_MASK_POS_VEL_ACC_YAW = 2048
GAP_RECORD_S = 0.2  # vehicle s between two setpoints (10 ticks at 50 Hz) worth remembering as a gap
GAPS_KEPT = 512
FREEZE_WALL_S = 0.1  # wall s: a stream loop back this late was frozen with its process
RESYNC_HOLD_MAX_WALL_S = 0.5  # wall s the stream holds its last setpoint at most after a freeze


@dataclass(frozen=True, slots=True)
class StreamGap:
    """A stretch without setpoints while streaming: it ended at ``end_t_s`` after ``length_s`` (vehicle s)."""

    end_t_s: float
    length_s: float


@dataclass(slots=True)
class Commanded:
    """The last setpoint sent (mission frame), for the replanner's start state."""

    t_s: float
    p: Vec3
    v: Vec3
    a: Vec3
    yaw_rad: float


class ClockResync(Protocol):
    """The runtime clock's side of a freeze (:class:`~companion.runtime.clock.VehicleClock`)."""

    def expect_resync(self) -> None: ...
    @property
    def settled(self) -> bool: ...


class Sender(Protocol):
    @property
    def mav(self) -> Any: ...
    async def send(self, msg: Any) -> None: ...


class SetpointStreamer:
    """Streams the current source at ``rate_hz`` of runtime time (``time_scale`` x faster in wall time).

    ``clock`` returns runtime seconds (vehicle time); each setpoint is evaluated at
    it and stamped with that same time in ms (``boot_ms``, the clock's time_boot_ms,
    is no longer read for stamps). ``on_guard`` is told why a setpoint was refused (the
    runtime decides what to do; the streamer holds the last safe point meanwhile).
    """

    def __init__(
        self,
        link: Sender,
        target: tuple[int, int],
        guard: SetpointGuard,
        frame_map: FrameMap,
        *,
        clock: Callable[[], float],
        boot_ms: Callable[[], int],
        rate_hz: float,
        time_scale: float = 1.0,
        on_guard: Callable[[str], None] | None = None,
        interval_window: int = 200_000,
        vehicle_position: Callable[[], Vec3 | None] | None = None,
        resync: ClockResync | None = None,
    ) -> None:
        self._link = link
        self._target = target
        self._guard = guard
        self.frame_map = frame_map
        self._clock = clock
        self._boot_ms = boot_ms
        self._period_wall_s = 1.0 / (rate_hz * time_scale)
        self._resync = resync
        self.freezes = 0  # times the stream loop came back frozen
        self._on_guard = on_guard
        # Where the vehicle is (mission frame), for the guard's check of the way to the setpoint.
        self._vehicle_position = vehicle_position
        self.source: SetpointSource | None = None
        self._enabled = False
        self.commanded: Commanded | None = None
        self.last_sent_t_s: float | None = None  # vehicle s of the last setpoint since the stream was enabled
        self._gaps: deque[StreamGap] = deque(maxlen=GAPS_KEPT)
        self.sent = 0
        self.refused = 0
        self.intervals_ms: deque[float] = deque(maxlen=interval_window)  # wall-clock gaps between sends
        self._last_send_wall: float | None = None
        self._yaw = 0.0

    @property
    def enabled(self) -> bool:
        return self._enabled

    @enabled.setter
    def enabled(self, on: bool) -> None:
        if on and not self._enabled:
            self.last_sent_t_s = None  # a pause we chose is no gap: the record starts again at the next send
        self._enabled = on

    def set_source(self, source: SetpointSource) -> None:
        self.source = source

    def gaps_since(self, t_s: float) -> list[StreamGap]:
        """Gaps that ended at or after ``t_s`` (vehicle s), oldest first."""
        return [g for g in self._gaps if g.end_t_s >= t_s]

    def longest_gap_s(self, since_t_s: float, now_t_s: float) -> float:
        """Our longest gap that ended at or after ``since_t_s``, or is still going on now (vehicle s; 0: none)."""
        longest = max((g.length_s for g in self._gaps if g.end_t_s >= since_t_s), default=0.0)
        if self._enabled and self.last_sent_t_s is not None:
            longest = max(longest, now_t_s - self.last_sent_t_s)
        return longest

    async def run(self) -> None:
        """The stream loop: absolute deadlines so the rate does not drift; skips ticks it missed."""
        loop = asyncio.get_running_loop()
        next_t = loop.time()
        hold_until: float | None = None  # wall s: after a freeze, the last setpoint again until the clock settles
        while True:
            now = loop.time()
            if now - next_t > FREEZE_WALL_S and self._resync is not None:
                self.freezes += 1
                self._resync.expect_resync()
                hold_until = now + RESYNC_HOLD_MAX_WALL_S
            if hold_until is not None and (self._resync is None or self._resync.settled or now >= hold_until):
                hold_until = None
            if self.enabled and self.source is not None:
                last = self.commanded
                if hold_until is None or last is None or self.last_sent_t_s is None:
                    await self._tick(now)
                else:
                    await self._send(last.t_s, last.p, last.v, last.a, now)
            next_t += self._period_wall_s
            now = loop.time()
            if next_t < now:  # late (a long GC pause or an overloaded machine): resynchronise, no burst
                next_t = now + self._period_wall_s
            await asyncio.sleep(next_t - now)

    async def _tick(self, wall_s: float) -> None:
        assert self.source is not None
        t = self._clock()
        if self.last_sent_t_s is not None and t < self.last_sent_t_s:
            # The clock stepped back (a pause of the vehicle's clock, judged after a freeze): stamps stay in order,
            # and the stream holds at its last time until the vehicle's time has caught up with it.
            t = self.last_sent_t_s
        try:
            p, v, a = self.source.at(t)
        except Exception as exc:  # a broken source must not stop the stream: hold instead
            self._refuse(f"setpoint source failed: {exc}")
            return
        reason = self._guard.violation(p, v, a, near_ground_ok=self.source.near_ground_ok)
        if reason is not None:
            self._refuse(reason)
            return
        here = self._vehicle_position() if self._vehicle_position is not None else None
        if here is not None:
            reason = self._guard.path_violation(here, p)
            if reason is not None:
                # Stop where the vehicle is: the last setpoint may lie beyond the obstacle too.
                self._refuse(reason, hold_at=here)
                return
        await self._send(t, p, v, a, wall_s)

    def _refuse(self, reason: str, *, hold_at: Vec3 | None = None) -> None:
        self.refused += 1
        last = self.commanded
        # Hold the last point that passed the guard, so the vehicle stops rather than flies on.
        ground_ok = self.source.near_ground_ok if self.source is not None else False
        point = hold_at if hold_at is not None else (last.p if last is not None else None)
        if point is not None:
            point = self._guard.hold_point(point, near_ground_ok=ground_ok)
        self.source = HoldSource(point, near_ground_ok=ground_ok) if point is not None else None
        if self._on_guard is not None:
            self._on_guard(reason)

    async def _send(self, t: float, p: Vec3, v: Vec3, a: Vec3, wall_s: float) -> None:
        if math.hypot(v[0], v[1]) > 1.0:
            self._yaw = math.atan2(v[1], v[0])  # yaw along the horizontal velocity (north = 0, east = +pi/2)
        ned = self.frame_map.ned_from_mission(p)
        vn = self.frame_map.ned_vector_from_mission(v)
        an = self.frame_map.ned_vector_from_mission(a)
        if not (np.all(np.isfinite(ned)) and np.all(np.isfinite(vn)) and np.all(np.isfinite(an))):
            # The guard judged the mission frame; a broken frame map (bad vehicle origin) must not leak NaNs.
            self._refuse("non-finite setpoint in the vehicle frame")
            return
        # Stamped with the time it was evaluated at, not read again: a pause between the two (a GC, the process
        # descheduled on a busy machine, times the speed-up) made the record's stamp and position disagree.
        msg = self._link.mav.set_position_target_local_ned_encode(
            max(0, int(t * 1000.0)) & 0xFFFFFFFF, self._target[0], self._target[1], mavlink.MAV_FRAME_LOCAL_NED,
            TYPE_MASK_POS_VEL_ACC_YAW,
            float(ned[0]), float(ned[1]), float(ned[2]),
            float(vn[0]), float(vn[1]), float(vn[2]),
            float(an[0]), float(an[1]), float(an[2]),
            self._yaw, 0.0,
        )
        await self._link.send(msg)
        self.sent += 1
        if self._last_send_wall is not None:
            self.intervals_ms.append((wall_s - self._last_send_wall) * 1e3)
        self._last_send_wall = wall_s
        if self.last_sent_t_s is not None and t - self.last_sent_t_s > GAP_RECORD_S:
            self._gaps.append(StreamGap(end_t_s=t, length_s=t - self.last_sent_t_s))
        self.last_sent_t_s = t
        self.commanded = Commanded(t, p, v, a, self._yaw)

    def interval_stats_ms(self) -> dict[str, float | None]:
        """p50/p99/max of the send intervals; None each when nothing was sent (summary.json is strict JSON)."""
        if not self.intervals_ms:
            return {"p50": None, "p99": None, "max": None}
        arr = np.fromiter(self.intervals_ms, dtype=float)
        return {"p50": float(np.percentile(arr, 50)), "p99": float(np.percentile(arr, 99)), "max": float(arr.max())}
