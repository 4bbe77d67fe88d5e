"""planner.jsonl records: review, bench and the tests read these fields, so the format is fixed."""

from __future__ import annotations

import io
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from companion.planning.types import Corridor, JammerEstimate, Unservable, VehicleState
from companion.runtime.planner_log import PlannerLog, ReplanPacing
from companion.runtime.planner_worker import ReplanFailure, ReplanOutcome
from uavdc.mission import load_mission

MISSION = load_mission(Path(__file__).resolve().parents[2] / "missions" / "paper-static-jamming.json")
JAMMERS = "\"jammers\": [{\"id\": \"j1\", \"position\": [300.12, 160.46], \"velocity\": [1.235, -0.5], " \
          "\"radius_m\": 12.35, \"cov\": [[4.0, 0.0], [0.0, 4.0]], \"tracked\": {\"t_s\": 12.1, \"position\": " \
          "[300.0, 160.0]}}, {\"id\": \"j2\", \"position\": [100.0, 50.0], \"velocity\": [0.0, 0.0], \"radius_m\": " \
          "3.0, \"cov\": [[0.0, 0.0], [0.0, 0.0]]}], \"bits_remaining\": [1000.0, 0.0], \"bits_requested\": " \
          "[1000.0, 0.0]}\n"


def _record(res: object, outcome: object, *, ahead: bool = False, pacing: ReplanPacing | None = None) -> str:
    buf = io.StringIO()
    start = VehicleState(t_s=12.34567, p=np.array([1.0, 2.0, 30.0]), v=np.zeros(3), a=np.zeros(3))
    jams = [JammerEstimate(index=0, position=np.array([300.123, 160.456]), velocity=np.array([1.23456, -0.5]),
                           height_m=30.0, radius_m=12.3456, cov=np.diag([4.0, 4.0, 1.0, 1.0])),
            JammerEstimate(index=1, position=np.array([100.0, 50.0]), height_m=30.0, radius_m=3.0)]
    PlannerLog(MISSION, buf).record(start, res, jams, outcome,  # type: ignore[arg-type]
                                    tracked=(12.1, {0: [300.0, 160.0]}), bits_remaining=np.array([1000.0, 0.0]),
                                    bits_requested=np.array([1000.0, 0.0]), ahead=ahead, pacing=pacing)
    return buf.getvalue()


def test_a_solved_replan_record() -> None:
    square = np.array([[240.0, 50.0], [260.0, 50.123], [260.0, 70.0], [240.0, 70.0]])
    corr = Corridor(sensor_index=0, sensor_id="sn1", height_m=30.0, A=np.eye(2), b=np.ones(2), polygon=square)
    traj = SimpleNamespace(t_s=np.array([12.3456, 13.3456]), p=np.array([[1.0, 2.0, 30.0], [2.5, 3.1234, 30.0]]))
    res = SimpleNamespace(stats=SimpleNamespace(ms=12.34567, iterations=4, status="solved", objective=1.5,
                                                initializer="cfc"),
                          feasible=True, reasons=(), corridors=(corr, Unservable(1, "sn2", "jammer too close")),
                          trajectory=traj)
    assert _record(res, ReplanOutcome(res, 10.0)) == (  # type: ignore[arg-type]
        "{\"t_s\": 12.346, \"kind\": \"replan\", \"solve_ms\": 12.346, \"adopted\": false, "
        "\"iterations\": 4, \"status\": \"solved\", \"objective\": 1.5, "
        "\"initializer\": \"cfc\", \"feasible\": true, \"reasons\": [], \"corridors\": [{\"sensor_id\": \"sn1\", "
        "\"height_m\": 30.0, \"polygon\": [[240.0, 50.0], [260.0, 50.12], [260.0, 70.0], [240.0, 70.0]]}, "
        "{\"sensor_id\": \"sn2\", \"unservable\": \"jammer too close\", \"polygon\": []}], \"path\": "
        "[[12.346, 1.0, 2.0, 30.0], [13.346, 2.5, 3.123, 30.0]], " + JAMMERS)


def test_a_failed_replan_record() -> None:
    assert _record(None, ReplanFailure("planner process died", 3.25)) == (
        "{\"t_s\": 12.346, \"kind\": \"replan\", \"solve_ms\": 3.25, \"adopted\": false, "
        "\"iterations\": 0, \"status\": \"failed\", \"objective\": null, "
        "\"initializer\": \"cfc\", \"feasible\": false, \"reasons\": [\"planner process died\"], \"corridors\": [], "
        "\"path\": [], " + JAMMERS)


def test_the_first_plan_of_a_flight_is_marked_ahead() -> None:
    line = _record(None, ReplanFailure("planner process died", 3.25), ahead=True)
    assert line.startswith("{\"t_s\": 12.346, \"kind\": \"ahead\", ")


def test_without_a_record_directory_nothing_is_written() -> None:
    PlannerLog(MISSION, None).record(None, None, [], ReplanFailure("x", 0.0), tracked=(0.0, {}),  # type: ignore[arg-type]
                                     bits_remaining=np.zeros(1), bits_requested=np.zeros(1))


def test_a_paced_replan_record_ends_with_its_latency_budget_lead_and_clock_rate() -> None:
    line = _record(None, ReplanFailure("planner process died", 3.25),
                   pacing=ReplanPacing(budget_ms=50.0, lead_s=1.23456, clock_rate=9.87654, latency_ms=4.56789))
    assert line.endswith("\"bits_requested\": [1000.0, 0.0], \"latency_ms\": 4.568, \"worker_ms\": 3.25, "
                         "\"budget_ms\": 50.0, "
                         "\"lead_s\": 1.235, \"clock_rate\": 9.8765}\n")
