"""Receding-horizon warm replans, hopeless SNs and solver-structure reuse (planner speed paths)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from companion.motion import mission_jammers_at
from companion.planning.check import check_trajectory
from companion.planning.context import context_for, per_slot_jammers
from companion.planning.pipeline.plan import plan_from_state
from companion.planning.pipeline.request import PlanRequest
from companion.planning.qp.pool import SolverPool
from companion.planning.qp.protocol import QpBackend
from companion.planning.replanner import Replanner
from companion.planning.sca import ScaProblem
from companion.planning.types import JammerEstimate, VehicleState
from uavdc.mission import Mission, load_mission, parse_mission

MISSION_DIR = Path(__file__).resolve().parents[2] / "missions"


def _estimates(m: Mission, t_s: float, radius_m: float = 5.0) -> list[JammerEstimate]:
    return [
        JammerEstimate(index=i, position=np.array(p, dtype=float), height_m=m.jammers[i].height_m, radius_m=radius_m)
        for i, p in enumerate(mission_jammers_at(m, t_s))
    ]


def test_warm_replan_optimises_a_head_and_keeps_the_shifted_tail() -> None:
    m = load_mission(MISSION_DIR / "paper-dynamic-jamming.json")
    cap = 20
    rp = Replanner(m, horizon_slots=cap)
    bits = np.array([float(m.sensors[0].data_bits)])
    first = rp.replan(VehicleState.at_rest(m.start), _estimates(m, 0.0), bits)
    assert first.feasible, first.reasons
    tr = first.trajectory
    assert tr.n_slots > cap + 5  # long enough for a receding head
    state = VehicleState(t_s=float(tr.t_s[2]), p=tr.p[2], v=tr.v[2], a=tr.a[2])
    jams = _estimates(m, state.t_s)
    res = rp.replan(state, jams, bits)
    assert res.feasible, res.reasons
    assert f"head{cap}" in rp.last_trace
    new = res.trajectory
    # Beyond the head, the plan is the previous one shifted by the two elapsed slots.
    assert new.n_slots == tr.n_slots - 2
    assert np.allclose(new.p[cap + 1 :], tr.p[cap + 3 :])
    assert np.allclose(new.v[cap:], tr.v[cap + 2 :], atol=1e-6)
    # The head joins the tail continuously and the whole plan passes the exact check on its own.
    step = np.linalg.norm(np.diff(new.p, axis=0), axis=1)
    assert np.max(step) <= m.vehicle.v_max_mps * m.planner.slot_s * 1.01
    ctx = context_for(m, jams, channel=rp.channel)
    out = check_trajectory(m, ctx.channel, new, per_slot_jammers(ctx, new.p), bits, start=state)
    assert out.feasible, out.reasons
    assert out.sensors[0].bits_collected >= bits[0]


def test_unservable_sensor_with_data_is_reported_without_retries() -> None:
    raw = load_mission(MISSION_DIR / "paper-static-jamming.json").model_dump(mode="json")
    raw["jammers"][0]["tx_power_mw"] = 1.0e6
    raw["sim"]["jammer_motion"]["j1"] = {"type": "static", "position": [250.0, 62.0]}
    m = parse_mission(raw)
    trace: list[str] = []
    ctx = context_for(m, None)
    request = PlanRequest.of(ctx, VehicleState.at_rest(m.start), [float(m.sensors[0].data_bits)])
    res = plan_from_state(request, trace=trace)
    assert not res.feasible
    assert any("sn1" in r for r in res.reasons)
    assert trace.count("cold") == 1  # one plan for the servable rest, no hopeless retries
    # The trajectory itself is a valid flight to the goal (only the data of sn1 is missing).
    assert np.linalg.norm(res.trajectory.p[-1] - np.asarray(m.goal)) <= 1.0
    assert all("sn1" in r for r in res.reasons)


def test_a_replan_with_an_sn_that_has_no_corridor_now_is_a_plan_for_the_others() -> None:
    """In flight an SN without a corridor is skipped for now (the runtime comes back for it): the replan that
    finds it so is the plan for the servable rest, feasible, not an infeasible result whose good plan the
    runtime would throw away (seen at speed-up 10: a jammer sweeping over an SN made the one replan that saw
    it first "infeasible: sensor sn1: 0 of 29446 bits", and the vehicle flew the stale plan meanwhile)."""
    raw = load_mission(MISSION_DIR / "multi-sensor.json").model_dump(mode="json")
    first = raw["sensors"][0]["position"]
    raw["sim"]["jammer_motion"][raw["jammers"][0]["id"]] = {"type": "static", "position": [first[0], first[1] + 2.0]}
    m = parse_mission(raw)
    bits = np.array([float(s.data_bits) for s in m.sensors])
    rp = Replanner(m)
    res = rp.replan(VehicleState.at_rest(m.start, t_s=0.0), _estimates(m, 0.0), bits)
    unservable = [c.sensor_id for c in res.corridors if not hasattr(c, "polygon")]
    assert unservable == [m.sensors[0].id]
    assert res.feasible, res.reasons
    assert rp.last is res  # the warm start of the next replan
    got = {s.sensor_id: s for s in res.sensors}
    for s in m.sensors[1:]:
        assert got[s.id].bits_collected >= s.data_bits  # the others are served in full
    assert np.linalg.norm(res.trajectory.p[-1] - np.asarray(m.goal)) <= 1.0


def test_solver_cache_does_not_pad_a_short_horizon_into_a_long_structure() -> None:
    m = load_mission(MISSION_DIR / "paper-dynamic-jamming.json")
    ctx = context_for(m, None)
    state = VehicleState.at_rest(m.start)
    bits = np.array([float(m.sensors[0].data_bits)])
    pool = SolverPool(QpBackend.SPARSE_PIQP)

    def problem(n: int) -> ScaProblem:
        return ScaProblem.build(m, ctx.channel, state, n, ctx.jammers_xyh, bits)

    long_solver = pool.get(problem(200))
    assert pool.get(problem(190)) is long_solver  # a few slots shorter: reused
    short = pool.get(problem(20))
    assert short is not long_solver and short.layout.n_slots < 40
    assert pool.sparse_builds == 2
    # A moving end state (receding head) needs its exact horizon.
    head = ScaProblem.build(
        m, ctx.channel, state, 20, ctx.jammers_xyh, bits, end=(np.array([100.0, 0.0, 30.0]), np.ones(3), np.zeros(3))
    )
    assert head.moving_end
    exact = pool.get(head)
    assert exact.layout.n_slots == 20 and exact.compatible(head)
    assert not long_solver.compatible(head)
