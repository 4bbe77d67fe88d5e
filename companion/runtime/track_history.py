"""The vehicle's recent positions by vehicle time, to place a measurement where it was taken.

A JAMMER_BEARING is taken at its ``time_usec``; by the time the companion reads
it the vehicle has moved on (transport delay, event-loop scheduling, and at a
simulation speed-up every wall millisecond is K vehicle milliseconds). Fusing it
at the latest position biases the bearing by the distance flown across the line
of sight (at 10 m/s and 0.2 s, 2 m: 0.4 deg at 300 m, systematically on one
side while the vehicle flies one way). This ring buffer answers "where was the
vehicle at t" by linear interpolation of LOCAL_POSITION_NED samples.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["TrackHistory"]


class TrackHistory:
    """Last ``capacity`` (t_s, p) samples in time order; older or out-of-order samples are ignored."""

    def __init__(self, capacity: int = 256) -> None:
        if capacity < 2:
            raise ValueError("capacity must be >= 2")
        self._t = np.full(capacity, math.nan)
        self._p = np.zeros((capacity, 3))
        self._next = 0
        self._len = 0

    def __len__(self) -> int:
        return self._len

    def clear(self) -> None:
        self._len = 0
        self._next = 0

    def add(self, t_s: float, p: ArrayLike) -> None:
        pos = np.asarray(p, dtype=float).reshape(3)
        if not (math.isfinite(t_s) and np.all(np.isfinite(pos))):
            return
        if self._len:
            last = self._t[(self._next - 1) % self._t.size]
            if t_s < last - 1.0:
                self.clear()  # the vehicle clock went back (a reboot): the old samples are another time base
            elif t_s <= last:
                return
        self._t[self._next] = t_s
        self._p[self._next] = pos
        self._next = (self._next + 1) % self._t.size
        self._len = min(self._len + 1, self._t.size)

    def at(self, t_s: float, *, max_gap_s: float) -> NDArray[np.float64] | None:
        """Position at ``t_s``, interpolated; None if ``t_s`` is more than ``max_gap_s`` outside the samples."""
        if not self._len or not math.isfinite(t_s):
            return None
        idx = (self._next - self._len + np.arange(self._len)) % self._t.size
        t = self._t[idx]
        if t_s < t[0] - max_gap_s or t_s > t[-1] + max_gap_s:
            return None
        return np.array([np.interp(t_s, t, self._p[idx, k]) for k in range(3)])
