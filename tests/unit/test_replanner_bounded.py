"""Bounded replans: the time budget (driven by a fake clock), the bounded horizon and what is verified."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from companion.motion import mission_jammers_at
from companion.planning.bspline import UniformBSpline
from companion.planning.check import check_trajectory, clearance_m
from companion.planning.context import context_for, per_slot_jammers
from companion.planning.leg_profile import leg_positions
from companion.planning.pipeline.guide import guide_trajectory, with_hovers
from companion.planning.qp.protocol import QpSolution, QpStatus
from companion.planning.reasons import BudgetExhausted, InfeasibleKind
from companion.planning.replanner import HORIZON_SLOTS, WARM_OFF_PLAN_S, Replanner
from companion.planning.sca import ScaProblem, run_sca
from companion.planning.types import JammerEstimate, PlanResult, Trajectory, VehicleState
from uavdc.mission import Mission, load_mission, parse_mission

MISSION_DIR = Path(__file__).resolve().parents[2] / "missions"


def _estimates(m: Mission, t_s: float, radius_m: float = 5.0) -> list[JammerEstimate]:
    return [
        JammerEstimate(index=i, position=np.array(p, dtype=float), height_m=m.jammers[i].height_m, radius_m=radius_m)
        for i, p in enumerate(mission_jammers_at(m, t_s))
        if p is not None
    ]


def _long_mission() -> Mission:
    """Three SNs with 400 kbit each among the multi-sensor mission's jammers and obstacles (~300 slots)."""
    raw = load_mission(MISSION_DIR / "multi-sensor.json").model_dump(mode="json")
    raw["sensors"] = [dict(s, data_bits=400_000) for s in raw["sensors"][:3]]
    return parse_mission(raw)


class FakeClock:
    """Seconds that pass only when the test says so (here: per QP solve)."""

    def __init__(self) -> None:
        self.now_s = 0.0

    def __call__(self) -> float:
        return self.now_s


class _TimedSolver:
    """A QP backend whose every solve takes ``step_s`` on the fake clock; ``spoil`` corrupts its solutions."""

    def __init__(self, inner: Any, clock: FakeClock, step_s: float, spoil: bool) -> None:
        self._inner, self._clock, self._step_s, self._spoil = inner, clock, step_s, spoil

    @property
    def last_infeasible(self) -> bool:
        return bool(self._inner.last_infeasible)

    def compatible(self, problem: ScaProblem) -> bool:
        return bool(self._inner.compatible(problem))

    def solve(self, problem: ScaProblem, lin: Any) -> QpSolution:
        sol = self._inner.solve(problem, lin)
        self._clock.now_s += self._step_s
        if self._spoil:
            # 60 m sideways from the vehicle: no exact check passes such an iterate.
            return replace(sol, p=sol.p + np.array([0.0, 60.0, 0.0]))
        return sol


def _timed(rp: Replanner, clock: FakeClock, step_s: float, *, spoil: bool = False) -> list[int]:
    """Make every QP solve of ``rp`` take ``step_s``; returns the horizons of the subproblems solved."""
    horizons: list[int] = []
    get = rp.pool.get

    def timed_get(problem: ScaProblem, *, t_s: float | None = None) -> Any:
        horizons.append(problem.n_slots)
        return _TimedSolver(get(problem, t_s=t_s), clock, step_s, spoil)

    rp.pool.get = timed_get  # type: ignore[method-assign]
    return horizons


def _state_at(res: PlanResult, slot: int) -> VehicleState:
    tr = res.trajectory
    return VehicleState(t_s=float(tr.t_s[slot]), p=tr.p[slot].copy(), v=tr.v[slot].copy(), a=tr.a[slot].copy())


def _verified_slots(res: PlanResult) -> int:
    tr = res.trajectory
    return round((res.verified_until_s - float(tr.t_s[0])) / tr.slot_s)


