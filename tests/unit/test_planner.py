"""plan_mission on the paper missions (exact check), the Fig. 9 data sweep, and the plan file.

The plan file is described in docs/flight-record.md, section "Plan file".
"""

from __future__ import annotations

import json
import math
from itertools import pairwise
from pathlib import Path

import numpy as np
import pytest

from companion.planning.context import context_for
from companion.planning.leg_profile import min_time_s
from companion.planning.plan_file import plan_to_json
from companion.planning.planner import plan_mission
from companion.planning.qp.protocol import QpBackend
from companion.planning.types import PlanResult
from uavdc.errors import PlanningError
from uavdc.mission import Mission, load_mission, parse_mission

MISSION_DIR = Path(__file__).resolve().parents[2] / "missions"
PAPER = sorted(p.stem for p in MISSION_DIR.glob("paper-*.json"))
SWEEP = ["paper-data-0", "paper-data-100k", "paper-data-500k", "paper-data-1m"]


@pytest.fixture(scope="module")
def plans() -> dict[str, tuple[Mission, PlanResult]]:
    out = {}
    for name in sorted({*PAPER, *SWEEP}):
        m = load_mission(MISSION_DIR / f"{name}.json")
        # Horizon compression only where a test needs it (Q = 0 timing); it has its own test. The
        # whole-horizon pipeline throughout (the paper's data sweep; long plans' sweep: test_plan_sweep.py).
        out[name] = (m, plan_mission(m, compress=name == "paper-data-0", sweep=False))
    return out


def _propulsion_j(p: np.ndarray, slot_s: float) -> float:
    """Rotary-wing propulsion energy (docs/flight-record.md, "Flight record"; Zeng-Xu-Zhang) of the slot-wise motion."""
    vel = np.diff(p, axis=0) / slot_s
    v = np.hypot(vel[:, 0], vel[:, 1])
    p0, pi, u_tip, v0, d0, rho, s, area = 79.86, 88.63, 120.0, 4.03, 0.6, 1.225, 0.05, 0.503
    power = (
        p0 * (1 + 3 * v**2 / u_tip**2)
        + pi * np.sqrt(np.sqrt(1 + v**4 / (4 * v0**4)) - v**2 / (2 * v0**2))
        + 0.5 * d0 * rho * s * area * v**3
        + 2.0 * 9.81 * np.maximum(vel[:, 2], 0.0)
    )
    return float(np.sum(power) * slot_s)


@pytest.mark.parametrize("name", PAPER)
def test_paper_mission_plan_passes_exact_check(plans: dict[str, tuple[Mission, PlanResult]], name: str) -> None:
    m, res = plans[name]
    assert res.feasible, res.reasons
    tr = res.trajectory
    for s, sensor in zip(res.sensors, m.sensors, strict=True):
        assert s.bits_collected >= sensor.data_bits
    assert res.min_clearance_m >= 0.0
    assert np.linalg.norm(tr.p[-1] - np.asarray(m.goal)) <= 1.0
    assert np.linalg.norm(tr.v[-1]) <= 0.5
    assert np.allclose(tr.p[0], m.start) and np.allclose(tr.v[0], 0.0)
    assert np.max(np.linalg.norm(tr.v, axis=1)) <= m.vehicle.v_max_mps * 1.01
    assert np.max(np.linalg.norm(tr.a, axis=1)) <= m.vehicle.a_max_mps2 * 1.01
    assert res.stats.status in ("converged", "max_iters")
    assert res.stats.iterations >= 1


def test_zero_data_flies_near_minimum_time(plans: dict[str, tuple[Mission, PlanResult]]) -> None:
    m, res = plans["paper-data-0"]
    tr = res.trajectory
    length = float(np.sum(np.linalg.norm(np.diff(tr.p, axis=0), axis=1)))
    t_min = min_time_s(length, m.vehicle.v_max_mps, m.vehicle.a_max_mps2)
    mission_time = tr.n_slots * tr.slot_s
    assert mission_time <= 1.10 * t_min
    # The path really goes around the obstacles (it is longer than the straight line).
    assert length > float(np.linalg.norm(np.subtract(m.goal, m.start)))


def test_data_sweep_time_energy_and_dwell_grow_with_q(plans: dict[str, tuple[Mission, PlanResult]]) -> None:
    times, energies, dwell = [], [], []
    for name in SWEEP:
        m, res = plans[name]
        assert res.feasible, (name, res.reasons)
        tr = res.trajectory
        times.append(tr.n_slots * tr.slot_s)
        energies.append(_propulsion_j(tr.p, tr.slot_s))
        ctx = context_for(m, None)
        rate = ctx.channel.effective_rate_bps(tr.p[1:], 0, ctx.jammers_xyh)
        dwell.append(int(np.sum(rate > 0.0)))
    assert all(b >= a for a, b in pairwise(times)), times
    assert all(b >= a for a, b in pairwise(energies)), energies
    assert all(b >= a for a, b in pairwise(dwell)), dwell
    assert dwell[-1] > dwell[1] > 0


