"""Simulation clocks: real time (optionally sped up) and a virtual clock for tests.

Simulated time starts at 0 when the clock starts (the vehicle's boot) and all
rates of the SITL are in simulated seconds; with ``speedup`` K the simulated
time runs K times faster than the wall clock, so every stream comes K times as
often in wall time and ``time_boot_ms`` stays consistent with the dynamics.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

__all__ = ["Clock", "RealClock", "VirtualClock"]


class Clock(Protocol):
    """Simulated seconds since boot, and a way to wait for a simulated instant."""

    def now_s(self) -> float: ...

    def unix_epoch_s(self) -> float:
        """Unix time of the simulated instant ``now_s()`` (for SYSTEM_TIME)."""
        ...

    async def sleep_until(self, t_s: float) -> None: ...


@dataclass
class RealClock:
    """Wall clock scaled by ``speedup``; ``monotonic`` and ``wall`` are injectable for tests."""

    speedup: float = 1.0
    monotonic: Callable[[], float] = time.monotonic
    wall: Callable[[], float] = time.time
    _t0: float = field(init=False)
    _epoch0: float = field(init=False)

    def __post_init__(self) -> None:
        if not self.speedup > 0:
            raise ValueError("speedup must be > 0")
        self._t0 = self.monotonic()
        self._epoch0 = self.wall()

    def now_s(self) -> float:
        return (self.monotonic() - self._t0) * self.speedup

    def unix_epoch_s(self) -> float:
        return self._epoch0 + self.now_s()

    def pause(self, sim_s: float) -> None:
        """Hold simulated time back by ``sim_s`` (≥ 0): from now on it reads ``sim_s`` less, as if the
        simulation had paused that long (a host that froze; see ``Sitl._tick``)."""
        if not sim_s >= 0:
            raise ValueError("a pause is a non-negative number of simulated seconds")
        self._t0 += sim_s / self.speedup

    def wall_delay_s(self, t_s: float) -> float:
        """Wall seconds until the simulated instant ``t_s`` (0 if past)."""
        return max(0.0, (t_s - self.now_s()) / self.speedup)

    async def sleep_until(self, t_s: float) -> None:
        await asyncio.sleep(self.wall_delay_s(t_s))


@dataclass
class VirtualClock:
    """A clock that only moves when told to: ``sleep_until`` jumps straight to the instant."""

    t_s: float = 0.0
    epoch0_s: float = 1.7e9

    def now_s(self) -> float:
        return self.t_s

    def unix_epoch_s(self) -> float:
        return self.epoch0_s + self.t_s

    def advance(self, dt_s: float) -> None:
        if dt_s < 0:
            raise ValueError("a clock does not go backwards")
        self.t_s += dt_s

    async def sleep_until(self, t_s: float) -> None:
        if t_s > self.t_s:
            self.t_s = t_s
        await asyncio.sleep(0)