def _flies_safely(m: Mission, res: PlanResult, until_s: float) -> None:
    """The spline the runtime builds from the whole trajectory keeps the limits and the obstacles up to ``until_s``."""
    tr = res.trajectory
    spline = UniformBSpline.from_states(tr.p, tr.v, tr.a, float(tr.t_s[0]), tr.slot_s)
    ts = np.linspace(float(tr.t_s[0]), until_s, int((until_s - tr.t_s[0]) * 20) + 2)
    p, v, a = spline.sample(ts)
    assert np.max(np.linalg.norm(v, axis=1)) <= m.vehicle.v_max_mps * 1.01
    assert np.max(np.linalg.norm(a, axis=1)) <= m.vehicle.a_max_mps2 * 1.01
    assert np.min(clearance_m(p, m)) >= 0.0
    assert np.min(p[:, 2]) >= m.vehicle.h_min_m - 0.2


# -- the SCA loop: every iterate checked, the best verified kept, the budget between iterations ---------


class _Scripted:
    """A QP backend that answers with prepared solutions, one per solve."""

    last_infeasible = False

    def __init__(self, solutions: list[QpSolution], clock: FakeClock) -> None:
        self._solutions = solutions
        self._clock = clock
        self.solves = 0

    def compatible(self, problem: ScaProblem) -> bool:
        return True

    def solve(self, problem: ScaProblem, lin: Any) -> QpSolution:
        sol = self._solutions[self.solves]
        self.solves += 1
        self._clock.now_s += 0.1
        return sol


def _solution(n: int, effort: float, objective: float) -> QpSolution:
    z = np.zeros((n + 1, 3))
    z[:, 0] = np.linspace(0.0, 10.0, n + 1)
    return QpSolution(
        p=z, v=np.zeros((n + 1, 3)), a=np.zeros((n + 1, 3)), j=np.zeros((n, 3)), objective=objective, effort=effort,
        slack_obstacle=np.zeros(n + 1), slack_rate=np.zeros(0), slack_data=np.zeros(0), status=QpStatus.OPTIMAL,
    )


def test_the_sca_keeps_its_best_verified_iterate_and_stops_when_the_budget_is_gone() -> None:
    m = load_mission(MISSION_DIR / "paper-no-jamming.json")
    n = 10
    ctx = context_for(m, None)
    problem = ScaProblem.build(m, ctx.channel, VehicleState.at_rest(m.start), n, ctx.jammers_xyh, np.zeros(1))
    clock = FakeClock()
    # Efforts 9, 5, 3, 1, 7; the check passes iterates 2 and 3 only; the budget ends after the fourth.
    sols = [_solution(n, e, o) for e, o in ((9.0, 9.0), (5.0, 8.0), (3.0, 7.0), (1.0, 6.0), (7.0, 5.0))]
    verified = {id(sols[1]), id(sols[2])}
    solver = _Scripted(sols, clock)
    out = run_sca(
        problem, sols[0].p, np.zeros((1, n + 1), dtype=bool), solver, max_iters=5, tol=0.0,
        accept=lambda s: id(s) in verified, stop_at_first=False, stop=lambda: clock() >= 0.4 - 1e-9,
    )
    assert solver.solves == 4 and out.out_of_time and out.iterations == 4
    assert out.best is sols[2]  # the least effort among the verified ones, never the (better) unverified sols[3]
    # Stopping at the first verified iterate instead:
    clock.now_s = 0.0
    first = run_sca(
        problem, sols[0].p, np.zeros((1, n + 1), dtype=bool), _Scripted(sols, clock), max_iters=5, tol=0.0,
        accept=lambda s: id(s) in verified, stop=lambda: False,
    )
    assert first.accepted and first.best is sols[1] and first.iterations == 2 and not first.out_of_time


# -- the replanner's budget ----------------------------------------------------------------------------


