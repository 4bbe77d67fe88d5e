"""What the vehicle demonstrably flies: the horizontal speed it keeps up with, judged from its own telemetry.

The autopilot's parameters are not the whole story. A real PX4 SIH quad topped out at 10.6 m/s with
``MPC_XY_VEL_MAX`` at 25; a headwind, a heavy payload or a tired battery lower the top speed further
(our SITL's airframe: :meth:`sitl.dynamics.Airframe.top_speed_mps`, less the headwind). A plan faster than
that is not flown as planned: the autopilot falls further behind its setpoints every second, and the
corridors and the clearance are guaranteed for a flight that does not happen.

So the flight is watched at a few Hz: the measured state (LOCAL_POSITION_NED, at its own time stamp)
against the command at that same time. When, over a whole window, the vehicle falls further behind along
the commanded direction while it is asked to cruise faster than it flies, it has shown its top speed. The
envelope's horizontal speed is then lowered to a share of the speed it flew (the rest is its headroom to
win the lag back), the planner plans within it from then on, and the record has the event. The limit is
only ever lowered, once per window at most, never below :data:`FLOOR_MPS`.

A lag that grows with the commanded *acceleration* alone (a weak vehicle that still reaches its speed) is
not judged here: the plans' accelerations are already held to a share of the tilt limit
(:data:`companion.runtime.envelope.TILT_ACCEL_SHARE`), and such a lag is bounded by the leg's length.
"""

from __future__ import annotations

import asyncio
import collections
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from companion.runtime.control import FlightControl
from companion.runtime.phases import Phase
from companion.runtime.sources import SetpointSource
from companion.runtime.telemetry_view import TelemetryView

__all__ = ["FLOOR_MPS", "LagSample", "SpeedVerdict", "TopSpeedJudge", "TopSpeedWatch", "lag_sample"]

SAMPLE_S = 0.2  # vehicle s between samples
WINDOW_S = 4.0  # vehicle s of samples a verdict needs, all of them against the vehicle
MIN_COVER = 0.9  # share of the window the samples must span (a telemetry gap is no evidence)
LAG_RATE_MPS = 0.15  # the along-track lag grows at least this fast over the window (least squares)...
LAG_MIN_M = 3.0  # ...and ends at least this far behind: beyond the tracking bar (p99 2 m) of a vehicle that keeps up
SHORTFALL_MPS = 0.1  # the command is faster than the vehicle by this much...
SHORTFALL_SHARE = 0.8  # ...in this share of the window's samples
FLOWN_PERCENTILE = 90.0  # the speed shown: this percentile of the window's measured speeds
# The command cruises over the window: its speed spreads by at most this share of its median. A lag that grows
# while the command accelerates is the autopilot's response, bounded by the leg, not a top speed.
CRUISE_SPREAD = 0.15
PLAN_SHARE = 0.85  # the plan keeps this share of the speed shown: the rest wins the lag back
FLOOR_MPS = 1.0  # never plan slower than this on this evidence
MEASURED_AGE_MAX_S = 0.5  # vehicle s: an older LOCAL_POSITION_NED (or one stamped this far ahead) is not a sample
HOLD_OFF_S = 2.0 * WINDOW_S  # vehicle s after a verdict before the next window starts: the lowered plans fly first
# The phases in which the plan flies the mission (the climb and the landing are the autopilot's own speeds).
_JUDGED = {Phase.COLLECT, Phase.TRANSIT}


@dataclass(frozen=True, slots=True)
class LagSample:
    """The command against the vehicle at one measurement's time (mission frame, horizontal)."""

    t_s: float
    commanded_mps: float  # |v_cmd| horizontal
    flown_mps: float  # |v_measured| horizontal
    lag_m: float  # (p_cmd − p_measured) along the commanded direction: positive when the vehicle is behind


@dataclass(frozen=True, slots=True)
class SpeedVerdict:
    """The vehicle showed it does not fly faster than ``flown_mps`` while ``commanded_mps`` was asked."""

    flown_mps: float
    commanded_mps: float  # the window's median command
    lag_m: float  # the lag at the window's end
    lag_rate_mps: float
    window_s: float

    @property
    def plan_mps(self) -> float:
        """The horizontal speed to plan within from now on."""
        return max(FLOOR_MPS, PLAN_SHARE * self.flown_mps)

    def describe(self) -> str:
        return (f"the vehicle flies at most {self.flown_mps:.1f} m/s where {self.commanded_mps:.1f} m/s is asked "
                f"(falling behind by {self.lag_rate_mps:.1f} m/s, {self.lag_m:.1f} m behind after "
                f"{self.window_s:.0f} s)")


