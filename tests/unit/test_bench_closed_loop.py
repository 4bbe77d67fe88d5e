"""bench.closed_loop judges a record from its files: the events it counts, the bars, the table."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

from bench.closed_loop import judge_record, markdown
from tests.support.synthetic_flight import flight_tlog, planner_log, scripted_flight
from uavdc.mission import load_mission

ROOT = Path(__file__).resolve().parents[2]


def _record(tmp_path: Path, events: list[str]) -> Path:
    mission_path = ROOT / "missions" / "paper-no-jamming.json"
    mission = load_mission(mission_path)
    f = scripted_flight(mission, [(60.0, 60.0, 30.0), (250.0, 50.0, 30.0)])  # north of tower1, clear of all
    d = tmp_path / "rec"
    d.mkdir()
    shutil.copy(mission_path, d / "mission.json")
    flight_tlog(mission, f).write(d / "flight.tlog")
    (d / "planner.jsonl").write_text("".join(json.dumps(r) + "\n" for r in planner_log(mission, f)))
    (d / "summary.json").write_text(json.dumps({"completed": True, "events": [
        {"t_s": 10.0 + i, "kind": "replan", "text": t} for i, t in enumerate(events)]}))
    return d


def test_a_clean_record_is_within_the_bars_and_counts_nothing(tmp_path: Path) -> None:
    r = judge_record(_record(tmp_path, ["late by 0.10 s; blended in over 1.5 s"]), "paper-no-jamming", "px4")
    assert r.completed and r.late_discarded == 0 and r.infeasible == 0
    # the scripted setpoints are the track itself: no step, no tracking error
    assert r.step_max_m is not None and r.step_max_m < 0.3
    assert r.tracking_p99_m is not None and r.tracking_p99_m < 0.5
    assert r.within_bars
    assert "Within the bars: 1/1 flights." in markdown([r], 5.0)


def test_discarded_and_infeasible_replans_are_counted_from_the_events(tmp_path: Path) -> None:
    events = ["late by 0.39 s; 1.3 m/s^2 off the commanded acceleration: cannot be blended within limits; discarded",
              "infeasible: acceleration 4.16 m/s² > a_max 2.5 at slot 40; keeping the last trajectory",
              "late by 0.02 s; blended in over 0.4 s"]
    r = judge_record(_record(tmp_path, events), "paper-no-jamming", "ardupilot")
    assert (r.late_discarded, r.infeasible) == (1, 1)
    row = markdown([r], 5.0).splitlines()[4]
    assert row.startswith("| paper-no-jamming | ardupilot | yes |") and "| 1 / 1 |" in row


def test_a_flight_inside_an_obstacle_margin_is_outside_the_bars(tmp_path: Path) -> None:
    r = judge_record(_record(tmp_path, []), "paper-no-jamming", "px4")
    assert r.within_bars and r.solve_ms is not None  # the replans after the first plan
    assert not dataclasses.replace(r, clearance_m=-0.1).within_bars
    assert dataclasses.replace(r, clearance_m=None).within_bars  # a mission without obstacles