def test_an_exhausted_budget_returns_no_unverified_plan_and_keeps_the_last() -> None:
    m = load_mission(MISSION_DIR / "paper-dynamic-jamming.json")
    clock = FakeClock()
    rp = Replanner(m, clock=clock)
    bits = np.array([float(m.sensors[0].data_bits)])
    first = rp.replan(VehicleState.at_rest(m.start), _estimates(m, 0.0), bits, budget_ms=math.inf)
    assert first.feasible, first.reasons
    # Every later QP solve takes 100 ms and gives an iterate the exact check rejects; the budget is 250 ms.
    _timed(rp, clock, 0.1, spoil=True)
    state = _state_at(first, 2)
    res = rp.replan(state, _estimates(m, state.t_s), bits, budget_ms=250.0)
    assert not res.feasible
    assert res.stats.status == "budget"
    assert isinstance(res.why[0], BudgetExhausted) and res.why[0].kind is InfeasibleKind.BUDGET
    assert res.why[0].budget_ms == 250.0 and 250.0 <= res.why[0].elapsed_ms <= 250.0 + 100.0 + 1e-6
    assert "budget exhausted" in res.reasons[0]
    assert rp.last is first  # the runtime keeps flying the last verified plan


def test_with_no_plan_to_keep_the_budget_waits_for_a_verified_iterate() -> None:
    m = load_mission(MISSION_DIR / "paper-dynamic-jamming.json")
    clock = FakeClock()
    rp = Replanner(m, clock=clock)
    _timed(rp, clock, 0.1)
    bits = np.array([float(m.sensors[0].data_bits)])
    res = rp.replan(VehicleState.at_rest(m.start), _estimates(m, 0.0), bits, budget_ms=50.0)
    assert res.feasible, res.reasons  # the first plan: late but verified beats none
    assert res.stats.ms > 50.0


def test_a_budget_that_ends_the_compression_returns_the_best_verified_plan() -> None:
    m = load_mission(MISSION_DIR / "paper-dynamic-jamming.json")
    bits = np.array([float(m.sensors[0].data_bits)])
    jams = _estimates(m, 0.0)
    free = Replanner(m, horizon_slots=200)
    full = free.replan(VehicleState.at_rest(m.start), jams, bits, budget_ms=math.inf)
    assert full.feasible and "compress" in free.last_trace and full.stats.status != "budget"
    clock = FakeClock()
    rp = Replanner(m, clock=clock, horizon_slots=200)
    _timed(rp, clock, 0.1)
    res = rp.replan(VehicleState.at_rest(m.start), jams, bits, budget_ms=1.0)
    assert res.feasible, res.reasons
    assert res.stats.status == "budget"
    assert res.trajectory.n_slots >= full.trajectory.n_slots  # fewer compression trials at most
    ctx = context_for(m, jams, channel=rp.channel)
    tr = res.trajectory
    out = check_trajectory(m, ctx.channel, tr, per_slot_jammers(ctx, tr.p), bits, start=VehicleState.at_rest(m.start))
    assert out.feasible, out.reasons
    assert res.verified_until_s == pytest.approx(float(tr.t_s[-1]))


# -- the bounded horizon and what is verified ------------------------------------------------------------


def test_a_cold_replan_of_a_long_mission_optimises_a_bounded_head_and_verifies_it() -> None:
    m = _long_mission()
    clock = FakeClock()
    rp = Replanner(m, clock=clock)
    horizons = _timed(rp, clock, 0.0)
    bits = np.array([float(s.data_bits) for s in m.sensors])
    res = rp.replan(VehicleState.at_rest(m.start), _estimates(m, 0.0), bits)
    assert res.feasible, res.reasons
    assert res.trajectory.n_slots > 3 * HORIZON_SLOTS  # the whole mission is planned ...
    assert horizons and max(horizons) <= HORIZON_SLOTS  # ... but no subproblem exceeds the bound
    head = _verified_slots(res)
    assert HORIZON_SLOTS - 8 <= head <= HORIZON_SLOTS
    period_s = 1.0 / m.planner.replan_hz
    assert res.verified_until_s - res.trajectory.t_s[0] >= 5 * period_s
    # The exact check with the head as its window passes on its own; the data comes from head and tail.
    ctx = context_for(m, _estimates(m, 0.0), channel=rp.channel)
    tr = res.trajectory
    out = check_trajectory(
        m, ctx.channel, tr, per_slot_jammers(ctx, tr.p), bits, start=VehicleState.at_rest(m.start), window=head
    )
    assert out.feasible and out.verified_slots == head
    assert all(s.bits_collected >= s.bits_required for s in out.sensors)
    _flies_safely(m, res, res.verified_until_s)


