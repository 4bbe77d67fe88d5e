"""Soak benchmark pieces: seeded fault plans (ranges, determinism, coverage) and the flight classifier."""

from __future__ import annotations

import itertools
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from bench.faultplan import (
    CROSS_HALF_LEN_M,
    DROPOUT_S,
    FAULT_KINDS,
    GLITCH_M,
    LATENCY_MS,
    LOSS,
    MISSIONS,
    apply_plan,
    fault_window_s,
    make_plan,
)
from bench.soak import EndState, classify, failsafe_counts, render_markdown, soak_table
from companion.motion import jammer_xy
from uavdc.mission import load_mission

ROOT = Path(__file__).resolve().parents[2]
SEEDS = range(52)  # the soak's flights


@pytest.fixture(scope="module")
def plans() -> list[Any]:
    return [make_plan(s) for s in SEEDS]


def test_plans_are_deterministic_per_seed() -> None:
    assert make_plan(7) == make_plan(7)
    assert apply_plan(make_plan(7)) == apply_plan(make_plan(7))
    assert make_plan(7) != make_plan(8)


def test_faults_within_the_required_ranges(plans: list[Any]) -> None:
    for p in plans:
        assert LOSS[0] <= p.loss_up <= LOSS[1] and LOSS[0] <= p.loss_down <= LOSS[1]
        assert LATENCY_MS[0] <= p.latency_ms - p.latency_jitter_ms
        assert p.latency_ms + p.latency_jitter_ms <= LATENCY_MS[1]
        lo, hi = fault_window_s(p.mission)
        for d in p.dropouts:
            assert d.duration_s == DROPOUT_S and d.direction in ("up", "down", "both") and lo <= d.start_s <= hi
        if p.gps_glitch is not None:
            assert math.hypot(*p.gps_glitch.offset_m) == pytest.approx(GLITCH_M, abs=1e-2)
            assert lo <= p.gps_glitch.start_s <= hi
        assert p.mission in MISSIONS and p.autopilot in ("px4", "ardupilot")


def test_every_fault_kind_in_at_least_50_flights(plans: list[Any]) -> None:
    for kind in FAULT_KINDS:
        assert sum(kind in p.kinds() for p in plans) >= 50, kind
    assert {p.autopilot for p in plans} == {"px4", "ardupilot"}
    assert len({p.mission for p in plans}) == len(MISSIONS)
    assert len({p.sim_seed for p in plans}) == len(plans)


def test_applied_mission_carries_the_plan(plans: list[Any]) -> None:
    for p in plans[:12]:
        m = apply_plan(p)
        assert m.sim is not None
        f = m.sim.faults
        assert (f.loss_up, f.loss_down, f.latency_ms) == (p.loss_up, p.loss_down, p.latency_ms)
        assert m.sim.seed == p.sim_seed
        assert len(f.dropouts) == len(p.dropouts)
        assert (f.gps_glitch is None) == (p.gps_glitch is None)


def _dist_to_polyline(q: np.ndarray, pts: list[tuple[float, float]]) -> float:
    best = math.inf
    for a, b in itertools.pairwise(pts):
        a_, b_ = np.asarray(a), np.asarray(b)
        u = float(np.clip(np.dot(q - a_, b_ - a_) / max(float(np.dot(b_ - a_, b_ - a_)), 1e-12), 0.0, 1.0))
        best = min(best, float(np.linalg.norm(q - (a_ + u * (b_ - a_)))))
    return best


def test_the_jammer_crosses_the_path_at_its_time(plans: list[Any]) -> None:
    for p in plans:
        if p.jammer is None:
            continue
        m = apply_plan(p)
        assert m.sim is not None
        motion = m.sim.jammer_motion[p.jammer.jammer_id]
        path = [(m.start[0], m.start[1]), *[(s.position[0], s.position[1]) for s in m.sensors], (m.goal[0], m.goal[1])]
        at_cross = np.asarray(jammer_xy(motion, p.jammer.cross_t_s))
        assert _dist_to_polyline(at_cross, path) < 1.0
        # Before and after, it is off the path: a crossing, not a parked jammer.
        before = np.asarray(jammer_xy(motion, p.jammer.points[0][0]))
        after = np.asarray(jammer_xy(motion, p.jammer.points[-1][0]))
        cross = np.asarray(p.jammer.cross_xy)
        assert float(np.linalg.norm(after - cross)) >= CROSS_HALF_LEN_M[0] - 1e-6
        assert float(np.linalg.norm(before - cross)) >= CROSS_HALF_LEN_M[0] - 1e-6 or p.jammer.points[0][0] == 0.0
        if not p.jammer.added:  # the prior stays as the mission says
            original = load_mission(ROOT / "missions" / f"{p.mission}.json")
            assert [j.prior for j in m.jammers] == [j.prior for j in original.jammers]


def _summary(**kw: Any) -> dict[str, Any]:
    base: dict[str, Any] = {"completed": False, "outcome": "x", "final_phase": "DONE", "min_clearance_m": 3.0,
                            "events": []}
    base.update(kw)
    return base


def _phase(a: str, b: str) -> dict[str, Any]:
    return {"t_s": 1.0, "kind": "phase", "text": f"{a} -> {b}: why"}


GROUND = EndState(mode="AUTO.LAND", ours=False, armed=False, on_ground=True, h_m=0.0)


