"""Long plans as a sweep of bounded windows: size independent of the data, time near the data-limited bound."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from companion.planning.bounds import best_rate_bps, data_time_bound
from companion.planning.check import check_trajectory
from companion.planning.context import context_for, per_slot_jammers
from companion.planning.pipeline.finish import as_solution
from companion.planning.pipeline.guide import hover_height_m
from companion.planning.pipeline.sweep import SWEEP_CAP_SLOTS, SWEEP_POLISH_PROX, slice_trajectory, still_run
from companion.planning.planner import plan_mission
from companion.planning.qp.fallback import DenseWithSparseFallback
from companion.planning.qp.pool import SolverPool
from companion.planning.qp.protocol import QpSolver
from companion.planning.qp.sparse_piqp import SparsePiqpSolver
from companion.planning.sca import ScaConfig, ScaProblem, linearize, update_masks
from companion.planning.types import PlanResult, Trajectory, VehicleState
from uavdc.mission import Mission, load_mission

BENCH = Path(__file__).resolve().parents[2] / "bench" / "missions"


class _SizedPool(SolverPool):
    """The planner's pool, remembering the size of every SCA subproblem it was asked for."""

    def __init__(self) -> None:
        super().__init__()
        self.sizes: list[int] = []

    def get(self, problem: ScaProblem, *, t_s: float | None = None) -> QpSolver:
        self.sizes.append(problem.n_slots)
        return super().get(problem, t_s=t_s)


def _with_data(m: Mission, bits: float) -> Mission:
    raw = m.model_dump(mode="json")
    for s in raw["sensors"]:
        s["data_bits"] = int(bits)
    return Mission.model_validate(raw)


def _plan(m: Mission) -> tuple[PlanResult, list[int]]:
    pool = _SizedPool()
    return plan_mission(m, pool=pool), pool.sizes


def _duration(res: PlanResult) -> float:
    return float(res.trajectory.t_s[-1] - res.trajectory.t_s[0])


def _transit(m: Mission) -> float:
    return _duration(plan_mission(_with_data(m, 0.0)))


# At 20 Mbit the dwell dominates (within 15 % of the bound); at 5 Mbit each dwell's fixed cost (stop,
# descent, climb: docs/planning-at-scale.md, "Limits") is a larger share.
@pytest.mark.parametrize(("mbit", "within"), [(5.0, 1.2), (20.0, 1.15)])
def test_long_dwell_plans_in_bounded_windows_near_the_data_bound(mbit: float, within: float) -> None:
    m = _with_data(load_mission(BENCH / "one-sn-20m.json"), mbit * 1e6)
    res, sizes = _plan(m)
    assert res.feasible, res.reasons
    # No SCA subproblem is longer than a window, however long the dwell.
    assert sizes and max(sizes) <= SWEEP_CAP_SLOTS + 3
    assert res.sensors[0].bits_collected >= m.sensors[0].data_bits
    bound = data_time_bound(m, _transit(m))
    assert _duration(res) <= within * bound.total_s
    assert _duration(res) >= 0.9 * bound.total_s  # a bound: no plan is much faster than it
    # The plan passes the exact check on its own: flight from the start, the data, the end at rest.
    ctx = context_for(m, None)
    jam = per_slot_jammers(ctx, res.trajectory.p)
    chk = check_trajectory(m, ctx.channel, res.trajectory, jam, [m.sensors[0].data_bits])
    assert chk.feasible, chk.reasons
    assert chk.verified_slots == res.trajectory.n_slots


def test_sweep_work_does_not_grow_with_the_data() -> None:
    base = load_mission(BENCH / "one-sn-20m.json")
    small, small_sizes = _plan(_with_data(base, 5e6))
    large, large_sizes = _plan(_with_data(base, 20e6))
    assert small.feasible and large.feasible
    assert _duration(large) > 2.5 * _duration(small)  # four times the data: mostly a longer hover
    # ... and about the same SCA work: the hover slots are taken as they are.
    assert len(large_sizes) <= len(small_sizes) + 2
    assert large.stats.iterations <= small.stats.iterations + 10


def test_four_sensors_with_3_mbit_each_plan_near_the_bound() -> None:
    m = load_mission(BENCH / "four-sn-3m.json")
    res, sizes = _plan(m)
    assert res.feasible, res.reasons
    assert max(sizes) <= SWEEP_CAP_SLOTS + 3
    assert all(s.bits_collected >= s.bits_required for s in res.sensors)
    assert _duration(res) <= 1.15 * data_time_bound(m, _transit(m)).total_s


def test_the_hover_is_over_the_sensor_at_the_lowest_planned_height() -> None:
    m = load_mission(BENCH / "one-sn-20m.json")
    res, _ = _plan(m)
    traj = res.trajectory
    at_rest = np.linalg.norm(traj.v, axis=1) < 1e-9
    hover = traj.p[at_rest & (traj.p[:, 2] < 20.0)]
    assert hover.shape[0] > 400
    sn = np.asarray(m.sensors[0].position, dtype=float)
    assert np.allclose(hover[:, :2], sn[None, :2], atol=0.5)
    assert np.allclose(hover[:, 2], hover_height_m(m, None), atol=0.1)


def _traj(p: np.ndarray, v: np.ndarray, a: np.ndarray) -> Trajectory:
    n = p.shape[0]
    return Trajectory(t_s=np.arange(n, dtype=float), p=p, v=v, a=a, j=np.diff(a, axis=0))