def test_warm_replans_stay_within_the_bound_and_keep_the_tail() -> None:
    m = _long_mission()
    clock = FakeClock()
    rp = Replanner(m, clock=clock)
    horizons = _timed(rp, clock, 0.0)
    bits = np.array([float(s.data_bits) for s in m.sensors])
    res = rp.replan(VehicleState.at_rest(m.start), _estimates(m, 0.0), bits)
    for _ in range(4):
        prev = res
        state = _state_at(prev, 1)
        res = rp.replan(state, _estimates(m, state.t_s), bits)
        assert res.feasible, res.reasons
        assert rp.last_trace[0] == "warm"
        new, old = res.trajectory, prev.trajectory
        pin = _verified_slots(res)
        # Beyond the head the plan is the previous one, one slot on.
        assert np.allclose(new.p[pin + 1 : pin + 30], old.p[pin + 2 : pin + 31])
        assert res.verified_until_s - new.t_s[0] >= HORIZON_SLOTS - 8
        _flies_safely(m, res, res.verified_until_s)
    assert max(horizons) <= HORIZON_SLOTS


def test_check_window_verifies_the_head_only_and_says_how_far() -> None:
    base = load_mission(MISSION_DIR / "paper-no-jamming.json")
    m = base.model_copy(update={"obstacles": [], "goal": (500.0, 0.0, 30.0)})
    ctx = context_for(m, None)
    start = np.array([0.0, 0.0, 30.0])
    g = np.vstack([start, leg_positions(start, [500.0, 0.0, 30.0], 1.0, 10.0, 2.0)])  # 10 m/s, 2 m/s²
    tr = guide_trajectory(g, 0.0, 1.0)  # ends at (500, 0, 30) at rest
    v = tr.v.copy()
    v[30] = [40.0, 0.0, 0.0]  # a speed the vehicle cannot fly at slot 30
    bad = replace(tr, v=v)
    whole = check_trajectory(m, ctx.channel, bad, ctx.jammers_xyh, np.zeros(1))
    assert [r.kind for r in whole.reasons] == [InfeasibleKind.SPEED]
    assert whole.verified_slots <= 29
    head = check_trajectory(m, ctx.channel, bad, ctx.jammers_xyh, np.zeros(1), window=20)
    assert head.feasible and head.verified_slots == 20
    clean = check_trajectory(m, ctx.channel, tr, ctx.jammers_xyh, np.zeros(1))
    assert clean.feasible and clean.verified_slots == tr.n_slots


# -- warm starts: the plan the vehicle flies -------------------------------------------------------------


def test_a_request_before_the_newest_plan_warm_starts_from_the_plan_flown_then() -> None:
    m = load_mission(MISSION_DIR / "paper-dynamic-jamming.json")
    rp = Replanner(m)
    bits = np.array([float(m.sensors[0].data_bits)])
    first = rp.replan(VehicleState.at_rest(m.start), _estimates(m, 0.0), bits)
    later = _state_at(first, 4)
    second = rp.replan(later, _estimates(m, later.t_s), bits)
    assert second.feasible and rp.last is second
    # The runtime's lead shrank: the next request starts 2 s before the newest plan does.
    earlier = _state_at(first, 2)
    warm = rp.warm_start(earlier)
    assert warm is not None and np.allclose(warm.p[1:], first.trajectory.p[3:])
    # A state far from every kept plan (the vehicle is not flying any of them): no warm start.
    far_m = WARM_OFF_PLAN_S * m.vehicle.v_max_mps
    assert rp.warm_start(replace(earlier, p=earlier.p + np.array([0.0, 0.9 * far_m, 0.0]))) is not None
    assert rp.warm_start(replace(earlier, p=earlier.p + np.array([0.0, 1.1 * far_m, 0.0]))) is None
    # Undoing the newest plan (a plan never flown) leaves the one before.
    rp.last = first
    assert rp.last is first