def test_classifier_completed_and_safe_states() -> None:
    assert classify(_summary(completed=True, outcome="mission complete"), None, GROUND).kind == "completed"
    v = classify(_summary(final_phase="DONE", events=[_phase("TRANSIT", "HOLD"), _phase("HOLD", "RTL"),
                                                      _phase("RTL", "DONE")]), None, GROUND)
    assert (v.kind, v.state) == ("safe", "RTL (landed), on the ground")
    landing = EndState(mode="AUTO.LAND", ours=False, armed=True, on_ground=False, h_m=20.0)
    v = classify(_summary(final_phase="ABORT", outcome="land: no COMMAND_ACK"), None, landing)
    assert v.kind == "safe" and v.state.startswith("ABORT") and "AUTO.LAND" in v.state


def test_classifier_unsafe_cases() -> None:
    assert classify(None, "OSError: boom", None).kind == "unsafe"
    assert classify(_summary(completed=True, min_clearance_m=-0.2), None, GROUND).state == "obstacle"
    assert classify(_summary(min_clearance_m=None), None, GROUND).kind == "unsafe"
    uncommanded = EndState(mode="OFFBOARD", ours=True, armed=True, on_ground=False, h_m=30.0)
    assert classify(_summary(final_phase="ABORT"), None, uncommanded).kind == "unsafe"
    assert classify(_summary(final_phase="TRANSIT"), None, GROUND).kind == "unsafe"


def test_failsafe_counts_and_table() -> None:
    events = [_phase("TRANSIT", "HOLD"), _phase("HOLD", "TRANSIT"),
              {"t_s": 2.0, "kind": "failsafe", "text": "vehicle fell back to AUTO.LOITER; re-engaging"}]
    assert failsafe_counts(events) == {"hold": 1, "rtl": 0, "reengage": 1, "guard": 0}
    rows = []
    for seed, verdict in ((1, "completed"), (0, "safe")):
        p = make_plan(seed)
        rows.append({"seed": seed, "mission": p.mission, "autopilot": p.autopilot, "kinds": list(p.kinds()),
                     "plan": p.to_json(), "verdict": verdict, "state": "DONE" if verdict == "completed" else "HOLD",
                     "reason": "r", "mission_time_s": 50.0, "bits": "1/1", "min_clearance_m": 2.5,
                     "failsafes": failsafe_counts(events), "wall_s": 10.0, "replay": "companion simulate x"})
    doc = soak_table(rows, speedup=5.0)
    assert doc["verdicts"] == {"completed": 1, "safe": 1} and [r["seed"] for r in doc["rows"]] == [0, 1]
    md = render_markdown(doc)
    assert "| 0 |" in md and "companion simulate x" in md and "1 completed, 1 in a safe state, 0 unsafe" in md
    assert doc["steps"] == {"over_bar": 0, "unexplained": 0} and "| – |" in md  # rows without steps: earlier runs


def test_the_table_counts_setpoint_steps_and_lists_the_unexplained_ones() -> None:
    p = make_plan(3)
    steps = [{"t_s": 40.0, "size_m": 3.1, "explained_by": "failsafe: back in control (OFFBOARD)"},
             {"t_s": 61.25, "size_m": 0.8, "explained_by": None}]
    row = {"seed": 3, "mission": p.mission, "autopilot": p.autopilot, "kinds": list(p.kinds()), "plan": p.to_json(),
           "verdict": "completed", "state": "DONE", "reason": "r", "mission_time_s": 50.0, "bits": "1/1",
           "min_clearance_m": 2.5, "failsafes": failsafe_counts([]), "wall_s": 10.0, "replay": "x", "steps": steps}
    doc = soak_table([row], speedup=5.0)
    assert doc["steps"] == {"over_bar": 2, "unexplained": 1}
    md = render_markdown(doc)
    assert "| 2 (1) |" in md and "- seed 3: 0.80 m at t = 61.2 s, unexplained" in md


def test_memory_mission_and_slope_helpers() -> None:
    from bench.memory import analyse, long_mission, object_bytes, slope_per_hour

    m = long_mission(2.0)
    tour = [m.start[:2], *[s.position[:2] for s in m.sensors], m.goal[:2]]
    straight_s = sum(math.dist(a, b) for a, b in itertools.pairwise(tour)) / m.vehicle.v_max_mps
    assert 0.8 * 7200.0 < straight_s < 7200.0  # the flown path is a little longer (around the tower, the climb)
    assert m.planner.slot_s == 60.0
    # The climb at v_max fits the companion's take-off wait (60 + 3 h vehicle s).
    assert m.takeoff_h_m / min(3.0, m.vehicle.v_max_mps) < 60.0 + 3.0 * m.takeoff_h_m
    assert slope_per_hour([0.0, 1800.0, 3600.0], [10.0, 12.0, 14.0]) == pytest.approx(4.0)
    assert math.isnan(slope_per_hour([0.0, 1.0], [1.0, 2.0]))
    assert object_bytes({"a": np.zeros(1000)}) >= 8000
    samples = [{"t_s": float(t), "phase": "TRANSIT", "rss_companion_kb": 100_000 + 10 * t} for t in range(0, 7200, 60)]
    a = analyse(samples, warm_up_s=900.0)
    assert a["rss_companion_mb"]["slope_per_h"] == pytest.approx(10 * 3600 / 1024, rel=1e-6)
