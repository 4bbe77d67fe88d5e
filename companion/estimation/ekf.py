"""EKF of one jammer's horizontal state (x, y, vx, vy): motion models and scalar measurements.

Motion, either

* nearly-constant velocity with white acceleration of PSD q (``static=False``):
  F = [[I, dt I], [0, I]],  Q = q [[dt³/3 I, dt²/2 I], [dt²/2 I, dt I]]; or
* static (``static=True``): the velocity is zero and the position a slow random walk.

Measurements, each a scalar with a Jacobian touching only (x, y):

* azimuth h = atan2(y - y_v, x - x_v) from north clockwise seen from the vehicle;
  the innovation is wrapped into [-π, π);
* elevation h = atan2(h_j - h_v, horizontal range) (range information when heights differ);
* received power h = P_ref - 10 α log10(d), the path loss of (6)-(7) with d the 3-D distance.

:mod:`companion.estimation.multimodel` runs one static and one moving filter side by side.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from companion.estimation.bearing import wrap_pi

__all__ = ["BearingEkf", "Innovation", "bearing_innovation", "elevation_innovation", "power_innovation",
           "predict_cv"]  # fmt: skip

FloatArray = NDArray[np.float64]

# A static model's velocity variance: zero up to round-off (a tiny floor keeps its
# covariance, and the mixture's, positive definite).
_STATIC_VEL_VAR = 1e-8


def predict_cv(x: FloatArray, p: FloatArray, dt_s: float, q: float) -> tuple[FloatArray, FloatArray]:
    """Constant-velocity prediction of mean ``x`` (4,) and covariance ``p`` (4, 4) by ``dt_s`` >= 0."""
    x_new = x.copy()
    x_new[0:2] += dt_s * x[2:4]
    # F P F^T written out for the block structure: cheaper and exact.
    pp, pv, vv = p[0:2, 0:2], p[0:2, 2:4], p[2:4, 2:4]
    p_new = np.empty((4, 4))
    p_new[0:2, 0:2] = pp + dt_s * (pv + pv.T) + dt_s * dt_s * vv
    p_new[0:2, 2:4] = pv + dt_s * vv
    p_new[2:4, 0:2] = p_new[0:2, 2:4].T
    p_new[2:4, 2:4] = vv
    dt2 = dt_s * dt_s
    for i in (0, 1):
        p_new[i, i] += q * dt2 * dt_s / 3.0
        p_new[i, i + 2] += q * dt2 / 2.0
        p_new[i + 2, i] += q * dt2 / 2.0
        p_new[i + 2, i + 2] += q * dt_s
    return x_new, p_new


def predict_static(x: FloatArray, p: FloatArray, dt_s: float, q_pos: float) -> tuple[FloatArray, FloatArray]:
    """Static prediction: velocity forced to 0, position random walk of ``q_pos`` m²/s."""
    x_new = x.copy()
    x_new[2:4] = 0.0
    p_new = np.zeros((4, 4))
    p_new[0:2, 0:2] = p[0:2, 0:2] + q_pos * dt_s * np.eye(2)
    p_new[2, 2] = p_new[3, 3] = _STATIC_VEL_VAR
    return x_new, p_new


@dataclass(frozen=True, slots=True)
class Innovation:
    """A scalar measurement linearised at a state: innovation ``nu``, Jacobian (hx, hy), noise variance."""

    nu: float
    hx: float
    hy: float
    r_var: float


def bearing_innovation(x: FloatArray, bearing_rad: float, sigma_rad: float, vehicle_xy: FloatArray,
                       min_range_m: float) -> Innovation | None:  # fmt: skip
    """Azimuth innovation; None when the vehicle is on top of the estimate (no geometry)."""
    dx = float(x[0] - vehicle_xy[0])
    dy = float(x[1] - vehicle_xy[1])
    r2 = dx * dx + dy * dy
    if r2 < min_range_m * min_range_m:
        return None
    return Innovation(wrap_pi(bearing_rad - math.atan2(dy, dx)), -dy / r2, dx / r2, sigma_rad * sigma_rad)


def elevation_innovation(x: FloatArray, elevation_rad: float, sigma_rad: float, vehicle_xyh: FloatArray,
                         jammer_h_m: float, min_range_m: float) -> Innovation | None:  # fmt: skip
    dx = float(x[0] - vehicle_xyh[0])
    dy = float(x[1] - vehicle_xyh[1])
    dh = jammer_h_m - float(vehicle_xyh[2])
    rh = math.hypot(dx, dy)
    if rh < min_range_m:
        return None
    k = -dh / (rh * (rh * rh + dh * dh))
    return Innovation(elevation_rad - math.atan2(dh, rh), k * dx, k * dy, sigma_rad * sigma_rad)


def power_innovation(x: FloatArray, power_dbm: float, sigma_db: float, vehicle_xyh: FloatArray, jammer_h_m: float,
                     ref_dbm: float, alpha: float, min_range_m: float) -> Innovation | None:  # fmt: skip
    dx = float(x[0] - vehicle_xyh[0])
    dy = float(x[1] - vehicle_xyh[1])
    dh = jammer_h_m - float(vehicle_xyh[2])
    d2 = dx * dx + dy * dy + dh * dh
    if d2 < min_range_m * min_range_m:
        return None
    k = -10.0 * alpha / (math.log(10.0) * d2)
    return Innovation(power_dbm - (ref_dbm - 5.0 * alpha * math.log10(d2)), k * dx, k * dy, sigma_db * sigma_db)


class BearingEkf:
    """State ``x`` = (x, y, vx, vy) at time ``t_s`` with covariance ``p``; mutated in place."""

    __slots__ = ("p", "static", "t_s", "x")

    def __init__(self, x: FloatArray, p: FloatArray, t_s: float, *, static: bool = False) -> None:
        self.x = np.array(x, dtype=float).reshape(4)
        self.p = np.array(p, dtype=float).reshape(4, 4)
        self.t_s = float(t_s)
        self.static = static
        if static:
            self.x, self.p = predict_static(self.x, self.p, 0.0, 0.0)

    def predicted(self, dt_s: float, q: float, q_static: float) -> tuple[FloatArray, FloatArray]:
        """Mean and covariance ``dt_s`` >= 0 ahead, without changing the filter."""
        if self.static:
            return predict_static(self.x, self.p, dt_s, q_static)
        return predict_cv(self.x, self.p, dt_s, q)

    def predict_to(self, t_s: float, q: float, q_static: float) -> None:
        """Advance to ``t_s`` (never backwards: the caller rejects older bearings)."""
        dt = t_s - self.t_s
        if dt > 0.0:
            self.x, self.p = self.predicted(dt, q, q_static)
        self.t_s = max(self.t_s, t_s)

    def nis(self, inn: Innovation) -> tuple[float, float]:
        """(ν²/S, S) of an innovation against this filter's covariance."""
        p = self.p
        s = float(inn.hx * inn.hx * p[0, 0] + 2.0 * inn.hx * inn.hy * p[0, 1] + inn.hy * inn.hy * p[1, 1]) + inn.r_var
        return inn.nu * inn.nu / s, s

    def apply(self, inn: Innovation) -> None:
        """Kalman update with a scalar innovation: P - (P h)(P h)^T / S, kept symmetric.

        (The scalar form is exact and 3x cheaper than Joseph's; bearing noise is never
        so small against the covariance here that it loses positive definiteness.)
        """
        p = self.p
        ph = p[:, 0] * inn.hx + p[:, 1] * inn.hy
        s = float(ph[0] * inn.hx + ph[1] * inn.hy) + inn.r_var
        k = ph / s
        self.x = self.x + k * inn.nu
        p_new = p - np.outer(k, ph)
        self.p = 0.5 * (p_new + p_new.T)
        if self.static:
            self.x[2:4] = 0.0

    def limit_speed(self, speed_max_mps: float) -> None:
        """Project the velocity back into the disc of plausible jammer speeds."""
        speed = math.hypot(float(self.x[2]), float(self.x[3]))
        if speed > speed_max_mps:
            self.x[2:4] *= speed_max_mps / speed

    def reset(self, x: FloatArray, p: FloatArray) -> None:
        self.x = np.array(x, dtype=float)
        self.p = np.array(p, dtype=float)
        if self.static:
            self.x, self.p = predict_static(self.x, self.p, 0.0, 0.0)

    def inflate(self, factor: float, pos_sigma_max_m: float, speed_max_mps: float) -> None:
        """Scale the covariance (re-acquisition), keeping each block below its cap."""
        p = self.p * factor
        pos_max = float(np.max(np.linalg.eigvalsh(p[0:2, 0:2])))
        if pos_max > pos_sigma_max_m**2:
            p[0:2, :] *= pos_sigma_max_m / math.sqrt(pos_max)
            p[:, 0:2] *= pos_sigma_max_m / math.sqrt(pos_max)
        vel_max = float(np.max(np.linalg.eigvalsh(p[2:4, 2:4])))
        if vel_max > speed_max_mps**2:
            p[2:4, :] *= speed_max_mps / math.sqrt(vel_max)
            p[:, 2:4] *= speed_max_mps / math.sqrt(vel_max)
        self.p = 0.5 * (p + p.T)
        if self.static:
            self.p[2:4, :] = 0.0
            self.p[:, 2:4] = 0.0
            self.p[2, 2] = self.p[3, 3] = _STATIC_VEL_VAR
