"""The first plan of a flight: the whole mission from the hover the climb ends in (``Replanner.plan_ahead``),
which the replans then start warm from; and the replan loop that asks for it (fake clock, scripted planner),
after the climb or, for a setpoint climb, during it."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

import companion.planning.pipeline.run as run_module
from bench.oracle import flown_mission, plan_transit_s
from companion.motion import mission_jammers_at
from companion.planning.bspline import UniformBSpline
from companion.planning.replanner import Replanner
from companion.planning.types import InitialPath, JammerEstimate, PlanResult, VehicleState
from companion.runtime.climb import CLIMB_V_MPS, vertical_spline
from companion.runtime.control import Authority
from companion.runtime.phases import Phase
from companion.runtime.replan_loop import AHEAD_CLIMB_SHARE, AHEAD_LEAD_FACTOR
from companion.runtime.sources import SplineSource
from tests.support.replan_harness import ReplanHarness, jerk_plan, plan_result, spline_source
from uavdc.mission import Mission, load_mission

ROOT = Path(__file__).resolve().parents[2]


def _mission(name: str) -> Mission:
    return flown_mission(load_mission(ROOT / "missions" / f"{name}.json"))


def _jammers(m: Mission, t_s: float) -> list[JammerEstimate]:
    return [JammerEstimate(index=i, position=np.array(p, dtype=float), height_m=m.jammers[i].height_m, radius_m=0.0)
            for i, p in enumerate(mission_jammers_at(m, t_s)) if p is not None]


def _bits(m: Mission) -> np.ndarray:
    return np.array([s.data_bits for s in m.sensors], dtype=float)


def test_the_plan_ahead_is_faster_than_a_first_bounded_replan_and_the_replans_keep_its_timing() -> None:
    m = _mission("paper-static-jamming")
    hover = VehicleState.at_rest(m.start, t_s=20.0)
    bounded = Replanner(m).replan(hover, _jammers(m, 20.0), _bits(m), budget_ms=math.inf)
    planner = Replanner(m)
    ahead = planner.plan_ahead(hover, _jammers(m, 20.0), _bits(m))
    assert ahead.feasible and bounded.feasible, (ahead.reasons, bounded.reasons)
    assert planner.last_trace[:2] == ("ahead", "cold") and "compress" in planner.last_trace
    t_ahead, t_bounded = plan_transit_s(ahead, m), plan_transit_s(bounded, m)
    assert t_ahead is not None and t_bounded is not None
    assert t_ahead <= 0.9 * t_bounded  # the whole horizon compressed, not the guide's timing
    assert planner.last is ahead  # kept like a replan: the next one starts from it
    # Flown perfectly, a replan every second starts warm from it and ends when it does.
    plan = ahead
    for t in (21.0, 22.0, 23.0):
        tr = plan.trajectory
        i = round((t - float(tr.t_s[0])) / tr.slot_s)
        plan = planner.replan(VehicleState(t_s=t, p=tr.p[i], v=tr.v[i], a=tr.a[i]), _jammers(m, t), _bits(m),
                              budget_ms=250.0)
        assert plan.feasible and planner.last_trace[0] == "warm", planner.last_trace
    assert abs(float(plan.trajectory.t_s[-1]) - float(ahead.trajectory.t_s[-1])) <= 3 * m.planner.slot_s


def test_a_plan_ahead_that_finds_nothing_says_why_and_keeps_nothing() -> None:
    m = _mission("paper-static-jamming")
    # A start above h_max: no plan of the jerk model brings it into the band, whole horizon or bounded head.
    high = VehicleState.at_rest([m.start[0], m.start[1], m.vehicle.h_max_m + 20.0])
    planner = Replanner(m)
    res = planner.plan_ahead(high, _jammers(m, 0.0), _bits(m), budget_ms=1000.0)
    assert not res.feasible and any("outside" in r for r in res.reasons), res.reasons
    assert "bounded" in planner.last_trace  # the receding horizon was tried too, once
    assert planner.last is None


def test_a_plan_ahead_whose_only_sn_has_no_corridor_now_flies_on_and_says_why() -> None:
    """A jammer estimated right over the only SN: in flight the SN is skipped for now (the runtime takes it
    back when a corridor returns), so the first plan is the flight on, with the SN's Unservable corridor."""
    m = _mission("paper-static-jamming")
    sn = np.asarray(m.sensors[0].position[:2], dtype=float)
    jammers = [JammerEstimate(index=0, position=sn, height_m=m.jammers[0].height_m, radius_m=30.0)]
    planner = Replanner(m)
    res = planner.plan_ahead(VehicleState.at_rest(m.start), jammers, _bits(m), budget_ms=1000.0)
    assert res.feasible, res.reasons
    (why,) = [c.reason for c in res.corridors if not hasattr(c, "polygon")]
    assert "jammer j1" in why
    assert np.linalg.norm(res.trajectory.p[-1] - np.asarray(m.goal)) <= 1.0


