"""Condensed SCA subproblem (jerks only, DAQP): same solution as the sparse model, warm starts, fallback."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from companion.planning.context import context_for, per_slot_jammers
from companion.planning.dynamics import rollout
from companion.planning.initial_path import build_initial_path
from companion.planning.pipeline.horizon import initial_horizon, stretch
from companion.planning.qp.dense_daqp import DenseDaqpSolver
from companion.planning.qp.dense_rows import DATA, EQ, member
from companion.planning.qp.fallback import DenseWithSparseFallback
from companion.planning.qp.pool import DENSE_MAX_SLOTS, SolverPool
from companion.planning.qp.protocol import QpBackend
from companion.planning.qp.sparse_piqp import SparsePiqpSolver
from companion.planning.sca import Linearization, ScaProblem, linearize, run_sca, update_masks
from companion.planning.types import VehicleState
from uavdc.errors import SolverFailed
from uavdc.mission import Mission, load_mission

MISSIONS = sorted((Path(__file__).resolve().parents[2] / "missions").glob("*.json"))
DYNAMIC = MISSIONS[0].parent / "paper-dynamic-jamming.json"


def _first(m: Mission) -> tuple[ScaProblem, Linearization, np.ndarray, np.ndarray]:
    ctx = context_for(m, None)
    state = VehicleState.at_rest(m.start)
    bits = np.array([s.data_bits for s in m.sensors], dtype=float)
    init = build_initial_path(m, ctx.channel, state, ctx.jammers_xyh, bits)
    n = initial_horizon(init, state, m)
    p, kappa = stretch(init, n)
    problem = ScaProblem.build(m, ctx.channel, state, n, per_slot_jammers(ctx, p), bits)
    _, lxy, lz = update_masks(problem, p, None, None)
    return problem, linearize(problem, p, kappa, lxy, lz, problem.config.prox_data), p, kappa


def _shortened(problem: ScaProblem, lin: Linearization, n: int) -> tuple[ScaProblem, Linearization]:
    """The first n slots of a subproblem, ending where the reference is at slot n (a receding head)."""
    p = lin.p_ref[: n + 1]
    short = replace(problem, n_slots=n, goal=p[n].copy(), jammers=problem.jammers[: n + 1])
    k = lin.kappa[:, : n + 1]
    _, lxy, lz = update_masks(short, p, None, None)
    return short, linearize(short, p, k, lxy, lz, short.config.prox_data)


@pytest.mark.parametrize("path", MISSIONS, ids=[p.stem for p in MISSIONS])
def test_condensed_solution_equals_the_sparse_one(path: Path) -> None:
    problem, lin, _, _ = _first(load_mission(path))
    cached = SolverPool(QpBackend.DENSE_DAQP).get(problem)
    if problem.n_slots > DENSE_MAX_SLOTS:
        # Too long for the condensed form's conditioning: the pool hands out the sparse model.
        assert isinstance(cached, SparsePiqpSolver)
        problem, lin = _shortened(problem, lin, DENSE_MAX_SLOTS)
    else:
        assert isinstance(cached, DenseWithSparseFallback)
    sparse = SparsePiqpSolver(problem).solve(problem, lin)
    dense = DenseDaqpSolver(problem).solve(problem, lin)
    # An interior point's objective is exact to about its own tolerance: 5.5e-7 apart on paper-data-500k's
    # 0.0226 on an AMD EPYC (AVX2 kernels), within 1e-7 on the Intel Xeon the bound was first set on.
    assert dense.objective == pytest.approx(sparse.objective, rel=1e-5, abs=1e-6)
    # Positions agree to centimetres, except in the last slots of a shortened head, whose pinned end leaves
    # them weakly determined (three-sensors-long-dwell: 0.13 m at slot 194 of 200, objectives equal to 1e-7).
    tail = problem.n_slots - 20 if problem.n_slots >= DENSE_MAX_SLOTS else problem.n_slots + 1
    assert np.max(np.abs(dense.p[:tail] - sparse.p[:tail])) < 0.05
    assert np.max(np.abs(dense.p - sparse.p)) < 0.25
    assert np.max(np.abs(dense.slack_obstacle - sparse.slack_obstacle)) < 1e-3
    # The states are the rollout of the jerks (12)-(14) from the start state.
    p, v, a = rollout(problem.p0, problem.v0, problem.a0, dense.j, problem.slot_s)
    assert np.allclose(p, dense.p, atol=1e-6) and np.allclose(v, dense.v, atol=1e-6)
    assert np.allclose(a, dense.a, atol=1e-6)


def test_soft_subproblem_matches_the_sparse_slacks() -> None:
    # An obstacle row that no trajectory can meet (the goal inside it): the slack carries it.
    m = load_mission(DYNAMIC)
    problem, lin, _, _ = _first(m)
    rows = slice(-4, -1)  # slots N-3..N-1, within reach of the goal only
    rhs = lin.obs_rhs.copy()
    rhs[rows, 0] += 500.0
    act = lin.obs_active.copy()
    act[rows, 0] = True
    lam_xy = lin.lam_xy.copy()
    lam_xy[rows, 0] = 0.0
    hard = replace(lin, obs_rhs=rhs, obs_active=act, lam_xy=lam_xy, lam_z=1.0 - lam_xy)
    solver = DenseDaqpSolver(problem)
    dense = solver.solve(problem, hard)
    sparse = SparsePiqpSolver(problem).solve(problem, hard)
    assert solver.last_soft
    # Only slacks some row uses are variables: most slots have no obstacle row to soften.
    assert 0 < solver.last_slack_vars < problem.n_slots + 2 * problem.n_sensors
    assert np.max(dense.slack_obstacle) > 1.0
    assert dense.objective == pytest.approx(sparse.objective, rel=1e-4)
    assert np.max(np.abs(dense.p - sparse.p)) < 0.05


def test_warm_start_from_the_last_active_set_needs_fewer_iterations() -> None:
    problem, lin, _, _ = _first(load_mission(DYNAMIC))
    solver = DenseDaqpSolver(problem)
    cold = solver.solve(problem, lin)
    cold_iters, cold_rounds = solver.last_iterations, solver.last_rounds
    warm = solver.solve(problem, lin)
    assert cold_iters > 5
    assert solver.last_iterations < cold_iters / 4
    assert solver.last_rounds <= cold_rounds
    assert np.max(np.abs(warm.p - cold.p)) < 1e-6
    solver.forget()
    solver.solve(problem, lin)
    assert solver.last_iterations == cold_iters  # forgotten: a cold start again


def test_working_set_leaves_out_rows_and_still_meets_all_of_them() -> None:
    problem, lin, _, _ = _first(load_mission(DYNAMIC))
    solver = DenseDaqpSolver(problem)
    sol = solver.solve(problem, lin)
    n_rows_all = 9 + problem.n_slots * 2 * (2 * problem.facet_normals.shape[0] + 3)  # a lower bound
    assert solver.last_rows < n_rows_all / 4
    # Every polytope row holds although most were never given to the solver.
    c = problem.facet_normals
    assert np.all(np.abs(sol.v[1:, :2] @ c.T) <= problem.v_h_lim + 1e-5)
    assert np.all(np.abs(sol.a[1:, :2] @ c.T) <= problem.a_h_lim + 1e-5)
    assert np.all(sol.p[1:, 2] >= problem.h_min - 1e-5)


def test_active_set_shifts_with_the_receding_horizon() -> None:
    problem, lin, _, _ = _first(load_mission(DYNAMIC))
    solver = DenseDaqpSolver(problem)
    solver.align(10.0)
    solver.solve(problem, lin)

    def decode(codes: np.ndarray) -> set[tuple[int, int, int]]:
        return {(int(c // 10**10), int((c // 10**4) % 10**6), int(c % 10**4)) for c in codes}

    before = decode(solver.active_codes)
    solver.align(12.0)  # two slots later
    after = decode(solver.active_codes)
    fixed = {r for r in before if r[0] in (EQ, DATA) or r[1] == 0}
    moved = {(k, n - 2, i) for k, n, i in before - fixed if n > 2}
    assert len(before - fixed) > len(moved) > 0  # rows of slots 1-2 are gone, the rest moved
    assert after == fixed | moved


def test_sca_with_the_dense_pool_matches_the_sparse_sca() -> None:
    m = load_mission(DYNAMIC)
    problem, _, p, kappa = _first(m)
    tol = m.planner.sca_tol
    dense = run_sca(problem, p, kappa, SolverPool(QpBackend.DENSE_DAQP).get(problem), max_iters=8, tol=tol)
    sparse = run_sca(problem, p, kappa, SolverPool(QpBackend.SPARSE_PIQP).get(problem), max_iters=8, tol=tol)
    assert dense.iterations == sparse.iterations
    assert dense.solution.objective == pytest.approx(sparse.solution.objective, rel=1e-3)
    assert np.max(np.abs(dense.solution.p - sparse.solution.p)) < 0.5


def test_pool_falls_back_to_the_sparse_model_when_the_active_set_method_fails(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    problem, lin, _, _ = _first(load_mission(DYNAMIC))
    pool = SolverPool(QpBackend.DENSE_DAQP)
    solver = pool.get(problem)
    assert isinstance(solver, DenseWithSparseFallback)

    def cycling(*_args: object) -> None:
        raise SolverFailed("condensed subproblem (daqp): exit flag -2")

    monkeypatch.setattr(solver.dense, "solve", cycling)
    sol = solver.solve(problem, lin)
    assert solver.fallbacks == 1 and pool.sparse_builds == 1  # one sparse structure, used once
    ref = SparsePiqpSolver(problem).solve(problem, lin)
    assert sol.objective == pytest.approx(ref.objective, rel=1e-6)
    assert not solver.last_infeasible


def test_seeding_from_the_interior_point_solution_starts_the_active_set_method_warm() -> None:
    problem, lin, _, _ = _first(load_mission(DYNAMIC))
    cold = DenseDaqpSolver(problem)
    cold.solve(problem, lin)
    sparse = SparsePiqpSolver(problem).solve(problem, lin)
    seeded = DenseDaqpSolver(problem)
    seeded.seed(problem, lin, sparse)
    sol = seeded.solve(problem, lin)
    assert seeded.last_iterations < cold.last_iterations / 2
    assert np.max(np.abs(sol.p - sparse.p)) < 0.05


def test_a_large_cold_start_with_slacks_is_left_to_the_sparse_model() -> None:
    problem, lin, _, _ = _first(load_mission(DYNAMIC))
    rows = slice(-4, -1)  # an unreachable obstacle row near the goal: the slacks are needed
    rhs = lin.obs_rhs.copy()
    rhs[rows, 0] += 500.0
    act = lin.obs_active.copy()
    act[rows, 0] = True
    lam_xy = lin.lam_xy.copy()
    lam_xy[rows, 0] = 0.0
    hard = replace(lin, obs_rhs=rhs, obs_active=act, lam_xy=lam_xy, lam_z=1.0 - lam_xy)
    pool = SolverPool(QpBackend.DENSE_DAQP)
    solver = pool.get(problem)
    assert isinstance(solver, DenseWithSparseFallback)
    solver.dense.cold_soft_limit = 1  # every cold start with slacks is "large"
    first = solver.solve(problem, hard)
    assert solver.dense.last_gave_up and solver.fallbacks == 0 and pool.sparse_builds == 1
    second = solver.solve(problem, hard)  # warm from the seeded active set, by DAQP
    assert not solver.dense.last_gave_up and solver.dense.last_soft
    assert second.objective == pytest.approx(first.objective, rel=1e-4)


def test_member_is_isin() -> None:
    rng = np.random.default_rng(3)
    for n_of in (0, 1, 7, 300):
        of = rng.integers(0, 500, n_of).astype(np.int64)
        codes = rng.integers(0, 600, 400).astype(np.int64)
        assert np.array_equal(member(codes, of), np.isin(codes, of))
    assert member(np.zeros(0, dtype=np.int64), np.arange(3)).shape == (0,)
