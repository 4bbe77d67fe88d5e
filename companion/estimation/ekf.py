"""EKF of one jammer's horizontal state (x, y, vx, vy) and its power bias b: motion models and scalar measurements.

Motion, either

* nearly-constant velocity with white acceleration of PSD q (``static=False``):
  F = [[I, dt I], [0, I]],  Q = q [[dt³/3 I, dt²/2 I], [dt²/2 I, dt I]]; or
* static (``static=True``): the velocity is zero and the position a slow random walk.

Measurements, each a scalar with a Jacobian touching only (x, y):

* azimuth h = atan2(y - y_v, x - x_v) from north clockwise seen from the vehicle;
  the innovation is wrapped into [-π, π);
* elevation h = atan2(h_j - h_v, horizontal range) (range information when heights differ);
* received power h = P_ref - 10 α log10(d) + b, the path loss of (6)-(7) with d the 3-D distance
  and b the reading's bias in dB (the payload's calibration and the jammer's unknown EIRP
  against the mission's ``tx_power_mw``: one constant, inseparable).

The bias is the last state component of every model (a constant with a slow random walk,
``bias_walk_db2ps``; prior 0 ± ``bias_sigma_db``). It is a state, not a correction applied
outside the filter, because it is correlated with the range: only the joint update lets
bearings from several directions fix the range and so reveal the bias. Without it a 3 dB
bias moves a jammer 200 m away by some 80 m (α = 2).

:mod:`companion.estimation.multimodel` runs one static and one moving filter side by side.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from companion.estimation.bearing import wrap_pi

__all__ = ["BearingEkf", "Innovation", "bearing_innovation", "elevation_innovation", "power_innovation",
           "predict_cv", "predict_ou", "rician_db_mean", "with_bias"]  # fmt: skip

FloatArray = NDArray[np.float64]

# A static model's velocity variance: zero up to round-off (a tiny floor keeps its
# covariance, and the mixture's, positive definite).
_STATIC_VEL_VAR = 1e-8


def predict_cv(x: FloatArray, p: FloatArray, dt_s: float, q: float) -> tuple[FloatArray, FloatArray]:
    """Constant-velocity prediction of mean ``x`` (4 or 5,) and covariance ``p`` by ``dt_s`` >= 0.

    A fifth component (the power bias) is carried as a constant; its random walk is the caller's.
    """
    x_new = x.copy()
    x_new[0:2] += dt_s * x[2:4]
    # F P F^T written out for the block structure: cheaper and exact.
    pp, pv, vv = p[0:2, 0:2], p[0:2, 2:4], p[2:4, 2:4]
    p_new = np.empty_like(p)
    p_new[0:2, 0:2] = pp + dt_s * (pv + pv.T) + dt_s * dt_s * vv
    p_new[0:2, 2:4] = pv + dt_s * vv
    p_new[2:4, 0:2] = p_new[0:2, 2:4].T
    p_new[2:4, 2:4] = vv
    if p.shape[0] > 4:
        p_new[0:2, 4] = p[0:2, 4] + dt_s * p[2:4, 4]
        p_new[2:4, 4] = p[2:4, 4]
        p_new[4, 0:4] = p_new[0:4, 4]
        p_new[4, 4] = p[4, 4]
    dt2 = dt_s * dt_s
    for i in (0, 1):
        p_new[i, i] += q * dt2 * dt_s / 3.0
        p_new[i, i + 2] += q * dt2 / 2.0
        p_new[i + 2, i] += q * dt2 / 2.0
        p_new[i + 2, i + 2] += q * dt_s
    return x_new, p_new


def predict_ou(x: FloatArray, p: FloatArray, dt_s: float, q: float, tau_s: float) -> tuple[FloatArray, FloatArray]:
    """Integrated Ornstein-Uhlenbeck prediction: the velocity decays towards 0 with time constant ``tau_s``.

    v' = -v/τ + w with white w of PSD q (the Singer model applied to the velocity, Singer 1970):
    a loitering emitter (a patrol, a circle) does not keep one velocity for minutes, so a velocity
    that was estimated wrongly cannot carry the position away while the range is unobservable.
    With β = 1/τ, e = e^(-β dt): F = [[I, (1 - e)/β I], [0, e I]] and
    Q_vv = q (1 - e²)/(2β), Q_pv = q (1 - e)²/(2β²), Q_pp = q (2β dt - 3 + 4e - e²)/(2β³).
    A fifth component (the power bias) is carried as a constant.
    """
    beta = 1.0 / tau_s
    e = math.exp(-beta * dt_s)
    g = (1.0 - e) / beta
    f = np.eye(p.shape[0])
    for i in (0, 1):
        f[i, i + 2] = g
        f[i + 2, i + 2] = e
    x_new = f @ x
    p_new = f @ p @ f.T
    q_vv = q * (1.0 - e * e) / (2.0 * beta)
    q_pv = q * (1.0 - e) ** 2 / (2.0 * beta**2)
    q_pp = q * (2.0 * beta * dt_s - 3.0 + 4.0 * e - e * e) / (2.0 * beta**3)
    for i in (0, 1):
        p_new[i, i] += q_pp
        p_new[i, i + 2] += q_pv
        p_new[i + 2, i] += q_pv
        p_new[i + 2, i + 2] += q_vv
    return x_new, 0.5 * (p_new + p_new.T)


def predict_static(x: FloatArray, p: FloatArray, dt_s: float, q_pos: float) -> tuple[FloatArray, FloatArray]:
    """Static prediction: velocity forced to 0, position random walk of ``q_pos`` m²/s; a bias is carried."""
    x_new = x.copy()
    x_new[2:4] = 0.0
    p_new = np.zeros_like(p)
    p_new[0:2, 0:2] = p[0:2, 0:2] + q_pos * dt_s * np.eye(2)
    p_new[2, 2] = p_new[3, 3] = _STATIC_VEL_VAR
    if p.shape[0] > 4:
        p_new[0:2, 4] = p_new[4, 0:2] = p[0:2, 4]
        p_new[4, 4] = p[4, 4]
    return x_new, p_new


@dataclass(frozen=True, slots=True)
class Innovation:
    """A scalar measurement linearised at a state: innovation ``nu``, Jacobian (hx, hy, hb), noise variance.

    ``hb`` is the Jacobian on the power bias (the last state component): 1 for power, else 0.
    """

    nu: float
    hx: float
    hy: float
    r_var: float
    hb: float = 0.0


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


def rician_db_mean(k_db: float) -> float:
    """E[10 log10 |h|²] of Rician fading with factor K and E|h|² = 1 (dB, <= 0).

    A faded power reading averages to the path loss of (6)-(7) in watts, not in dB: in dB its
    mean lies below by ln(K / (K + 1)) + E1(K) nepers (the log-moment of the noncentral χ² with
    2 degrees of freedom), -0.41 dB at K = 10 dB and -2.5 dB (Euler's γ) for Rayleigh fading.
    """
    from scipy.special import exp1  # imported here: scipy is heavy, and only a tracker needs it

    k = 10.0 ** (k_db / 10.0)
    nepers = math.log(k / (k + 1.0)) + float(exp1(k)) if k > 1e-12 else -float(np.euler_gamma)
    return 10.0 / math.log(10.0) * nepers


def power_innovation(x: FloatArray, power_dbm: float, sigma_db: float, vehicle_xyh: FloatArray, jammer_h_m: float,
                     ref_dbm: float, alpha: float, min_range_m: float,
                     bias_db: float = 0.0) -> Innovation | None:  # fmt: skip
    """Received-power innovation against the path loss at ``x`` plus the bias ``bias_db`` (the state's own)."""
    dx = float(x[0] - vehicle_xyh[0])
    dy = float(x[1] - vehicle_xyh[1])
    dh = jammer_h_m - float(vehicle_xyh[2])
    d2 = dx * dx + dy * dy + dh * dh
    if d2 < min_range_m * min_range_m:
        return None
    k = -10.0 * alpha / (math.log(10.0) * d2)
    nu = power_dbm - (ref_dbm - 5.0 * alpha * math.log10(d2) + bias_db)
    return Innovation(nu, k * dx, k * dy, sigma_db * sigma_db, 1.0)


class BearingEkf:
    """State ``x`` = (x, y, vx, vy, b) at time ``t_s`` with covariance ``p``; mutated in place.

    Built from a 4-state (x, y, vx, vy) mean and covariance, the bias starting at 0 ± ``bias_sigma_db``,
    or from a 5-state one that has it. The bias walks by ``bias_walk_db2ps`` dB²/s.
    """

    __slots__ = ("bias_var0", "bias_walk", "p", "static", "t_s", "velocity_tau_s", "x")

    def __init__(self, x: FloatArray, p: FloatArray, t_s: float, *, static: bool = False, bias_sigma_db: float = 3.0,
                 bias_walk_db2ps: float = 0.0, velocity_tau_s: float = math.inf) -> None:  # fmt: skip
        self.velocity_tau_s = velocity_tau_s  # inf: nearly-constant velocity; finite: predict_ou
        self.bias_var0 = bias_sigma_db * bias_sigma_db
        self.bias_walk = bias_walk_db2ps
        self.t_s = float(t_s)
        self.static = static
        self.reset(x, p)

    def predicted(self, dt_s: float, q: float, q_static: float) -> tuple[FloatArray, FloatArray]:
        """Mean and covariance ``dt_s`` >= 0 ahead, without changing the filter."""
        if self.static:
            x, p = predict_static(self.x, self.p, dt_s, q_static)
        elif math.isfinite(self.velocity_tau_s):
            x, p = predict_ou(self.x, self.p, dt_s, q, self.velocity_tau_s)
        else:
            x, p = predict_cv(self.x, self.p, dt_s, q)
        p[-1, -1] += self.bias_walk * dt_s
        return x, p

    def predict_to(self, t_s: float, q: float, q_static: float) -> None:
        """Advance to ``t_s`` (never backwards: the caller rejects older bearings)."""
        dt = t_s - self.t_s
        if dt > 0.0:
            self.x, self.p = self.predicted(dt, q, q_static)
        self.t_s = max(self.t_s, t_s)

    def _ph(self, inn: Innovation) -> FloatArray:
        p = self.p
        ph = p[:, 0] * inn.hx + p[:, 1] * inn.hy
        if inn.hb:
            ph = ph + p[:, -1] * inn.hb
        return ph

    def nis(self, inn: Innovation) -> tuple[float, float]:
        """(ν²/S, S) of an innovation against this filter's covariance."""
        ph = self._ph(inn)
        s = float(ph[0] * inn.hx + ph[1] * inn.hy + ph[-1] * inn.hb) + inn.r_var
        return inn.nu * inn.nu / s, s

    def apply(self, inn: Innovation, inlier_prob: float = 1.0) -> None:
        """Kalman update with a scalar innovation: P - (P h)(P h)^T / S, kept symmetric.

        With ``inlier_prob`` β < 1 (the measurement may be an outlier), the probabilistic
        data association update of one validated measurement (Bar-Shalom & Tse 1975):
        x + β K ν and P - β K S K^T + β (1 - β) ν² K K^T, the spread of the two hypotheses
        included. (The scalar form is exact and 3x cheaper than Joseph's; bearing noise is
        never so small against the covariance here that it loses positive definiteness.)
        """
        ph = self._ph(inn)
        s = float(ph[0] * inn.hx + ph[1] * inn.hy + ph[-1] * inn.hb) + inn.r_var
        k = ph / s
        beta = inlier_prob
        self.x = self.x + beta * k * inn.nu
        p_new = self.p - beta * np.outer(k, ph)
        if beta < 1.0:
            p_new += beta * (1.0 - beta) * inn.nu * inn.nu * np.outer(k, k)
        self.p = 0.5 * (p_new + p_new.T)
        if self.static:
            self.x[2:4] = 0.0

    def observe_bias(self, value_db: float, var_db2: float) -> None:
        """Kalman update with a direct measurement of the bias (the last state component)."""
        ph = self.p[:, -1].copy()
        k = ph / (ph[-1] + var_db2)
        self.x = self.x + k * (value_db - self.x[-1])
        p_new = self.p - np.outer(k, ph)
        self.p = 0.5 * (p_new + p_new.T)
        if self.static:
            self.x[2:4] = 0.0

    @property
    def bias(self) -> tuple[float, float]:
        """The power bias's mean (dB) and variance."""
        return float(self.x[-1]), float(self.p[-1, -1])

    def kinematic_and_bias(self) -> tuple[FloatArray, FloatArray]:
        """(x, y, vx, vy, b) and its covariance: what another model is re-seeded from."""
        idx = [0, 1, 2, 3, self.x.shape[0] - 1]
        return self.x[idx].copy(), self.p[np.ix_(idx, idx)].copy()

    def limit_speed(self, speed_max_mps: float) -> None:
        """Project the velocity back into the disc of plausible jammer speeds."""
        speed = math.hypot(float(self.x[2]), float(self.x[3]))
        if speed > speed_max_mps:
            self.x[2:4] *= speed_max_mps / speed

    def reset(self, x: FloatArray, p: FloatArray) -> None:
        """From (x, y, vx, vy) (bias 0 ± its prior) or (x, y, vx, vy, b) and its covariance."""
        self.x, self.p = with_bias(np.asarray(x, dtype=float).reshape(-1), np.asarray(p, dtype=float),
                                    self.bias_var0)  # fmt: skip
        if self.static:
            self.x, self.p = predict_static(self.x, self.p, 0.0, 0.0)

    def inflate(self, factor: float, pos_sigma_max_m: float, speed_max_mps: float) -> None:
        """Scale the kinematic covariance (re-acquisition), keeping each block below its cap.

        The bias keeps its variance; its correlation with the old kinematic state is dropped
        (the block-diagonal result stays positive definite).
        """
        p = self.p[:4, :4] * factor
        pos_max = float(np.max(np.linalg.eigvalsh(p[0:2, 0:2])))
        if pos_max > pos_sigma_max_m**2:
            p[0:2, :] *= pos_sigma_max_m / math.sqrt(pos_max)
            p[:, 0:2] *= pos_sigma_max_m / math.sqrt(pos_max)
        vel_max = float(np.max(np.linalg.eigvalsh(p[2:4, 2:4])))
        if vel_max > speed_max_mps**2:
            p[2:4, :] *= speed_max_mps / math.sqrt(vel_max)
            p[:, 2:4] *= speed_max_mps / math.sqrt(vel_max)
        if self.static:
            p[2:4, :] = 0.0
            p[:, 2:4] = 0.0
            p[2, 2] = p[3, 3] = _STATIC_VEL_VAR
        out = np.zeros_like(self.p)
        out[:4, :4] = 0.5 * (p + p.T)
        out[-1, -1] = self.p[-1, -1]
        self.p = out


def with_bias(x: FloatArray, p: FloatArray, bias_var0: float) -> tuple[FloatArray, FloatArray]:
    """A 5-state (x, y, vx, vy, b) from a 4-state (a fresh bias) or itself."""
    if x.size == 5:
        return x.copy(), p.reshape(5, 5).copy()
    out_x = np.concatenate([x[:4], [0.0]])
    out_p = np.zeros((5, 5))
    out_p[:4, :4] = p.reshape(4, 4)
    out_p[4, 4] = bias_var0
    return out_x, out_p
