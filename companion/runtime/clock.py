"""The runtime's time base: vehicle seconds, synchronised to the autopilot's time_boot_ms.

Everything the companion plans and logs is in vehicle time (the autopilot's
seconds since boot) so the planner log lines up with the tlog's SENSOR_LINK and
JAMMER_BEARING stamps. Between autopilot messages the clock runs on the local
monotonic clock at the vehicle clock's *measured* rate: ``time_scale`` (1 on a
real vehicle, the speedup of a SITL) until enough stamps have arrived, then the
slope of the stamps over the last ``RATE_WINDOW_S`` of wall time. A SITL asked
for K× that falls behind on a loaded machine runs slower than K×; a clock that
assumed K× would run ahead of the vehicle and stamp setpoints seconds into its
future (seen: up to 22 s at 10× under load). Along that slope the offset keeps
the smallest transport delay seen in the window (the largest offset), the clock
never runs backwards, and it is reset when the vehicle's clock jumps (a reboot).

A vehicle clock can also *pause*: a simulator paused for a host that froze (ours included)
sends, once it runs again, stamps that lie a whole pause behind the estimate, while the
window's older stamps still say the clock ran on; setpoints stamped by that estimate would
lie seconds ahead of the vehicle (at 10×, a 0.3 s freeze is 3 s). So after a silence of
``SILENCE_WALL_S`` without stamps, or when told that this process was frozen
(:meth:`VehicleClock.expect_resync`), the stamps of the next ``SLIP_SETTLE_WALL_S`` (at least
``SLIP_SETTLE_STAMPS`` of them) are judged alone: when even the fastest of them lies more than
``SLIP_MIN_WALL_S`` of wall time behind the estimate, the vehicle's clock slipped, and the
estimate starts again from them (the rate kept; this once it may step back). Stamps read late
from a queue that built up while only this process was frozen, or sent in one burst by a
simulator catching up, do not slip it: they come faster than the clock runs
(``SLIP_MAX_PACE``), so they are passed over, and the stamps after them are on time.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable

__all__ = ["VehicleClock"]

# A vehicle clock this far (vehicle s, times the speedup) from the local estimate means a reboot or a jump.
RESYNC_JUMP_S = 5.0
# Wall seconds of stamps the rate is measured over, and the least span that gives a rate at all.
RATE_WINDOW_S = 2.0
RATE_MIN_SPAN_S = 0.5
RATE_END_SHARE = 0.25  # the rate's end points: the fastest-travelled stamp of each end of the window this wide
# The measured rate is trusted within these multiples of the nominal one (a frozen or racing clock is a fault).
RATE_BOUNDS = (0.02, 1.5)
REFIT_EVERY = 8  # stamps between full refits of the window (in between, a stamp can only tighten the offset)
# A pause of the vehicle's clock (module docstring): stamps after a silence this long (wall s) are judged alone,
# this many of them, and a slip is their fastest lying this far behind the estimate (wall s, times the rate).
SILENCE_WALL_S = 0.1
SLIP_SETTLE_WALL_S = 0.02
SLIP_SETTLE_STAMPS = 3
SLIP_MIN_WALL_S = 0.02
SLIP_MAX_PACE = 2.0  # stamps judged advance at most this many times the clock's rate (faster: a queue drained)
SLIP_SETTLE_MAX_WALL_S = 0.5  # wall s after which stamps that never came at the clock's pace end the judging


class VehicleClock:
    def __init__(self, *, time_scale: float = 1.0, monotonic: Callable[[], float] = time.monotonic) -> None:
        if time_scale <= 0:
            raise ValueError("time_scale must be > 0")
        self.time_scale = time_scale
        self._mono = monotonic
        self._t0 = monotonic()
        self._stamps: deque[tuple[float, float]] = deque()  # (wall s since t0, vehicle s)
        self._rate = time_scale  # vehicle s per wall s
        self._offset: float | None = None  # vehicle s at wall 0 along the current rate
        self._last_now = float("-inf")
        self._since_fit = 0
        self.resyncs = 0
        self.slips = 0
        self._settling: list[tuple[float, float]] | None = None  # stamps since a silence, until judged
        self._settling_since = 0.0  # wall s the judging began
        self._resync_expected = False  # told this process was frozen: the next stamps are judged alone

    def local_s(self) -> float:
        """Scaled seconds since this clock was made (nominal rate)."""
        return (self._mono() - self._t0) * self.time_scale

    @property
    def rate(self) -> float:
        """Vehicle seconds per wall second, as measured (``time_scale`` until measured)."""
        return self._rate

    def now(self) -> float:
        """Vehicle seconds (local scaled time until the first sync); never decreases between resyncs."""
        wall = self._mono() - self._t0
        if self._offset is None:
            return wall * self.time_scale
        t = self._offset + self._rate * wall
        if t < self._last_now:
            return self._last_now
        self._last_now = t
        return t

    @property
    def synced(self) -> bool:
        return self._offset is not None

    @property
    def settled(self) -> bool:
        """False while stamps after a silence or a freeze are still being judged (module docstring)."""
        return self._settling is None and not self._resync_expected

    def expect_resync(self) -> None:
        """This process was frozen (a stream loop came back late): judge the next stamps alone, as after a silence."""
        if self._offset is not None:
            self._resync_expected = True

    def observe_boot_ms(self, time_boot_ms: int) -> None:
        """Feed a time_boot_ms stamp from the autopilot as it arrives."""
        wall = self._mono() - self._t0
        vehicle = time_boot_ms / 1000.0
        if self._offset is not None:
            predicted = self._offset + self._rate * wall
            if abs(vehicle - predicted) > RESYNC_JUMP_S * max(1.0, self.time_scale):
                self.resyncs += 1
                self._reset()
            elif self._settling is None and (self._resync_expected or wall - self._stamps[-1][0] > SILENCE_WALL_S):
                self._settling, self._settling_since = [], wall
            self._resync_expected = False
        self._stamps.append((wall, vehicle))
        while self._stamps and wall - self._stamps[0][0] > RATE_WINDOW_S:
            self._stamps.popleft()
        if self._settling is not None:
            self._settling.append((wall, vehicle))
            assert self._offset is not None  # settling starts only on a synced clock, a reset ends it
            # A stamp ahead of the estimate is taken at once (the clock is never behind a stamp); no refit
            # meanwhile: the window spans the silence, and its slope would count a pause as a rate.
            self._offset = max(self._offset, vehicle - self._rate * wall)
            # Stamps that come faster than the clock runs are a queue being drained (it built up while this
            # process was frozen, its newest datagrams perhaps dropped by a full socket): they are judged by
            # what comes after them, at the clock's own pace.
            pace = self._pace(self._settling)
            while len(self._settling) > SLIP_SETTLE_STAMPS and pace > SLIP_MAX_PACE:
                self._settling.pop(0)
                pace = self._pace(self._settling)
            span_s = wall - self._settling[0][0]
            if len(self._settling) >= SLIP_SETTLE_STAMPS and span_s >= SLIP_SETTLE_WALL_S and pace <= SLIP_MAX_PACE:
                self._judge_slip(self._settling)
            elif wall - self._settling_since > SLIP_SETTLE_MAX_WALL_S:
                # Never at the clock's pace (a rate estimate far off): no slip judged, the clock refits instead.
                self._settling = None
            return
        self._since_fit += 1
        if self._offset is None or self._since_fit >= REFIT_EVERY:
            self._fit()
        else:
            self._offset = max(self._offset, vehicle - self._rate * wall)

    def _pace(self, stamps: list[tuple[float, float]]) -> float:
        """How fast ``stamps`` advance against the wall, as a multiple of the clock's rate (inf: all at once)."""
        wall_s = stamps[-1][0] - stamps[0][0]
        vehicle_s = max(v for _, v in stamps) - min(v for _, v in stamps)
        return math.inf if wall_s <= 0.0 else vehicle_s / (wall_s * self._rate)

    def _judge_slip(self, after: list[tuple[float, float]]) -> None:
        """The stamps since a silence: a slip when even the fastest lies behind the estimate (module docstring)."""
        self._settling = None
        assert self._offset is not None
        fastest = max(v - self._rate * w for w, v in after)
        if self._offset - fastest > SLIP_MIN_WALL_S * self._rate:
            self.slips += 1
            self._stamps = deque(after)
            self._offset = fastest
            self._since_fit = 0
            self._last_now = float("-inf")  # the one step back: the vehicle's time did not pass
        else:
            self._offset = max(self._offset, fastest)

    def _reset(self) -> None:
        self._stamps.clear()
        self._settling = None
        self._since_fit = 0
        self._offset = None
        self._rate = self.time_scale
        self._last_now = float("-inf")

    def _fit(self) -> None:
        """Rate from the fastest-travelled stamp (the largest stamp − rate·wall) of the window's first and of its
        last RATE_END_SHARE; offset from the fastest-travelled stamp of the whole window.

        Not the window's first and last stamps: one of them may have travelled slowly, read late from a queue
        that built up while this process was frozen, and a rate fitted to it ran 17 % fast for two seconds."""
        self._since_fit = 0
        stamps = self._stamps
        w0, w1 = stamps[0][0], stamps[-1][0]
        if w1 - w0 >= RATE_MIN_SPAN_S:
            edge, rate = RATE_END_SHARE * (w1 - w0), self._rate
            wa, va = max((s for s in stamps if s[0] <= w0 + edge), key=lambda s: s[1] - rate * s[0])
            wb, vb = max((s for s in stamps if s[0] >= w1 - edge), key=lambda s: s[1] - rate * s[0])
            if wb > wa:
                lo, hi = RATE_BOUNDS
                self._rate = min(max((vb - va) / (wb - wa), lo * self.time_scale), hi * self.time_scale)
        self._offset = max(v - self._rate * w for w, v in stamps)

    def boot_ms(self) -> int:
        return max(0, int(self.now() * 1000.0))

    def wall_s(self, vehicle_s: float) -> float:
        """Wall seconds for a vehicle-time duration (at the measured rate)."""
        return vehicle_s / self._rate
