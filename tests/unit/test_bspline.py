"""Uniform cubic B-spline (eqs. 64-67): matrix form, continuity, start-state reproduction, clamping."""

from __future__ import annotations

import numpy as np
import pytest

from companion.planning.bspline import M4, M4_PRINTED, UniformBSpline, control_points, knot_state, sample_positions
from companion.planning.dynamics import rollout


def _random_spline(seed: int = 0, n: int = 12, dt: float = 0.5, t0: float = 3.0) -> UniformBSpline:
    rng = np.random.default_rng(seed)
    return UniformBSpline.from_controls(np.cumsum(rng.normal(0.0, 2.0, (n, 3)), axis=0), t0, dt)


def test_corrected_basis_is_a_partition_of_unity_and_printed_one_is_not() -> None:
    s = np.linspace(0.0, 1.0, 11)
    basis = np.stack([np.ones_like(s), s, s * s, s**3], axis=1)
    assert np.allclose((basis @ M4).sum(axis=1), 1.0)
    assert not np.allclose((basis @ M4_PRINTED).sum(axis=1), 1.0)
    assert np.all(basis @ M4 >= -1e-12)


def test_fast_evaluation_matches_matrix_form() -> None:
    sp = _random_spline()
    q = sp.control
    rng = np.random.default_rng(1)
    for t in rng.uniform(sp.t0_s, sp.t_end_s, 200):
        u = (t - sp.t0_s) / sp.dt_s
        m = min(int(u), sp.n_segments - 1)
        s = u - m
        p_ref = np.array([1.0, s, s * s, s**3]) @ M4 @ q[m : m + 4]  # (64)-(66)
        v_ref = np.array([0.0, 1.0, 2 * s, 3 * s * s]) @ M4 @ q[m : m + 4] / sp.dt_s
        a_ref = np.array([0.0, 0.0, 2.0, 6 * s]) @ M4 @ q[m : m + 4] / sp.dt_s**2
        p, v, a = sp.evaluate(float(t))
        assert isinstance(p[0], float) and isinstance(v[0], float) and isinstance(a[0], float)
        assert np.allclose(p, p_ref) and np.allclose(v, v_ref) and np.allclose(a, a_ref)
    ts = rng.uniform(sp.t0_s - 1.0, sp.t_end_s + 1.0, 300)
    ps, vs, as_ = sp.sample(ts)
    fast = np.array([np.concatenate(sp.evaluate(float(t))) for t in ts])
    assert np.allclose(fast, np.hstack([ps, vs, as_]))
    assert np.allclose(sample_positions(q, sp.t0_s, sp.dt_s, ts), ps)


def test_control_points_are_the_ones_from_points_uses() -> None:
    rng = np.random.default_rng(4)
    pts = np.cumsum(rng.normal(0.0, 3.0, (9, 3)), axis=0)
    start = (pts[0], rng.normal(0.0, 1.0, 3), rng.normal(0.0, 1.0, 3))
    for state in (None, start):
        for rest in (True, False):
            sp = UniformBSpline.from_points(pts, 1.0, 0.5, state, end_at_rest=rest)
            assert np.array_equal(control_points(pts, 0.5, state, end_at_rest=rest), sp.control)


def test_c2_continuity_at_knots_and_derivatives_by_finite_differences() -> None:
    sp = _random_spline(seed=2)
    eps = 1e-6
    for m in range(1, sp.n_segments):
        t = sp.t0_s + m * sp.dt_s
        left = sp.evaluate(t - eps)
        right = sp.evaluate(t + eps)
        for i in range(3):
            assert np.allclose(left[i], right[i], atol=1e-4)
    h = 1e-4
    for t in np.linspace(sp.t0_s + 0.01, sp.t_end_s - 0.01, 37):
        p_m, v_m, _ = sp.evaluate(t - h)
        _p_0, v_0, a_0 = sp.evaluate(t)
        p_p, v_p, _ = sp.evaluate(t + h)
        assert np.allclose(v_0, (np.array(p_p) - np.array(p_m)) / (2 * h), atol=1e-5)
        assert np.allclose(a_0, (np.array(v_p) - np.array(v_m)) / (2 * h), atol=1e-4)


def test_start_state_is_reproduced_exactly() -> None:
    rng = np.random.default_rng(3)
    pts = np.cumsum(rng.normal(0.0, 3.0, (15, 3)), axis=0)
    p0, v0, a0 = np.array([1.0, -2.0, 30.0]), np.array([4.0, 0.5, -1.0]), np.array([-0.3, 2.0, 0.1])
    sp = UniformBSpline.from_points(pts, 10.0, 0.2, start_state=(p0, v0, a0))
    p, v, a = sp.evaluate(10.0)
    assert np.allclose(p, p0, atol=1e-12) and np.allclose(v, v0, atol=1e-12) and np.allclose(a, a0, atol=1e-12)
    kp, kv, ka = knot_state(sp.control[0], sp.control[1], sp.control[2], 0.2)
    assert np.allclose(kp, p0) and np.allclose(kv, v0) and np.allclose(ka, a0)
    # Before t0 it clamps to the start state rather than extrapolating.
    assert np.allclose(sp.evaluate(9.0)[0], p0)


