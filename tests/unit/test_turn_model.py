"""The coordinated-turn prediction: exact on a circle, CV in the limit, Jacobian by finite differences."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.estimation.ekf import predict_cv
from companion.estimation.turn import TurnEkf, predict_ct


def _on_circle(t: float, r: float = 30.0, w: float = 2 * math.pi / 45.0) -> np.ndarray:
    return np.array([r * math.cos(w * t), r * math.sin(w * t), -r * w * math.sin(w * t), r * w * math.cos(w * t), w])


@pytest.mark.parametrize("dt", [0.2, 1.0, 10.0, 45.0])
def test_a_circle_is_predicted_exactly(dt: float) -> None:
    x0 = _on_circle(3.0)
    x1, _ = predict_ct(x0, np.eye(5), dt, 0.0, 0.0)
    assert x1 == pytest.approx(_on_circle(3.0 + dt), abs=1e-9)


def test_zero_turn_rate_is_constant_velocity() -> None:
    x = np.array([10.0, -5.0, 3.0, 4.0, 0.0])
    p = np.diag([4.0, 9.0, 1.0, 2.0, 0.01])
    xc, pc = predict_ct(x, p, 2.0, 0.5, 0.0)
    xv, pv = predict_cv(x[:4], p[:4, :4], 2.0, 0.5)
    assert xc[:4] == pytest.approx(xv)
    # ω's own uncertainty adds to the position's (the turn could start); the rest is the CV's
    assert np.all(np.diag(pc[:4, :4]) >= np.diag(pv) - 1e-12)
    _, pc0 = predict_ct(x, np.diag([4.0, 9.0, 1.0, 2.0, 0.0]), 2.0, 0.5, 0.0)
    assert pc0[:4, :4] == pytest.approx(pv)


@pytest.mark.parametrize("w", [0.3, 1e-6, -0.2])
def test_the_covariance_propagates_with_the_true_jacobian(w: float) -> None:
    x = np.array([100.0, 50.0, 4.0, -2.0, w])
    dt = 1.5
    eps = 1e-6
    jac = np.zeros((5, 5))
    for k in range(5):
        d = np.zeros(5)
        d[k] = eps
        jac[:, k] = (predict_ct(x + d, np.eye(5), dt, 0, 0)[0] - predict_ct(x - d, np.eye(5), dt, 0, 0)[0]) / (2 * eps)
    p = np.diag([1.0, 2.0, 0.5, 0.7, 0.01])
    _, p1 = predict_ct(x, p, dt, 0.0, 0.0)
    assert p1 == pytest.approx(jac @ p @ jac.T, rel=1e-5, abs=1e-7)


def test_reset_from_a_four_state_adds_the_turn_rate_prior() -> None:
    f = TurnEkf(np.array([1.0, 2.0, 3.0, 4.0]), np.eye(4), 0.0, q_turn=0.1, q_omega=1e-4, omega_sigma_rps=0.3,
                bias_sigma_db=2.0)  # fmt: skip
    assert f.x.shape == (6,) and f.x[4] == 0.0 and f.x[5] == 0.0  # (x, y, vx, vy, ω, power bias)
    assert f.p[4, 4] == pytest.approx(0.09) and np.all(f.p[4, :4] == 0.0)
    assert f.p[5, 5] == pytest.approx(4.0) and np.all(f.p[5, :5] == 0.0)
    assert f.bias == (0.0, pytest.approx(4.0))
    f.x[4] = 5.0
    f.limit_speed(10.0)
    assert abs(f.x[4]) <= 0.9 + 1e-12  # turn rate kept plausible (3 sigma of its prior)
