"""Coordinated-turn EKF of one jammer: (x, y, vx, vy, ω, b), a constant speed on a circle.

A jammer flying a circle (the paper's second jammer circles at 4.2 m/s on 30 m)
accelerates all the time; a nearly-constant-velocity model can follow it only
with a large process noise, which also forgets the range information the
filter gathered while the vehicle flew past. The coordinated-turn model
(Bar-Shalom, Li & Kirubarajan, *Estimation with Applications to Tracking and
Navigation*, §11.7) explains a circle with no process noise at all, so the same
bearings and powers are averaged over much longer. Straight flight is ω = 0.

Prediction over T with s = sin ωT, c = cos ωT:

    x' = x + (s/ω) vx - ((1-c)/ω) vy        vx' = c vx - s vy
    y' = y + ((1-c)/ω) vx + (s/ω) vy        vy' = s vx + c vy        ω' = ω

linearised in (x, y, vx, vy, ω); the process noise is a small white acceleration
on the velocity (as :func:`companion.estimation.ekf.predict_cv`) and a random walk of ω.
The power bias b (:mod:`companion.estimation.ekf`) is the last component, carried as a
constant. The measurements touch only (x, y) and b, so the EKF update of
:class:`~companion.estimation.ekf.BearingEkf` applies unchanged.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from companion.estimation.ekf import BearingEkf, with_bias

__all__ = ["TurnEkf", "predict_ct"]

FloatArray = NDArray[np.float64]

_SMALL_OMEGA = 1e-4  # rad/s: below it the series expansions are used (no 0/0)


def _ct_terms(w: float, t: float) -> tuple[float, float, float, float]:
    """(s/ω, (1-c)/ω, d(s/ω)/dω, d((1-c)/ω)/dω) of the turn over ``t``."""
    if abs(w) < _SMALL_OMEGA:
        return t, 0.5 * w * t * t, -w * t**3 / 3.0, 0.5 * t * t
    s, c = math.sin(w * t), math.cos(w * t)
    a, b = s / w, (1.0 - c) / w
    return a, b, (t * c - a) / w, (t * s - b) / w


def predict_ct(x: FloatArray, p: FloatArray, dt_s: float, q: float, q_omega: float) -> tuple[FloatArray, FloatArray]:
    """Coordinated-turn prediction of mean ``x`` (5 or 6,) and covariance ``p`` by ``dt_s`` >= 0 (a 6th: the bias)."""
    vx, vy, w = float(x[2]), float(x[3]), float(x[4])
    a, b, da, db = _ct_terms(w, dt_s)
    s, c = math.sin(w * dt_s), math.cos(w * dt_s)
    x_new = x.copy()
    x_new[0:5] = [x[0] + a * vx - b * vy, x[1] + b * vx + a * vy, c * vx - s * vy, s * vx + c * vy, w]
    f = np.eye(x.shape[0])
    f[0, 2], f[0, 3], f[0, 4] = a, -b, da * vx - db * vy
    f[1, 2], f[1, 3], f[1, 4] = b, a, db * vx + da * vy
    f[2, 2], f[2, 3], f[2, 4] = c, -s, -dt_s * (s * vx + c * vy)
    f[3, 2], f[3, 3], f[3, 4] = s, c, dt_s * (c * vx - s * vy)
    p_new = f @ p @ f.T
    dt2 = dt_s * dt_s
    for i in (0, 1):
        p_new[i, i] += q * dt2 * dt_s / 3.0
        p_new[i, i + 2] += q * dt2 / 2.0
        p_new[i + 2, i] += q * dt2 / 2.0
        p_new[i + 2, i + 2] += q * dt_s
    p_new[4, 4] += q_omega * dt_s
    return x_new, 0.5 * (p_new + p_new.T)


class TurnEkf(BearingEkf):
    """A :class:`BearingEkf` whose state carries the turn rate ω (rad/s) as a fifth component, the bias sixth.

    ``predicted``/``predict_to`` take the CV filter's (q, q_static) arguments and use
    this model's own noises instead (the bank calls every model the same way).
    """

    __slots__ = ("omega_var0", "q_omega", "q_turn")

    def __init__(self, x: FloatArray, p: FloatArray, t_s: float, *, q_turn: float, q_omega: float,
                 omega_sigma_rps: float, bias_sigma_db: float = 3.0, bias_walk_db2ps: float = 0.0) -> None:  # fmt: skip
        self.q_turn = q_turn
        self.q_omega = q_omega
        self.omega_var0 = omega_sigma_rps * omega_sigma_rps
        super().__init__(x, p, t_s, static=False, bias_sigma_db=bias_sigma_db, bias_walk_db2ps=bias_walk_db2ps)

    def predicted(self, dt_s: float, q: float, q_static: float) -> tuple[FloatArray, FloatArray]:
        x, p = predict_ct(self.x, self.p, dt_s, self.q_turn, self.q_omega)
        p[-1, -1] += self.bias_walk * dt_s
        return x, p

    def reset(self, x: FloatArray, p: FloatArray) -> None:
        """From (x, y, vx, vy), (x, y, vx, vy, b) (ω unknown: 0 ± its prior) or the whole (x, y, vx, vy, ω, b)."""
        xa = np.asarray(x, dtype=float).reshape(-1)
        pa = np.asarray(p, dtype=float)
        if xa.size == 6:
            self.x, self.p = xa.copy(), pa.reshape(6, 6).copy()
            return
        x5, p5 = with_bias(xa, pa, self.bias_var0)
        idx = [0, 1, 2, 3, 5]  # where (x, y, vx, vy, b) go; ω is 4
        self.x = np.zeros(6)
        self.x[idx] = x5
        self.p = np.zeros((6, 6))
        self.p[np.ix_(idx, idx)] = p5
        self.p[4, 4] = self.omega_var0

    def inflate(self, factor: float, pos_sigma_max_m: float, speed_max_mps: float) -> None:
        w_var = min(float(self.p[4, 4]) * factor, self.omega_var0)
        sub = BearingEkf(self.x[:4], self.p[:4, :4], self.t_s)
        sub.inflate(factor, pos_sigma_max_m, speed_max_mps)
        b_var = float(self.p[5, 5])
        self.p = np.zeros((6, 6))
        self.p[:4, :4] = sub.p[:4, :4]
        self.p[4, 4] = w_var
        self.p[5, 5] = b_var

    def limit_speed(self, speed_max_mps: float) -> None:
        super().limit_speed(speed_max_mps)
        # A turn faster than v_max / 1 m is no jammer's: keep ω plausible too.
        lim = math.sqrt(self.omega_var0) * 3.0
        self.x[4] = min(max(float(self.x[4]), -lim), lim)
