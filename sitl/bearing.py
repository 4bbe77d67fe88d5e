"""The direction-finding payload: what a real DF receiver reports about each true jammer.

The geometry is :mod:`sitl.physics.bearing_geometry`; the received power is each jammer's
P_j μ0 d_j^−α of (4), (6)–(7) (:mod:`sitl.physics.channel`). One :class:`DirectionFinder`
per mission ``sim.payloads`` entry (:class:`uavdc.mission.Payload`); its error model, with
``readings = "realistic"`` (the default), is the one docs/sitl-fidelity.md ("the direction
finder") describes:

* power: the expected power times a fresh Rician power gain of the mission's K (eq. (5),
  the fading the SN link sees), plus the payload's calibration bias (a constant dB offset,
  drawn once from the seed within ±``power_bias_max_db`` unless ``power_bias_db`` fixes it);
* bearing (and elevation): Gaussian noise of ``bearing_noise_deg``; with probability
  ``outlier_prob`` a multipath reflection instead, offset by ``outlier_deg`` to either side.
  The reported ``stddev_deg`` is the nominal noise: a payload does not know it saw a reflection;
* detection: a jammer whose faded, biased power is below ``sensitivity_dbm`` gives no reading.

Quantities the payload does not measure (``measures``) are NaN, as JAMMER_BEARING defines.
``readings = "exact"``: Gaussian bearing noise only, the expected power, every jammer detected.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from sitl.physics.bearing_geometry import azimuth_deg, elevation_deg
from sitl.physics.channel import RadioChannel
from sitl.physics.fading import rician_power_gain
from uavdc.mission import Payload

__all__ = ["BearingSample", "DirectionFinder"]


@dataclass(frozen=True, slots=True)
class BearingSample:
    """One JAMMER_BEARING's content; NaN where the payload does not measure the quantity."""

    jammer_id: int
    bearing_deg: float
    elevation_deg: float
    stddev_deg: float
    power_dbm: float
    reflected: bool = False  # truth for tests and tables: this bearing is a multipath outlier


class DirectionFinder:
    """One payload of ``spec`` on ``channel``: ``measure(p, jammers)`` gives the readings of one sweep.

    ``k_linear`` is the mission's Rician K; ``noise_deg`` the bearing 1σ the spec falls back to
    (``sim.bearing_noise_deg``). The calibration bias is drawn here, first, from ``rng``.
    """

    def __init__(self, spec: Payload, channel: RadioChannel, k_linear: float, noise_deg: float,
                 rng: np.random.Generator) -> None:  # fmt: skip
        self.spec = spec
        self.channel = channel
        self.k_linear = k_linear
        self.noise_deg = spec.bearing_noise_deg if spec.bearing_noise_deg is not None else noise_deg
        self._rng = rng
        self.realistic = spec.readings == "realistic"
        if not self.realistic:
            self.bias_db = 0.0
        elif spec.power_bias_db is not None:
            self.bias_db = spec.power_bias_db
        else:
            self.bias_db = float(rng.uniform(-spec.power_bias_max_db, spec.power_bias_max_db))
        self.missed = 0  # detections lost below the sensitivity
        self.reflections = 0

    @classmethod
    def exact(cls, channel: RadioChannel, noise_deg: float, rng: np.random.Generator) -> DirectionFinder:
        """Gaussian bearing noise, the true elevation and the expected power: the geometry itself."""
        spec = Payload(measures="bearing_elevation_power", readings="exact", bearing_noise_deg=noise_deg)
        return cls(spec, channel, 1.0, noise_deg, rng)

    def measure(self, p_xyh: ArrayLike, jammers_xyh: ArrayLike) -> list[BearingSample]:
        p = np.asarray(p_xyh, dtype=float).reshape(3)
        jam = np.asarray(jammers_xyh, dtype=float).reshape(-1, 3)
        if jam.shape[0] == 0:
            return []
        powers_w = self.channel.jammer_powers_w(p, jam)
        out = []
        for j in range(jam.shape[0]):
            # Per jammer, in this order (the seeded flights depend on it): fading, reflection, noise.
            gain = float(rician_power_gain(self.k_linear, self._rng, 1)[0]) if self.realistic else 1.0
            power_dbm = 10.0 * math.log10(max(float(powers_w[j]) * gain, 1e-30) * 1e3) + self.bias_db
            reflected = False
            offset_deg = 0.0
            if self.realistic:
                reflected = bool(self._rng.random() < self.spec.outlier_prob)
                if reflected:
                    lo, hi = self.spec.outlier_deg
                    offset_deg = float(self._rng.uniform(lo, hi)) * (1.0 if self._rng.random() < 0.5 else -1.0)
            bearing = elevation = stddev = math.nan
            if self.spec.has_bearing:
                noise = self._rng.normal(0.0, self.noise_deg)
                bearing = (azimuth_deg(p, jam[j]) + offset_deg + noise) % 360.0
                stddev = self.noise_deg
            if self.spec.has_elevation:
                el_noise = self._rng.normal(0.0, self.noise_deg) if self.realistic else 0.0
                elevation = min(max(elevation_deg(p, jam[j]) + el_noise, -90.0), 90.0)
            if self.realistic and power_dbm < self.spec.sensitivity_dbm:
                self.missed += 1
                continue
            self.reflections += reflected
            out.append(BearingSample(j, bearing, elevation, stddev,
                                     power_dbm if self.spec.has_power else math.nan, reflected))  # fmt: skip
        return out
