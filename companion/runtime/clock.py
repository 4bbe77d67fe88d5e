"""The runtime's time base: vehicle seconds, synchronised to the autopilot's time_boot_ms.

Everything the companion plans and logs is in vehicle time (the autopilot's
seconds since boot) so the planner log lines up with the tlog's SENSOR_LINK and
JAMMER_BEARING stamps. Between autopilot messages the clock runs on the local
monotonic clock scaled by ``time_scale`` (the SITL's speedup; 1 on a real
vehicle). The offset keeps the smallest transport delay seen (the largest
offset), and is reset when the vehicle's clock jumps (a reboot).
"""

from __future__ import annotations

import time
from collections.abc import Callable

__all__ = ["VehicleClock"]

# A vehicle clock this far from the local estimate means the autopilot rebooted or jumped.
RESYNC_JUMP_S = 5.0


class VehicleClock:
    def __init__(self, *, time_scale: float = 1.0, monotonic: Callable[[], float] = time.monotonic) -> None:
        if time_scale <= 0:
            raise ValueError("time_scale must be > 0")
        self.time_scale = time_scale
        self._mono = monotonic
        self._t0 = monotonic()
        self._offset: float | None = None
        self.resyncs = 0

    def local_s(self) -> float:
        """Scaled seconds since this clock was made."""
        return (self._mono() - self._t0) * self.time_scale

    def now(self) -> float:
        """Vehicle seconds (local scaled time until the first sync)."""
        return self.local_s() + (self._offset or 0.0)

    @property
    def synced(self) -> bool:
        return self._offset is not None

    def observe_boot_ms(self, time_boot_ms: int) -> None:
        """Feed a time_boot_ms stamp from the autopilot as it arrives."""
        offset = time_boot_ms / 1000.0 - self.local_s()
        if self._offset is None or abs(offset - self._offset) > RESYNC_JUMP_S * max(1.0, self.time_scale):
            if self._offset is not None:
                self.resyncs += 1
            self._offset = offset
        elif offset > self._offset:
            self._offset = offset  # this stamp travelled faster: a tighter bound on the true offset

    def boot_ms(self) -> int:
        return max(0, int(self.now() * 1000.0))

    def wall_s(self, vehicle_s: float) -> float:
        """Wall seconds for a vehicle-time duration."""
        return vehicle_s / self.time_scale