def test_a_warm_replan_after_the_data_does_not_rebuild_the_initial_path_for_a_plan_that_never_stops(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    m = _mission("paper-no-jamming")
    planner = Replanner(m)
    none = np.zeros(len(m.sensors))
    ahead = planner.plan_ahead(VehicleState.at_rest(m.start, t_s=20.0), [], none)
    assert ahead.feasible
    assert float(np.min(np.linalg.norm(ahead.trajectory.v[1:-3], axis=1))) > 0.5  # it never hovers
    built: list[InitialPath] = []
    real = run_module.build_initial_path

    def counting(*args: object, **kwargs: object) -> InitialPath:
        built.append(real(*args, **kwargs))  # type: ignore[arg-type]
        return built[-1]

    monkeypatch.setattr(run_module, "build_initial_path", counting)
    tr = ahead.trajectory
    res = planner.replan(VehicleState(t_s=21.0, p=tr.p[1], v=tr.v[1], a=tr.a[1]), [], none, budget_ms=250.0)
    assert res.feasible and planner.last_trace[0] == "warm"
    assert built == []  # Algorithms 2-3 cost more than the SCA iteration: only a plan that hovers needs them


# -- the replan loop ---------------------------------------------------------------------------------------------


def _hovering(h: ReplanHarness) -> None:
    here = VehicleState(t_s=h.clock.t, p=np.array([0.0, 0.0, 30.0]), v=np.zeros(3), a=np.zeros(3))
    h.measured = here
    h.streamer.set_source(spline_source(jerk_plan(here, np.zeros((30, 3)))))


async def test_the_first_plan_from_the_hover_is_asked_ahead_with_its_own_budget_and_lead() -> None:
    h = ReplanHarness(t0_s=10.0)
    _hovering(h)
    cruise = np.zeros((20, 3))
    cruise[0, 0] = 1.0
    h.worker.plans.append(lambda st: plan_result(jerk_plan(st, cruise)))
    assert await h.loop.replan_once()
    assert len(h.worker.ahead) == 1
    lead = h.worker.ahead[0].t_s - 10.0
    assert math.isclose(lead, AHEAD_LEAD_FACTOR * h.loop.first_budget_ms() / 1e3, rel_tol=1e-9)
    assert lead > h.loop.replan_lead_s()
    # The next replan, one second on, is a replan, and it does not start before the first plan does.
    h.clock.t = 11.0
    h.worker.plans.append(lambda st: plan_result(jerk_plan(st, np.zeros((20, 3)))))
    await h.loop.replan_once()
    assert len(h.worker.ahead) == 1 and len(h.worker.starts) == 2
    assert h.worker.starts[1].t_s >= h.worker.ahead[0].t_s - 1e-9


async def test_a_first_plan_while_moving_is_an_ordinary_replan() -> None:
    h = ReplanHarness(t0_s=10.0)
    start = VehicleState(t_s=10.0, p=np.array([0.0, 0.0, 30.0]), v=np.array([8.0, 0.0, 0.0]), a=np.zeros(3))
    h.measured = start
    h.streamer.set_source(spline_source(jerk_plan(start, np.zeros((30, 3)))))
    h.worker.plans.append(lambda st: plan_result(jerk_plan(st, np.zeros((20, 3)))))
    lead = h.loop.replan_lead_s()
    assert await h.loop.replan_once()
    assert h.worker.ahead == []
    assert math.isclose(h.worker.starts[0].t_s - 10.0, lead, rel_tol=1e-9)


async def test_a_first_plan_too_late_to_join_the_hold_is_forgotten_and_asked_for_again() -> None:
    h = ReplanHarness(t0_s=10.0)
    _hovering(h)
    brisk = np.zeros((20, 3))
    brisk[0, 0] = 4.0  # 2 m/s² after the first slot: no blend from the hold within the margins

    def late(st: VehicleState) -> PlanResult:
        h.clock.t = st.t_s + 1.0  # came back a second after its start
        return plan_result(jerk_plan(st, brisk))

    h.worker.plans.append(late)
    assert not await h.loop.replan_once()
    assert any(t.endswith("discarded") for t in h.events())
    # The planner is told to drop it (never a warm start), and the first plan is asked for again.
    h.worker.plans.append(lambda st: plan_result(jerk_plan(st, np.zeros((20, 3)))))
    assert await h.loop.replan_once()
    assert h.worker.forgets == [False, True] and len(h.worker.ahead) == 2
    h.worker.plans.append(lambda st: plan_result(jerk_plan(st, np.zeros((20, 3)))))
    await h.loop.replan_once()
    assert h.worker.forgets[-1] is False and len(h.worker.ahead) == 2  # adopted: nothing to forget


def _climb(h: ReplanHarness, height_m: float) -> UniformBSpline:
    ground = VehicleState.at_rest([0.0, 0.0, 0.0], t_s=h.clock.t)
    climb = vertical_spline(ground, height_m, CLIMB_V_MPS, h.mission.vehicle.a_max_mps2)
    h.measured = ground
    h.streamer.set_source(SplineSource(climb, near_ground_ok=True))
    h.loop.expect_climb(climb)
    return climb


async def test_the_first_plan_of_a_setpoint_climb_is_asked_during_it_and_starts_where_it_ends() -> None:
    h = ReplanHarness(t0_s=10.0, phase=Phase.TAKEOFF)
    h.clock.rate = 5.0  # a sped-up simulation: the hover's budget is AHEAD_LEAD_MAX_S of vehicle time at most
    climb = _climb(h, 30.0)
    due = h.loop.climb_timing(climb.t0_s, climb.t_end_s)
    climb_s = climb.t_end_s - climb.t0_s
    # Asked no earlier than AHEAD_CLIMB_SHARE into the climb, to start at its end: the rest of the climb is the
    # budget's lead, longer than the hover's own (which would cost that lead in hovering).
    assert due.ask_s >= climb.t0_s + AHEAD_CLIMB_SHARE * climb_s - 1e-9
    assert due.start_s == pytest.approx(climb.t_end_s)
    assert due.budget_ms > h.loop.first_budget_ms()
    assert due.start_s - due.ask_s == pytest.approx(AHEAD_LEAD_FACTOR * due.budget_ms / 1e3 * h.clock.rate)
    cruise = np.zeros((20, 3))
    cruise[0, 0] = 1.0
    h.worker.plans.append(lambda st: plan_result(jerk_plan(st, cruise)))
    h.clock.t = due.ask_s
    assert await h.loop.climb_ahead(due)
    (start,) = h.worker.ahead
    assert start.t_s == pytest.approx(climb.t_end_s)
    np.testing.assert_allclose(start.p, climb.evaluate(climb.t_end_s)[0], atol=1e-9)
    assert not np.any(start.v) and not np.any(start.a)
    # The climb is flown to its end, then the plan: no jump in position, velocity or acceleration at the switch.
    src = h.streamer.source
    assert src is not None
    for t in (due.ask_s, climb.t_end_s - 0.5):
        np.testing.assert_allclose(src.at(t)[0], climb.evaluate(t)[0], atol=1e-9)
    before, after = src.at(climb.t_end_s - 1e-6), src.at(climb.t_end_s + 1e-6)
    for x, y in zip(before, after, strict=True):
        np.testing.assert_allclose(x, y, atol=1e-4)
    assert src.at(climb.t_end_s + 3.0)[1][0] > 0.0  # and on in the plan
    assert h.loop.climb_ahead_due() is None  # asked once: nothing more is due while the climb goes on


async def test_a_short_climb_starts_its_first_plan_as_late_as_the_hovers_budget_needs() -> None:
    h = ReplanHarness(t0_s=10.0, phase=Phase.TAKEOFF)
    h.clock.rate = 5.0
    climb = _climb(h, 3.0)
    due = h.loop.climb_timing(climb.t0_s, climb.t_end_s)
    assert due.budget_ms == pytest.approx(h.loop.first_budget_ms())
    assert due.start_s > climb.t_end_s
    assert due.ask_s == pytest.approx(climb.t0_s + AHEAD_CLIMB_SHARE * (climb.t_end_s - climb.t0_s))


async def test_no_first_plan_is_asked_of_a_climb_out_of_our_hands_or_after_a_plan() -> None:
    h = ReplanHarness(t0_s=10.0, phase=Phase.TAKEOFF)
    _climb(h, 30.0)
    assert h.loop.climb_ahead_due() is not None
    h.control.authority = Authority.PILOT
    assert h.loop.climb_ahead_due() is None  # the pilot took the climb over
    h.control.authority = Authority.IN_CONTROL
    h.loop.expect_climb(None)
    assert h.loop.climb_ahead_due() is None  # the climb is over: the hover after it asks (replan_once)
    moving = ReplanHarness(t0_s=10.0)  # replanning already (TRANSIT): a climb spline asks nothing more
    _climb(moving, 30.0)
    assert moving.loop.climb_ahead_due() is None


class _ReturningSensor:
    """One SN without a corridor until ``back`` is set: then the next replan's corridors bring it back."""

    def __init__(self) -> None:
        self.back = False
        self.served = False

    def planner_bits(self) -> np.ndarray:
        return np.array([2e5 if self.served else 0.0])

    def bits_remaining(self) -> np.ndarray:
        return np.array([2e5])

    def note_corridors(self, corridors: object) -> bool:
        if self.back and not self.served:
            self.served = True
            return True
        return False


def _cruising(sensors: object) -> ReplanHarness:
    """A loop flying +x at 8 m/s at t = 10 s with these SNs, and three plans scripted."""
    h = ReplanHarness(t0_s=10.0)
    h.loop._sensors = sensors  # type: ignore[assignment]
    start = VehicleState(t_s=10.0, p=np.array([0.0, 0.0, 30.0]), v=np.array([8.0, 0.0, 0.0]), a=np.zeros(3))
    h.measured = start
    h.streamer.set_source(spline_source(jerk_plan(start, np.zeros((30, 3)))))
    for _ in range(3):
        h.worker.plans.append(lambda st: plan_result(jerk_plan(st, np.zeros((20, 3)))))
    return h


async def test_an_sn_taken_back_asks_the_whole_mission_again_from_the_moving_reference() -> None:
    sensor = _ReturningSensor()
    h = _cruising(sensor)
    assert await h.loop.replan_once()  # flying a plan made without the SN
    assert h.worker.ahead == []
    sensor.back = True
    h.clock.t = 11.0
    assert await h.loop.replan_once()  # its corridors bring the SN back
    assert h.worker.ahead == [] and sensor.served
    h.clock.t = 12.0
    assert await h.loop.replan_once()
    (ahead,) = h.worker.ahead  # the whole mission again, with the SN
    assert math.isclose(ahead.t_s - 12.0, h.loop.first_lead_s(), rel_tol=1e-9)
    assert float(np.linalg.norm(ahead.v)) > 1.0  # from the moving reference, not from a hover
    h.worker.plans.append(lambda st: plan_result(jerk_plan(st, np.zeros((20, 3)))))
    h.clock.t = 13.0
    await h.loop.replan_once()
    assert len(h.worker.ahead) == 1  # once: the next is a replan again


def test_forget_newest_drops_the_plan_that_was_not_flown() -> None:
    m = _mission("paper-no-jamming")
    planner = Replanner(m)
    none = np.zeros(len(m.sensors))
    ahead = planner.plan_ahead(VehicleState.at_rest(m.start, t_s=20.0), [], none)
    tr = ahead.trajectory
    nxt = planner.replan(VehicleState(t_s=21.0, p=tr.p[1], v=tr.v[1], a=tr.a[1]), [], none, budget_ms=250.0)
    assert nxt.feasible and planner.last is nxt
    planner.forget_newest()
    assert planner.last is ahead


class _FinishingSensor:
    """One SN asked for data until ``done`` (collected): then for nothing."""

    def __init__(self) -> None:
        self.done = False

    def planner_bits(self) -> np.ndarray:
        return np.array([0.0 if self.done else 2e5])

    def bits_remaining(self) -> np.ndarray:
        return self.planner_bits()

    def note_corridors(self, corridors: object) -> bool:
        return False


async def test_the_replan_after_an_sn_is_done_gets_the_lead_and_budget_of_a_cold_plan() -> None:
    """Seen at speed-up 10: the replan that drops a collected SN plans anew (60-140 ms of wall time against a
    warm replan's 10-20) and came back late with a warm replan's lead, or ran out of its budget with nothing
    verified. It now gets the first plan's lead and budget; its latency does not set the lead after it."""
    sensor = _FinishingSensor()
    h = _cruising(sensor)
    warm_lead, warm_budget = h.loop.replan_lead_s(), h.loop.budget_ms()
    assert await h.loop.replan_once()
    assert math.isclose(h.worker.starts[0].t_s - 10.0, warm_lead, rel_tol=1e-9)
    sensor.done = True
    h.clock.t = 11.0
    h.worker.delay_s = 0.3  # wall s: a slow cold plan
    assert await h.loop.replan_once()
    assert h.worker.ahead == []  # a replan (the planner plans anew itself), not the whole mission
    assert h.worker.budgets[1] == h.loop.first_budget_ms() > warm_budget
    assert math.isclose(h.worker.starts[1].t_s - 11.0, h.loop.first_lead_s(), rel_tol=1e-9)
    assert h.loop.first_lead_s() > warm_lead
    h.worker.delay_s = 0.0
    h.clock.t = h.worker.starts[1].t_s + 0.5  # past the cold plan's start (no replan starts before it)
    assert await h.loop.replan_once()
    assert h.worker.budgets[2] == warm_budget  # warm again, and its lead not set by the cold plan's 0.3 s
    lead = h.worker.starts[2].t_s - h.clock.t
    assert math.isclose(lead, h.loop.replan_lead_s(), rel_tol=1e-9) and lead < 1.5 * 0.3
