"""The direction-finding payload: noisy bearings from the vehicle to each true jammer."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from companion.planning.channel import Channel

__all__ = ["BearingSample", "BearingSensor", "true_bearing_deg"]


def true_bearing_deg(p_xyh: ArrayLike, target_xyh: ArrayLike) -> float:
    """Azimuth from north, clockwise, 0..360, from p to target (x north, y east)."""
    p = np.asarray(p_xyh, dtype=float)
    q = np.asarray(target_xyh, dtype=float)
    return math.degrees(math.atan2(q[1] - p[1], q[0] - p[0])) % 360.0


@dataclass(frozen=True, slots=True)
class BearingSample:
    jammer_id: int
    bearing_deg: float
    elevation_deg: float
    stddev_deg: float
    power_dbm: float


class BearingSensor:
    """Gaussian bearing noise of ``noise_deg`` (1σ); elevation and power are true values."""

    def __init__(self, channel: Channel, noise_deg: float, rng: np.random.Generator) -> None:
        self.channel = channel
        self.noise_deg = noise_deg
        self._rng = rng

    def measure(self, p_xyh: ArrayLike, jammers_xyh: ArrayLike) -> list[BearingSample]:
        p = np.asarray(p_xyh, dtype=float).reshape(3)
        jam = np.asarray(jammers_xyh, dtype=float).reshape(-1, 3)
        if jam.shape[0] == 0:
            return []
        powers_w = self.channel.jamming_w(p.reshape(1, 3), jam)[0]
        out = []
        for j in range(jam.shape[0]):
            d = jam[j] - p
            bearing = (true_bearing_deg(p, jam[j]) + self._rng.normal(0.0, self.noise_deg)) % 360.0
            elevation = math.degrees(math.atan2(d[2], math.hypot(d[0], d[1])))
            power_dbm = 10.0 * math.log10(max(float(powers_w[j]), 1e-30) * 1e3)
            out.append(BearingSample(j, bearing, elevation, self.noise_deg, power_dbm))
        return out