def test_plan_file_has_the_documented_fields(plans: dict[str, tuple[Mission, PlanResult]]) -> None:
    m, res = plans["paper-dynamic-jamming"]
    doc = json.loads(json.dumps(plan_to_json(res, m)))
    assert doc["mission"] == m.name and doc["feasible"] is True and doc["slot_s"] == m.planner.slot_s
    tr = doc["trajectory"]
    n1 = res.trajectory.n_slots + 1
    for key in ("position", "velocity", "acceleration", "jerk"):
        assert len(tr[key]) == n1 and all(len(row) == 3 for row in tr[key])
    assert len(tr["t_s"]) == n1 and tr["t_s"][1] - tr["t_s"][0] == pytest.approx(m.planner.slot_s)
    assert doc["sensors"][0]["bits_collected"] == pytest.approx(res.sensors[0].bits_collected, abs=0.1)
    assert doc["sensors"][0]["bits_required"] == m.sensors[0].data_bits
    assert doc["corridors"] and doc["corridors"][0]["sensor_id"] == "sn1" and len(doc["corridors"][0]["polygon"]) >= 3
    assert doc["min_clearance_m"] == pytest.approx(res.min_clearance_m, abs=1e-5)
    assert set(doc["solve"]) == {"ms", "iterations", "status", "objective", "initializer", "gap"}
    assert doc["solve"]["gap"] is None or doc["solve"]["gap"] >= 0.0
    assert doc["solve"]["initializer"] == "cfc"


def test_reference_solver_plan_agrees_with_fast(plans: dict[str, tuple[Mission, PlanResult]]) -> None:
    m, fast = plans["paper-data-0"]
    ref = plan_mission(m, backend=QpBackend.REFERENCE_CVXPY)
    assert ref.feasible, ref.reasons
    assert ref.trajectory.n_slots == fast.trajectory.n_slots
    assert ref.stats.objective == pytest.approx(fast.stats.objective, rel=1e-2)
    assert np.max(np.abs(ref.trajectory.p - fast.trajectory.p)) < 1.0


def test_unknown_options_raise_planning_error() -> None:
    m = load_mission(MISSION_DIR / "paper-data-0.json")
    with pytest.raises(PlanningError, match="dwa"):
        plan_mission(m, initializer="dwa")  # a local planner: no global plan
    with pytest.raises(PlanningError, match="bogus"):
        plan_mission(m, initializer="bogus")
    with pytest.raises(PlanningError):
        plan_mission(m, backend="nope")
    assert plan_mission(m, initializer="astar").stats.initializer == "astar"


def test_jammer_without_position_is_absent_with_a_note() -> None:
    raw = load_mission(MISSION_DIR / "paper-data-0.json").model_dump(mode="json")
    raw["sim"] = None
    raw["jammers"][1]["prior"] = None
    m = parse_mission(raw)
    res = plan_mission(m)
    assert res.feasible, res.reasons
    assert any("j2" in n and "absent" in n for n in res.notes)


def test_unservable_sensor_is_infeasible_with_reason() -> None:
    raw = load_mission(MISSION_DIR / "paper-static-jamming.json").model_dump(mode="json")
    # A strong jammer right above the SN: no corridor (Algorithm 1 finds no p_{j*,k}).
    raw["jammers"][0]["tx_power_mw"] = 1.0e6
    raw["sim"]["jammer_motion"]["j1"] = {"type": "static", "position": [250.0, 62.0]}
    m = parse_mission(raw)
    res = plan_mission(m)
    assert not res.feasible
    assert res.reasons and any("sn1" in r for r in res.reasons)
    assert res.sensors[0].bits_collected < m.sensors[0].data_bits
    assert not math.isnan(res.stats.ms)


def test_compression_shortens_the_mission_and_stays_feasible(plans: dict[str, tuple[Mission, PlanResult]]) -> None:
    m, long_plan = plans["paper-dynamic-jamming"]
    short = plan_mission(m, compress=True)
    assert short.feasible, short.reasons
    assert short.trajectory.n_slots < 0.8 * long_plan.trajectory.n_slots
    assert short.sensors[0].bits_collected >= m.sensors[0].data_bits
    assert short.min_clearance_m >= 0.0


@pytest.mark.parametrize("initializer", ["cfc", "astar"])
def test_compression_bisects_until_one_slot_shorter_fails(initializer: str, monkeypatch: pytest.MonkeyPatch) -> None:
    # With three trials the CFC plan of this mission stopped at 38 slots: its first horizon (Algorithm 2's
    # dwell at r_th) is three times the shortest, and the bisection ran out of trials, not of bracket.
    import companion.planning.pipeline.finish as finish

    tried: list[tuple[int, bool]] = []
    trial = finish._trial

    def recorded(run, result, best, n_try):  # type: ignore[no-untyped-def]
        out = trial(run, result, best, n_try)
        tried.append((n_try, out[0] is not None))
        return out

    monkeypatch.setattr(finish, "_trial", recorded)
    m = load_mission(MISSION_DIR / "paper-static-jamming.json")
    res = plan_mission(m, initializer=initializer, compress=True, sweep=False)
    assert res.feasible, res.reasons
    n = res.trajectory.n_slots
    assert (n, True) in tried  # the horizon flown is one a trial verified
    assert (n - 1, False) in tried  # and one slot fewer was tried and failed the exact check
    assert len(tried) <= finish.COMPRESS_TRIALS
