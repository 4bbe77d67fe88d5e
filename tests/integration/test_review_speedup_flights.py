"""Speed-up honesty: one mission flown at speedup 1 and at speedup 10; the summaries' times agree with the record.

The speedup-1 flight is also the suite's one real-time mission end to end (all data, landed at the goal).

The record's tlog stamps are wall time and the autopilot's ``time_boot_ms`` vehicle time, which
at speedup 10 run about 10x apart (and by a varying factor when the simulation falls behind on a
loaded machine). The summary must give vehicle times at any speed-up. Each flight's
``flight_window_s``, ``goal_reached_t_s``, ``mission_time_s`` and ``flight_time_s`` are checked
against the tlog read independently (pymavlink, in file order), and the two flights against each
other on what the autopilot alone flies: its landing descent. Their mission times themselves are
not compared: when the companion falls behind at speedup 10 on a loaded machine it flies a
different (slower) flight, e.g. 38 s at speedup 1 against 92 and 143 s at speedup 10 here.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from pymavlink import mavutil

from uavdc.frames import Geodetic, LocalFrame
from uavdc.mission import Mission, load_mission

ROOT = Path(__file__).resolve().parents[2]
MISSION = ROOT / "missions" / "paper-no-jamming.json"
MAV_LANDED_STATE_UNDEFINED, MAV_LANDED_STATE_ON_GROUND = 0, 1
MAV_LANDED_STATE_LANDING = 4
GOAL_TOLERANCE_M = 5.0  # the summary's definition of arrival (docs/flight-record.md)
pytestmark = [pytest.mark.slow, pytest.mark.timeout(1500)]


@dataclass(frozen=True)
class Bracket:
    """The vehicle times of the autopilot position messages just before and just after an event in the tlog."""

    before_s: float
    after_s: float

    def holds(self, t_s: float) -> bool:
        return self.before_s - 1e-3 <= t_s <= self.after_s + 1e-3


@dataclass(frozen=True)
class FromTlog:
    takeoff: Bracket
    touchdown: Bracket | None  # None: still airborne when the log ends
    landing: Bracket | None  # the autopilot's landed state first LANDING: its own descent begins
    goal_s: float | None  # time_boot_ms of the first GLOBAL_POSITION_INT within 5 m of the goal after take-off
    last_s: float  # time_boot_ms of the last GLOBAL_POSITION_INT
    last_xy: tuple[float, float]  # where the last GLOBAL_POSITION_INT puts the vehicle (mission x, y)


def _from_tlog(path: Path, mission: Mission) -> FromTlog:
    """Take-off, touch-down and goal arrival from the raw tlog, without the review's reader or time map."""
    conn = mavutil.mavlink_connection(str(path), dialect="common", robust_parsing=True)
    home = LocalFrame(Geodetic(mission.home.lat_deg, mission.home.lon_deg, mission.home.alt_m))
    last_pos_s: float | None = None
    pending: list[str] = []  # landed-state edges waiting for the next position message
    edges: dict[str, list[float]] = {}
    was_air: bool | None = None
    takeoff_after: float | None = None
    goal_s: float | None = None
    last_gpi_s = math.nan
    last_xy = (math.nan, math.nan)
    while (msg := conn.recv_match(blocking=False)) is not None:
        kind = msg.get_type()
        if kind in ("LOCAL_POSITION_NED", "GLOBAL_POSITION_INT") and msg.get_srcComponent() == 1:
            t = msg.time_boot_ms / 1e3
            for name in pending:
                edges[name].append(t)
            pending = []
            last_pos_s = t
            if kind == "GLOBAL_POSITION_INT":
                last_gpi_s = t
                p = home.mission_from_geodetic(Geodetic(msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3))
                last_xy = (float(p[0]), float(p[1]))
            if kind == "GLOBAL_POSITION_INT" and takeoff_after is not None and goal_s is None \
                    and math.dist(p, mission.goal) <= GOAL_TOLERANCE_M:
                goal_s = t
        elif kind == "EXTENDED_SYS_STATE" and msg.landed_state != MAV_LANDED_STATE_UNDEFINED and last_pos_s is not None:
            if msg.landed_state == MAV_LANDED_STATE_LANDING and "landing" not in edges:
                edges["landing"] = [last_pos_s]
                pending.append("landing")
            air = msg.landed_state != MAV_LANDED_STATE_ON_GROUND
            edge = "takeoff" if air else "touchdown"
            # The first take-off counts, and the last touch-down (a bounce lands twice).
            if was_air is not None and air != was_air and not (edge == "takeoff" and "takeoff" in edges):
                edges[edge] = [last_pos_s]
                pending.append(edge)
                if edge == "takeoff":
                    takeoff_after = last_pos_s
            was_air = air
    assert len(edges.get("takeoff", [])) == 2, f"no take-off in the log: {edges}"

    def bracket(name: str) -> Bracket | None:
        return Bracket(*edges[name]) if len(edges.get(name, [])) == 2 else None

    return FromTlog(Bracket(*edges["takeoff"]), bracket("touchdown"), bracket("landing"), goal_s, last_gpi_s, last_xy)