def test_hovers_keep_the_tail_jerk_consistent_and_collect_the_missing_data() -> None:
    m = load_mission(MISSION_DIR / "paper-static-jamming.json")
    ctx = context_for(m, None)
    sn = np.asarray(m.sensors[0].position, dtype=float)
    g = np.column_stack([np.linspace(0.0, 500.0, 80), np.full(80, sn[1]), np.full(80, 30.0)])
    tr: Trajectory = guide_trajectory(g, 0.0, 1.0)
    jam = per_slot_jammers(ctx, tr.p)
    got = np.array([float(np.sum(ctx.channel.effective_rate_bps(tr.p[1:], 0, jam[1:])))])
    want = got + 30_000.0
    grown = with_hovers(ctx, tr, want, got, from_slot=10)
    assert grown.n_slots > tr.n_slots
    assert np.allclose(grown.p[:10], tr.p[:10]) and np.allclose(grown.v[:10], tr.v[:10])
    d = grown.slot_s
    step = grown.p[:-1] + grown.v[:-1] * d + grown.a[:-1] * d * d / 2 + grown.j * d**3 / 6
    assert np.allclose(step, grown.p[1:], atol=1e-9)  # the jerk-input model (12)-(14)
    jam2 = per_slot_jammers(ctx, grown.p)
    collected = float(np.sum(ctx.channel.effective_rate_bps(grown.p[1:], 0, jam2[1:])))
    assert collected >= want[0]
    assert np.allclose(grown.p[-1], tr.p[-1]) and np.allclose(grown.v[-1], 0.0)


def test_a_start_that_cannot_stop_above_h_min_is_infeasible_at_once() -> None:
    m = load_mission(MISSION_DIR / "paper-dynamic-jamming.json")
    clock = FakeClock()
    rp = Replanner(m, clock=clock)
    horizons = _timed(rp, clock, 0.1)
    bits = np.array([float(m.sensors[0].data_bits)])
    # 2 m above h_min, sinking at 3 m/s: the SCA's a_z (0.2 a_max) needs 4.5 m to stop it.
    sinking = VehicleState(t_s=5.0, p=np.array([50.0, 0.0, m.vehicle.h_min_m + 2.0]),
                           v=np.array([10.0, 0.0, -3.0]), a=np.zeros(3))
    res = rp.replan(sinking, _estimates(m, 5.0), bits)
    assert not res.feasible and [r.kind for r in res.why] == [InfeasibleKind.HEIGHT]
    assert horizons == []  # no subproblem was even set up
    # Level at the same height, it plans (the SCA's height margin gives way where the start needs it).
    level = replace(sinking, v=np.array([10.0, 0.0, 0.0]), p=np.array([50.0, 0.0, m.vehicle.h_min_m + 0.3]))
    ok = rp.replan(level, _estimates(m, 5.0), bits)
    assert ok.feasible, ok.reasons
    assert float(np.min(ok.trajectory.p[:, 2])) >= m.vehicle.h_min_m - 0.05


def test_when_a_sensor_needs_nothing_more_its_dwell_is_dropped_by_a_new_plan() -> None:
    m = _long_mission()
    rp = Replanner(m)
    bits = np.array([float(s.data_bits) for s in m.sensors])
    first = rp.replan(VehicleState.at_rest(m.start), _estimates(m, 0.0), bits)
    assert first.feasible, first.reasons
    state = _state_at(first, 1)
    warm = rp.replan(state, _estimates(m, state.t_s), bits)
    assert warm.feasible and "sn-done" not in rp.last_trace and rp.last_trace[0] == "warm"
    # The first SN is done (or the caller skips it): no hover over it is worth flying any more.
    done = bits.copy()
    done[0] = 0.0
    state = _state_at(warm, 1)
    res = rp.replan(state, _estimates(m, state.t_s), done)
    assert res.feasible, res.reasons
    assert rp.last_trace[:2] == ("sn-done", "cold")
    assert res.trajectory.n_slots < warm.trajectory.n_slots - 10
