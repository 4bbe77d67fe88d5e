"""The direction-finding payload: noisy bearings from the vehicle to each true jammer."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from companion.planning.channel import Channel
from sitl.radio import rician_power_gain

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
    """Gaussian bearing noise of ``noise_deg`` (1σ); elevation is the true value.

    Power is the expected received power of (6)-(7) unless ``fading_k_linear`` is given:
    then each sample is also multiplied by a Rician power gain of that K factor (a real
    payload's reading, which fades like the SN link does).
    """

    def __init__(self, channel: Channel, noise_deg: float, rng: np.random.Generator, *,
                 fading_k_linear: float | None = None) -> None:  # fmt: skip
        self.channel = channel
        self.noise_deg = noise_deg
        self._rng = rng
        self.fading_k_linear = fading_k_linear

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
            gain = 1.0
            if self.fading_k_linear is not None:
                gain = float(rician_power_gain(self.fading_k_linear, self._rng, 1)[0])
            power_dbm = 10.0 * math.log10(max(float(powers_w[j]) * gain, 1e-30) * 1e3)
            out.append(BearingSample(j, bearing, elevation, self.noise_deg, power_dbm))
        return out