def _simulate(out: Path, speedup: float) -> tuple[dict[str, Any], str]:
    """Fly; the summary the companion wrote and its one-line verdict (a failed flight still has its record)."""
    proc = subprocess.run(
        [sys.executable, "-m", "companion", "simulate", str(MISSION), "--out", str(out), "--speedup", str(speedup),
         "--quiet", "--no-report"], capture_output=True, text=True, timeout=900)
    assert "Traceback" not in proc.stderr, proc.stderr[-3000:]
    summary: dict[str, Any] = json.loads((out / "summary.json").read_text())
    return summary, proc.stdout.strip()


def _assert_agrees_with_record(summary: dict[str, Any], rec: FromTlog) -> None:
    t_on, t_off = summary["flight_window_s"]
    # The landed state has no boot time: it lies between the position messages around it, whatever the speed-up.
    assert rec.takeoff.holds(t_on), (t_on, rec.takeoff)
    if rec.touchdown is not None:
        assert rec.touchdown.holds(t_off), (t_off, rec.touchdown)
    else:  # still airborne at the end: the window ends with the last position
        assert t_off == pytest.approx(rec.last_s, abs=1e-6)
    assert summary["flight_time_s"] == pytest.approx(t_off - t_on, abs=1e-6)
    # Arrival is a position sample's own time_boot_ms: the same sample, found independently.
    if rec.goal_s is not None:
        assert summary["goal_reached_t_s"] == pytest.approx(rec.goal_s, abs=1e-6)
        assert summary["mission_time_s"] == pytest.approx(rec.goal_s - t_on, abs=1e-6)
    else:
        assert summary["goal_reached_t_s"] is None
        assert summary["mission_time_s"] == pytest.approx(summary["flight_time_s"], abs=1e-6)


def test_summary_times_agree_with_the_record_at_speedup_1_and_10(tmp_path: Path) -> None:
    mission = load_mission(MISSION)
    runs, records, verdicts = {}, {}, {}
    for k in (1.0, 10.0):
        out = tmp_path / f"speedup-{k:g}"
        summary, verdicts[k] = _simulate(out, k)
        assert summary["time_scale"] == k
        rec = _from_tlog(out / "flight.tlog", mission)
        _assert_agrees_with_record(summary, rec)  # whatever became of the flight, its times are the record's
        runs[k], records[k] = summary, rec
    for k, s in runs.items():
        assert s["completed"] is True, (k, verdicts[k], [e for e in s.get("events", []) if e["kind"] != "sensor"])
    # The real-time flight is the timing the companion would see on a vehicle: it collects every bit,
    # keeps its clearance and lands at the goal (where the tlog, not the summary, says it ended).
    real = runs[1.0]
    assert all(sn["bits_collected"] >= sn["bits_required"] for sn in real["sensors"]), real["sensors"]
    assert real["min_clearance_m"] is None or real["min_clearance_m"] >= 0.0
    assert math.dist(records[1.0].last_xy, mission.goal[:2]) <= 3.0, records[1.0].last_xy
    assert real["setpoint_interval_ms"]["p50"] is not None
    # From its landed state turning LANDING to touch-down the autopilot flies alone: it descends
    # 30 m at its landing speed, which the SITL flies in vehicle time, the same at any speed-up.
    # Both ends are EXTENDED_SYS_STATE samples, 0.5 s apart: up to 1 s between two flights from the
    # sampling, plus the approach speed the descent starts from (43.5 s in four flights measured at
    # speedup 1 and 10). 3 s allows for that; a clock mix-up at speedup 10 would change it tenfold.
    landing = {k: runs[k]["flight_window_s"][1] - rec.landing.before_s for k, rec in records.items()
               if rec.landing is not None}
    assert set(landing) == {1.0, 10.0}, records
    assert landing[10.0] == pytest.approx(landing[1.0], abs=3.0), landing
    assert landing[1.0] > 20.0  # a real descent, not an empty window
