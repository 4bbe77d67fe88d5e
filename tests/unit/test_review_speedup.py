"""The review's times at a simulation speed-up: tlog stamps are wall time, time_boot_ms is vehicle time.

A sped-up simulation on a loaded machine does not keep a constant ratio between the two clocks
(it falls behind its speed-up and catches up), so the summary's times must come from the
vehicle's clock at every message, never from one ratio or offset for the whole log.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from companion.review.metrics import compute_summary
from companion.review.record import load_record
from tests.support.synthetic_flight import ScriptedFlight, flight_tlog, scripted_flight
from uavdc.mission import Mission, load_mission

ROOT = Path(__file__).resolve().parents[2]
MISSION_PATH = ROOT / "missions" / "paper-no-jamming.json"
PATH = [(120.0, -60.0, 30.0), (250.0, 60.0, 30.0)]
EXT_HZ = 2.0
POS_HZ = 10.0


@pytest.fixture(scope="module")
def mission() -> Mission:
    return load_mission(MISSION_PATH)


@pytest.fixture(scope="module")
def flight(mission: Mission) -> ScriptedFlight:
    return scripted_flight(mission, PATH, speed_mps=4.0)  # slow: a long flight, as in the observed record


def _falling_behind(rate_fast: float, rate_slow: float, slow_from_s: float,
                    slow_to_s: float) -> Callable[[float], float]:
    """Wall seconds for vehicle seconds t: ``rate_fast`` x real time except ``rate_slow`` x inside the slow stretch."""
    def wall(t: float) -> float:
        before = min(t, slow_from_s)
        slow = min(max(t - slow_from_s, 0.0), slow_to_s - slow_from_s)
        after = max(t - slow_to_s, 0.0)
        return before / rate_fast + slow / rate_slow + after / rate_fast
    return wall


def _truth(mission: Mission, f: ScriptedFlight) -> dict[str, float]:
    """What the script itself says, sampled as the tlog samples it (landed state at EXT_HZ, positions at POS_HZ)."""
    t0, t1 = float(f.t_s[0]), float(f.t_s[-1])
    ext_t = np.arange(t0, t1, 1.0 / EXT_HZ)
    air = (ext_t > f.t_takeoff_s) & (ext_t < f.t_landed_s)
    first, last = int(np.argmax(air)), len(air) - 1 - int(np.argmax(air[::-1]))
    takeoff, touchdown = float(ext_t[first]), float(ext_t[last + 1])
    pos_t = np.arange(t0, t1, 1.0 / POS_HZ)
    p = np.stack([np.interp(pos_t, f.t_s, f.p[:, k]) for k in range(3)], axis=1)
    near = (np.linalg.norm(p - np.asarray(mission.goal), axis=1) <= 5.0) & (pos_t >= takeoff)
    goal = float(pos_t[int(np.argmax(near))])
    # Leaving the start: the last position sample within 5 m of it before the goal.
    at_start = (np.linalg.norm(p - np.asarray(mission.start), axis=1) <= 5.0) & (pos_t >= takeoff) & (pos_t <= goal)
    depart = float(pos_t[len(at_start) - 1 - int(np.argmax(at_start[::-1]))])
    return {"takeoff": takeoff, "touchdown": touchdown, "goal": goal, "depart": depart}


def _record(tmp: Path, mission: Mission, f: ScriptedFlight, **kwargs: object) -> Path:
    flight_tlog(mission, f, pos_hz=POS_HZ, ext_hz=EXT_HZ, **kwargs).write(tmp / "flight.tlog")  # type: ignore[arg-type]
    (tmp / "mission.json").write_text(MISSION_PATH.read_text())
    return tmp


@pytest.mark.parametrize("wall_of", [
    pytest.param(None, id="real-time"),
    pytest.param(lambda t: t / 10.0, id="speedup-10"),
    # 10x, then 2x for a minute of vehicle time (the simulation could not keep up), then 10x again.
    pytest.param(_falling_behind(10.0, 2.0, 60.0, 120.0), id="speedup-10-falling-behind"),
    pytest.param(_falling_behind(10.0, 1.0, 20.0, 200.0), id="speedup-10-stalled-most-of-the-flight"),
])
def test_summary_times_are_vehicle_times_at_any_speedup(tmp_path: Path, mission: Mission, flight: ScriptedFlight,
                                                        wall_of: Callable[[float], float] | None) -> None:
    truth = _truth(mission, flight)
    assert truth["goal"] - truth["takeoff"] > 100.0, "the script is meant to be a long flight"
    s = compute_summary(_record(tmp_path, mission, flight, wall_of=wall_of))
    # The landed state and the positions are sampled on vehicle time; the review maps each
    # landed-state message by its neighbouring position messages (within 1 ms of wall time here).
    tol_s = 0.02
    assert s["flight_window_s"] == pytest.approx([truth["takeoff"], truth["touchdown"]], abs=tol_s)
    assert s["goal_reached_t_s"] == pytest.approx(truth["goal"], abs=tol_s)
    assert s["mission_time_s"] == pytest.approx(truth["goal"] - truth["takeoff"], abs=tol_s)
    assert s["flight_time_s"] == pytest.approx(truth["touchdown"] - truth["takeoff"], abs=tol_s)
    assert truth["goal"] - truth["depart"] > 50.0  # the climb at the start is not part of the transit
    assert s["transit_s"] == pytest.approx(truth["goal"] - truth["depart"], abs=tol_s)


def test_clock_ratio_is_the_overall_rate_and_setpoints_keep_their_own_stamps(
        tmp_path: Path, mission: Mission, flight: ScriptedFlight) -> None:
    wall = _falling_behind(10.0, 2.0, 60.0, 120.0)
    rec = load_record(_record(tmp_path, mission, flight, wall_of=wall))
    t0, t1 = float(flight.t_s[0]), float(flight.t_s[-1])
    overall = (t1 - t0) / (wall(t1) - wall(t0))
    assert rec.clock_ratio == pytest.approx(overall, rel=0.01)
    # The companion stamps each setpoint with its own estimate of vehicle time: that is its time.
    sp_t = np.arange(t0, t1, 1.0 / 50.0)
    np.testing.assert_allclose(rec.setpoint_t_s, np.floor(sp_t * 1e3) / 1e3, atol=1e-6)
