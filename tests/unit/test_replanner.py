"""Receding-horizon replanning (Algorithm 5): continuation without jumps, near-goal plans, infeasibility."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from companion.motion import mission_jammers_at
from companion.planning.replanner import Replanner
from companion.planning.types import Corridor, JammerEstimate, VehicleState
from uavdc.mission import Mission, load_mission, parse_mission

MISSION_DIR = Path(__file__).resolve().parents[2] / "missions"


def _estimates(m: Mission, t_s: float, radius_m: float = 0.0) -> list[JammerEstimate]:
    return [
        JammerEstimate(index=i, position=np.array(p, dtype=float), height_m=m.jammers[i].height_m, radius_m=radius_m)
        for i, p in enumerate(mission_jammers_at(m, t_s))
    ]


def test_mid_flight_replans_continue_without_a_jump() -> None:
    m = load_mission(MISSION_DIR / "paper-dynamic-jamming.json")
    rp = Replanner(m)
    state = VehicleState.at_rest(m.start)
    bits = np.array([float(m.sensors[0].data_bits)])
    first = rp.replan(state, _estimates(m, 0.0, 5.0), bits)
    assert first.feasible, first.reasons
    prev = first
    builds: list[int] = []
    for _step in range(4):
        tr = prev.trajectory
        state = VehicleState(t_s=float(tr.t_s[3]), p=tr.p[3], v=tr.v[3], a=tr.a[3])  # 3 slots later
        res = rp.replan(state, _estimates(m, state.t_s, 5.0), bits)
        assert res.feasible, res.reasons
        new = res.trajectory
        assert new.t_s[0] == state.t_s
        assert np.allclose(new.p[0], state.p) and np.allclose(new.v[0], state.v) and np.allclose(new.a[0], state.a)
        # The next slot continues the previous plan closely (no jump in the commanded path).
        assert np.linalg.norm(new.p[1] - tr.p[4]) < 5.0
        prev = res
        builds.append(rp.pool.sparse_builds)
    # Structures are reused: the four warm replans built at most one more (a shorter horizon's).
    assert builds[-1] - builds[0] <= 1


def test_near_the_goal_returns_a_short_plan_to_rest() -> None:
    m = load_mission(MISSION_DIR / "paper-dynamic-jamming.json")
    rp = Replanner(m)
    goal = np.asarray(m.goal, dtype=float)
    state = VehicleState(t_s=80.0, p=goal - np.array([6.0, 0.0, 0.0]), v=np.array([3.0, 0.0, 0.0]), a=np.zeros(3))
    res = rp.replan(state, _estimates(m, 80.0), np.zeros(1))
    assert res.feasible, res.reasons
    tr = res.trajectory
    assert tr.n_slots <= 10
    assert np.linalg.norm(tr.p[-1] - goal) <= 1.0 and np.linalg.norm(tr.v[-1]) <= 0.5
    assert not rp.arrived(state)
    assert rp.arrived(VehicleState.at_rest(goal + np.array([0.5, 0.0, 0.0])))


def test_unservable_sensor_is_reported_and_the_plan_flies_on_without_raising() -> None:
    """In flight an SN without a corridor is skipped for now: the replan is the flight on, and its corridors
    say why (``companion plan`` reports the same SN as a shortfall: test_replanner_horizon.py)."""
    m = load_mission(MISSION_DIR / "paper-static-jamming.json")
    raw = m.model_dump(mode="json")
    raw["jammers"][0]["tx_power_mw"] = 1.0e6
    m = parse_mission(raw)
    rp = Replanner(m)
    jams = [JammerEstimate(index=0, position=np.array([250.0, 62.0]), height_m=30.0)]
    res = rp.replan(VehicleState.at_rest(m.start), jams, np.array([200000.0]))
    assert res.feasible, res.reasons
    (why,) = [c for c in res.corridors if not isinstance(c, Corridor)]
    assert why.sensor_id == "sn1" and "j1" in why.reason
    assert np.linalg.norm(res.trajectory.p[-1] - np.asarray(m.goal)) <= 1.0
    assert rp.last is res


def test_corridor_shrinks_with_jammer_uncertainty() -> None:
    m = load_mission(MISSION_DIR / "paper-static-jamming.json")
    bits = np.array([200000.0])
    state = VehicleState.at_rest(m.start)

    def area(radius: float) -> float:
        res = Replanner(m).replan(state, _estimates(m, 0.0, radius), bits)
        assert res.feasible, res.reasons
        cor = res.corridors[0]
        assert isinstance(cor, Corridor)
        x, y = cor.polygon[:, 0], cor.polygon[:, 1]
        return float(0.5 * abs(np.dot(x, np.roll(y, 1)) - np.dot(y, np.roll(x, 1))))

    assert area(25.0) < area(0.0)