def test_from_points_follows_the_points_and_ends_at_rest() -> None:
    line = np.array([[0.0, 0.0, 30.0]]) + np.arange(10)[:, None] * np.array([[2.0, 1.0, 0.0]])
    sp = UniformBSpline.from_points(line, 0.0, 1.0)
    for i in range(line.shape[0] - 1):
        p, v, _ = sp.evaluate(float(i))
        assert np.allclose(p, line[i]) and np.allclose(v, [2.0, 1.0, 0.0])
    p_end, _v_end, _a_end = sp.evaluate(sp.t_end_s)
    assert np.allclose(p_end, line[-1])
    p_after, v_after, a_after = sp.evaluate(sp.t_end_s + 5.0)
    assert np.allclose(p_after, line[-1]) and v_after == (0.0, 0.0, 0.0) and a_after == (0.0, 0.0, 0.0)
    # Just before the end the motion is already coming to rest (C² into the hold).
    _, v_near, a_near = sp.evaluate(sp.t_end_s - 1e-6)
    assert np.allclose(v_near, 0.0, atol=1e-5) and np.allclose(a_near, 0.0, atol=1e-4)


def test_bad_inputs_raise() -> None:
    with pytest.raises(ValueError):
        UniformBSpline.from_controls(np.zeros((3, 3)), 0.0, 1.0)
    with pytest.raises(ValueError):
        UniformBSpline.from_controls(np.zeros((5, 3)), 0.0, 0.0)
    with pytest.raises(ValueError):
        UniformBSpline.from_points(np.zeros((1, 3)), 0.0, 1.0)


def test_from_states_is_the_planned_jerk_model_trajectory_and_keeps_its_acceleration_limit() -> None:
    """The setpoint spline through a plan's states reproduces (12)-(14) exactly: knots and in between.

    Taking the points themselves as control points (the paper's smoothing) overshoots the planned
    acceleration at jerk switches; the states' control points do not.
    """
    rng = np.random.default_rng(7)
    dt = 0.5
    jerk = np.repeat(rng.choice([-8.0, 8.0], (10, 3)), 2, axis=0)  # bang-bang jerk, switching every 2 slots
    p, v, a = rollout(np.zeros(3), np.array([3.0, 0.0, 0.0]), np.zeros(3), jerk, dt)
    sp = UniformBSpline.from_states(p, v, a, 2.0, dt)
    knots = 2.0 + dt * np.arange(p.shape[0])
    pk, vk, ak = sp.sample(knots)
    assert np.allclose(pk, p, atol=1e-9) and np.allclose(vk, v, atol=1e-9) and np.allclose(ak, a, atol=1e-9)
    # Between knots: the closed-form constant-jerk motion of each slot.
    tau = 0.3 * dt
    mid = sp.sample(knots[:-1] + tau)[0]
    exact = p[:-1] + v[:-1] * tau + 0.5 * a[:-1] * tau**2 + jerk * tau**3 / 6.0
    assert np.allclose(mid, exact, atol=1e-9)
    ts = np.linspace(2.0, knots[-1], 400)  # the plan's span (it ends moving: then it is brought to rest)
    a_max_plan = float(np.max(np.linalg.norm(a, axis=1)))
    assert float(np.max(np.linalg.norm(sp.sample(ts)[2], axis=1))) <= a_max_plan + 1e-9
    smoothed = UniformBSpline.from_points(p, 2.0, dt, (p[0], v[0], a[0]))
    assert float(np.max(np.linalg.norm(smoothed.sample(ts)[2], axis=1))) > 1.05 * a_max_plan


def test_from_states_starts_in_the_given_state_and_rests_at_the_end() -> None:
    rng = np.random.default_rng(8)
    p, v, a = rollout(np.zeros(3), np.ones(3), np.zeros(3), rng.normal(0.0, 1.0, (6, 3)), 1.0)
    start = (p[0] + 0.01, v[0] - 0.02, a[0] + 0.03)  # the commanded state, a hair off the plan's
    sp = UniformBSpline.from_states(p, v, a, 0.0, 1.0, start)
    p0, v0, a0 = sp.evaluate(0.0)
    assert np.allclose(p0, start[0]) and np.allclose(v0, start[1]) and np.allclose(a0, start[2])
    # The plan does not end at rest: three more segments bring it to rest on its last point.
    assert sp.n_segments == p.shape[0] - 1 + 3
    pe, ve, ae = sp.evaluate(sp.t_end_s)
    assert np.allclose(pe, p[-1]) and np.allclose(ve, 0.0) and np.allclose(ae, 0.0)
    with pytest.raises(ValueError):
        UniformBSpline.from_states(p[:1], v[:1], a[:1], 0.0, 1.0)