def test_still_run_counts_the_slots_at_rest_before_the_first_motion() -> None:
    p = np.zeros((8, 3))
    v = np.zeros((8, 3))
    a = np.zeros((8, 3))
    a[5, 0] = 1.0  # starts to move at slot 5
    assert still_run(_traj(p, v, a)) == 4
    v[0, 1] = 0.5
    assert still_run(_traj(p, v, a)) == 0
    part = slice_trajectory(_traj(p, v, a), 2, 6)
    assert part.p.shape[0] == 5 and part.j.shape[0] == 4


def test_best_rate_is_at_least_the_rate_anywhere_flyable() -> None:
    m = load_mission(BENCH / "four-sn-3m.json")
    ctx = context_for(m, None)
    rng = np.random.default_rng(7)
    for k, sensor in enumerate(m.sensors):
        best, where = best_rate_bps(ctx, k)
        assert m.vehicle.h_min_m - 1e-9 <= where[2] <= m.vehicle.h_max_m + 1e-9
        pts = np.asarray(sensor.position, dtype=float) + rng.uniform(-60, 60, size=(500, 3))
        pts[:, 2] = rng.uniform(m.vehicle.h_min_m, 60.0, size=500)
        jam = np.broadcast_to(ctx.jammers_xyh[None], (500, *ctx.jammers_xyh.shape))
        assert best >= float(np.max(ctx.channel.rate_bps(pts, k, jam))) * (1 - 1e-9)


def test_a_short_swept_plan_is_polished_whole_and_a_long_hover_is_not(monkeypatch: pytest.MonkeyPatch) -> None:
    import companion.planning.pipeline.sweep as sweep

    multi = load_mission(BENCH.parent.parent / "missions" / "multi-sensor.json")
    polished, sizes = _plan(multi)
    monkeypatch.setattr(sweep, "SWEEP_POLISH_SLOTS", 0)
    windows, window_sizes = _plan(multi)
    assert polished.feasible and windows.feasible
    assert "windows" in polished.notes[-1]  # swept, then polished whole
    assert max(window_sizes) <= SWEEP_CAP_SLOTS + 3 and max(sizes) == polished.trajectory.n_slots
    # Freed from the windows' pins, Algorithm 4 lowers the effort (24) a good deal, to its fixed point.
    assert polished.stats.objective <= 0.8 * windows.stats.objective  # about -32 %
    assert polished.stats.status == "converged"
    assert all(s.bits_collected >= s.bits_required for s in polished.sensors)


def test_the_polish_qp_starts_warm_from_the_plan_it_polishes() -> None:
    multi = load_mission(BENCH.parent.parent / "missions" / "multi-sensor.json")
    plan = plan_mission(multi)
    tr, ctx = plan.trajectory, context_for(multi, None)
    bits = np.array([s.data_bits for s in multi.sensors], dtype=float)
    config = replace(ScaConfig(), prox_data=SWEEP_POLISH_PROX, prox_min=SWEEP_POLISH_PROX)
    problem = ScaProblem.build(
        multi, ctx.channel, VehicleState.at_rest(multi.start), tr.n_slots, per_slot_jammers(ctx, tr.p), bits,
        config=config,
    )
    kappa, lam_xy, lam_z = update_masks(problem, tr.p, None, None)
    lin = linearize(problem, tr.p, kappa, lam_xy, lam_z, config.prox_data)
    cold, warm = (DenseWithSparseFallback(problem, SparsePiqpSolver) for _ in range(2))
    assert warm.seed_if_cold(problem, lin, as_solution(tr, problem))
    assert not warm.seed_if_cold(problem, lin, as_solution(tr, problem))  # once an active set is kept
    from_cold, from_plan = cold.solve(problem, lin), warm.solve(problem, lin)
    # From nothing, the 142-slot QP is a large cold start handed to the interior point; from the plan's
    # active rows the active-set method solves it itself, to the same optimum.
    assert cold.dense.last_gave_up and not warm.dense.last_gave_up
    assert from_plan.objective == pytest.approx(from_cold.objective, rel=1e-4)


def test_a_sensor_behind_a_row_of_narrow_gaps_is_planned() -> None:
    from bench.scaling import BASE, mission

    # One SN behind a row of cylinders whose inflated discs leave 4 m gaps: the guide used to thread
    # one at speed and the first window failed by 9 m; now it goes round through the row's opening.
    m = mission(load_mission(BASE), 1, 20, 2000)
    result = plan_mission(m)
    assert result.feasible, [str(w) for w in result.why]
    assert result.min_clearance_m >= 0.0
    assert all(s.bits_collected >= s.bits_required for s in result.sensors)


def test_the_last_window_of_a_long_hover_is_compressed(monkeypatch: pytest.MonkeyPatch) -> None:
    import companion.planning.pipeline.sweep as sweep

    # One SN, 2 Mbit: a hover too long to polish the plan whole; the last window (the climb and the
    # transit to the goal) is the guide's timing unless it is compressed.
    m = _with_data(load_mission(BENCH / "one-sn-20m.json"), 2e6)
    compressed, _ = _plan(m)
    monkeypatch.setattr(sweep, "_finished_end", lambda run, opts, state, bits, result: result)
    guide_timed, _ = _plan(m)
    assert compressed.feasible and guide_timed.feasible
    assert "windows" in compressed.notes[-1]
    assert _duration(compressed) <= _duration(guide_timed) - 5.0
    assert all(s.bits_collected >= s.bits_required for s in compressed.sensors)