class TopSpeedJudge:
    """The verdict from a stream of :class:`LagSample` (pure: no clock, no I/O)."""

    def __init__(self) -> None:
        self._window: collections.deque[LagSample] = collections.deque()

    def reset(self) -> None:
        """Forget the evidence (a new envelope is being flown, or the vehicle is not ours to judge)."""
        self._window.clear()

    def add(self, s: LagSample) -> SpeedVerdict | None:
        """Add one sample; a verdict when the window now shows the vehicle failing to keep up (the window
        is then emptied: the next verdict needs a whole new window)."""
        if self._window and s.t_s <= self._window[-1].t_s:
            return None  # the same measurement again, or a clock that stepped back
        self._window.append(s)
        while self._window and s.t_s - self._window[0].t_s > WINDOW_S:
            self._window.popleft()
        verdict = self._judge()
        if verdict is not None:
            self._window.clear()
        return verdict

    def _judge(self) -> SpeedVerdict | None:
        w = list(self._window)
        if len(w) < 3:
            return None
        span = w[-1].t_s - w[0].t_s
        if span < MIN_COVER * WINDOW_S:
            return None
        t = np.array([x.t_s for x in w])
        lag = np.array([x.lag_m for x in w])
        cmd = np.array([x.commanded_mps for x in w])
        flown = np.array([x.flown_mps for x in w])
        if lag[-1] < LAG_MIN_M:
            return None
        rate = float(np.polyfit(t - t[0], lag, 1)[0])
        if rate < LAG_RATE_MPS:
            return None
        asked = float(np.median(cmd))
        if float(np.max(cmd) - np.min(cmd)) > CRUISE_SPREAD * asked:
            return None
        top = float(np.percentile(flown, FLOWN_PERCENTILE))
        if float(np.mean(cmd >= flown + SHORTFALL_MPS)) < SHORTFALL_SHARE or top > asked - SHORTFALL_MPS:
            return None
        return SpeedVerdict(flown_mps=top, commanded_mps=asked, lag_m=float(lag[-1]), lag_rate_mps=rate,
                            window_s=span)


class _Clock(Protocol):
    def now(self) -> float: ...
    def wall_s(self, vehicle_s: float) -> float: ...


class _Stream(Protocol):
    @property
    def enabled(self) -> bool: ...
    @property
    def source(self) -> SetpointSource | None: ...


def lag_sample(t_s: float, p_measured: np.ndarray, v_measured: np.ndarray,
               p_cmd: np.ndarray, v_cmd: np.ndarray) -> LagSample:  # fmt: skip
    """The horizontal lag of the measured state behind the command (both at ``t_s``)."""
    v_c = np.asarray(v_cmd, dtype=float)[:2]
    speed = math.hypot(*v_c)
    offset = np.asarray(p_cmd, dtype=float)[:2] - np.asarray(p_measured, dtype=float)[:2]
    along = float(offset @ v_c) / speed if speed > 1e-6 else 0.0
    return LagSample(t_s, speed, math.hypot(*np.asarray(v_measured, dtype=float)[:2]), along)


class TopSpeedWatch:
    """Samples the flight and tells ``on_verdict`` when the vehicle shows a lower top speed than planned.

    Judged only while the mission is flown on our setpoints (COLLECT, TRANSIT; in control); the evidence is
    dropped whenever that stops, and after each verdict, which is followed by HOLD_OFF_S without samples:
    the next verdict is about the plans made within the lowered limit.
    """

    def __init__(self, *, clock: _Clock, control: FlightControl, view: TelemetryView, stream: _Stream,
                 on_verdict: Callable[[SpeedVerdict], object]) -> None:
        self._clock = clock
        self._control = control
        self._view = view
        self._stream = stream
        self._on_verdict = on_verdict
        self.judge = TopSpeedJudge()
        self._quiet_until_s = -math.inf  # vehicle s: no samples before (the plans after a verdict fly first)

    async def run(self) -> None:
        while True:
            await asyncio.sleep(self._clock.wall_s(SAMPLE_S))
            self.sample()

    def sample(self) -> None:
        """One sample (and maybe a verdict) from the latest measurement."""
        src = self._stream.source
        if (self._control.phase not in _JUDGED or not self._control.in_control or not self._stream.enabled
                or src is None):
            self.judge.reset()
            return
        meas = self._view.measured_state()
        stamp = getattr(self._view.latest("LOCAL_POSITION_NED"), "time_boot_ms", None)
        if meas is None or not isinstance(stamp, int):
            return
        t = stamp / 1000.0  # the measurement's own time: the command is read there, not now
        if abs(meas.t_s - t) > MEASURED_AGE_MAX_S or t < self._quiet_until_s:
            return
        p_cmd, v_cmd, _ = src.at(t)
        verdict = self.judge.add(lag_sample(t, meas.p, meas.v, np.asarray(p_cmd), np.asarray(v_cmd)))
        if verdict is not None:
            self._quiet_until_s = t + HOLD_OFF_S
            self._on_verdict(verdict)
