"""bench.steps: every setpoint step above the bar is paired with the event that explains it, or with none."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np

from bench.steps import AFTER_S, BEFORE_S, explain_steps, explains, record_steps
from companion.review.metrics import SetpointJumps
from tests.support.synthetic_flight import flight_tlog, planner_log, scripted_flight
from uavdc.mission import load_mission

ROOT = Path(__file__).resolve().parents[2]


def _jumps(*steps: tuple[float, float]) -> SetpointJumps:
    t = np.arange(0.0, 100.0, 0.02)
    j = np.full(t.shape, 0.01)
    for at, size in steps:
        j[round(at / 0.02)] = size
    return SetpointJumps(t_s=t, jump_m=j)


def test_each_step_above_the_bar_gets_the_nearest_explaining_event_in_its_window() -> None:
    events = [{"t_s": 19.0, "kind": "failsafe", "text": "vehicle fell back to AUTO.LOITER: re-engaging"},
              {"t_s": 20.5, "kind": "failsafe", "text": "back in control (OFFBOARD)"},
              {"t_s": 50.0, "kind": "replan", "text": "tracking error 6.0 m: replanning from the measured position"},
              {"t_s": 70.0 - BEFORE_S - 0.5, "kind": "guard", "text": "setpoint refused (obstacle); holding"},
              {"t_s": 90.0 + AFTER_S - 0.2, "kind": "phase", "text": "TRANSIT -> HOLD: telemetry lost"}]
    steps = explain_steps(_jumps((20.0, 4.0), (50.0, 2.0), (70.0, 1.0), (90.0, 0.5), (95.0, 0.25)), events)
    assert [(round(s.t_s, 2), s.size_m) for s in steps] == [(20.0, 4.0), (50.0, 2.0), (70.0, 1.0), (90.0, 0.5)]
    assert steps[0].explained_by == "failsafe: back in control (OFFBOARD)"  # the nearer of the two
    assert steps[1].explained_by is None  # a re-anchor is blended in: a step there is a finding
    assert steps[2].explained_by is None  # the guard stop was too long before
    assert steps[3].explained_by == "phase: TRANSIT -> HOLD: telemetry lost"


def test_what_counts_as_an_explanation() -> None:
    assert explains({"kind": "setpoints", "text": "our setpoint stream stalled for 0.51 s"})
    assert explains({"kind": "link", "text": "telemetry back"})
    assert explains({"kind": "phase", "text": "HOLD -> TRANSIT: telemetry back"})
    assert not explains({"kind": "phase", "text": "TRANSIT -> COLLECT"})
    assert not explains({"kind": "replan", "text": "late by 0.42 s; blended in over 2.3 s"})
    assert explain_steps(None, []) == []


def test_a_record_s_steps_come_from_its_tlog_and_its_events(tmp_path: Path) -> None:
    mission_path = ROOT / "missions" / "paper-no-jamming.json"
    mission = load_mission(mission_path)
    f = scripted_flight(mission, [(60.0, 60.0, 30.0), (250.0, 50.0, 30.0)], dt_s=0.02)  # one sample per setpoint
    # The command steps 3 m east at t = 40 s and 2 m at t = 45 s (positions follow: the tlog's setpoints are them).
    f = dataclasses.replace(f, p=f.p + np.where(f.t_s[:, None] >= 40.0, [0.0, 3.0, 0.0], 0.0)
                            + np.where(f.t_s[:, None] >= 45.0, [0.0, 2.0, 0.0], 0.0))
    shutil.copy(mission_path, tmp_path / "mission.json")
    flight_tlog(mission, f).write(tmp_path / "flight.tlog")
    (tmp_path / "planner.jsonl").write_text("".join(json.dumps(r) + "\n" for r in planner_log(mission, f)))
    events = [{"t_s": 39.5, "kind": "failsafe", "text": "back in control (OFFBOARD)"}]
    (tmp_path / "summary.json").write_text(json.dumps({"completed": True, "events": events}))
    steps = record_steps(tmp_path)
    assert [round(s.t_s) for s in steps] == [40, 45]
    assert [s.explained_by for s in steps] == ["failsafe: back in control (OFFBOARD)", None]
    assert 2.5 < steps[0].size_m < 3.5 and 1.5 < steps[1].size_m < 2.5
