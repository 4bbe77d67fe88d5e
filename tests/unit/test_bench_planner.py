"""bench.planner's headline: trimmed flight logs replay as the full ones; distributions leave out each first plan."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import bench.planner as bp
from bench.replay_replans import ReplayRow, read_log, trim_record
from tests.support.synthetic_flight import planner_log, scripted_flight
from uavdc.mission import Mission, load_mission

ROOT = Path(__file__).resolve().parents[2]
MISSION_PATH = ROOT / "missions" / "paper-dynamic-jamming.json"


@pytest.fixture(scope="module")
def mission() -> Mission:
    return load_mission(MISSION_PATH)


def _full_log(mission: Mission) -> list[dict[str, Any]]:
    f = scripted_flight(mission, [(120.0, -40.0, 30.0), (250.0, 60.0, 30.0)], speed_mps=12.0)
    rows = planner_log(mission, f)
    for n, r in enumerate(rows):
        r["bits_remaining"] = [max(200000 - 5000 * n, 0)]
        for j in r["jammers"]:
            j["id"] = mission.jammers[j["id"]].id
            j["velocity"] = [1.0, -0.5]
            j["radius_m"] = 4.0
        if n % 5 == 3:  # now and then the SN has no corridor
            r["corridors"] = [{"sensor_id": "sn1", "unservable": "jammed", "polygon": []}]
    return rows


def test_a_trimmed_log_replays_exactly_as_the_full_one(tmp_path: Path, mission: Mission) -> None:
    full = _full_log(mission)
    (tmp_path / "full.jsonl").write_text("".join(json.dumps(r) + "\n" for r in full))
    (tmp_path / "trim.jsonl").write_text("".join(json.dumps(trim_record(r)) + "\n" for r in full))
    assert (tmp_path / "trim.jsonl").stat().st_size < (tmp_path / "full.jsonl").stat().st_size / 3
    a, b = read_log(tmp_path / "full.jsonl", mission), read_log(tmp_path / "trim.jsonl", mission)
    assert len(a) == len(b) == len(full)
    for x, y in zip(a, b, strict=True):
        assert (x.t_s, x.slot_s, x.unservable_ids, x.logged_ms) == (y.t_s, y.slot_s, y.unservable_ids, y.logged_ms)
        np.testing.assert_array_equal(x.p0, y.p0)
        np.testing.assert_array_equal(x.path[:3], y.path)
        np.testing.assert_array_equal(x.bits_remaining, y.bits_remaining)
        assert [(j.index, *j.position, *j.velocity, j.radius_m) for j in x.jammers] == \
               [(j.index, *j.position, *j.velocity, j.radius_m) for j in y.jammers]
    assert any(x.unservable_ids for x in b)
    trimmed = trim_record(full[0])
    assert trimmed["path_slots"] == len(full[0]["path"]) - 1
    assert all("polygon" not in c for c in trimmed["corridors"])
    assert all("cov" not in j for j in trimmed["jammers"]) and any("cov" in j for j in full[0]["jammers"])
    assert trim_record(trimmed) == trimmed  # trimming a stored log again changes nothing


def _rows(ms: list[float]) -> list[ReplayRow]:
    return [ReplayRow(t_s=float(i), ms=m, cpu_ms=m / 2, logged_ms=m, warm_offered=i > 0, path_kind="warm+ok",
                      feasible=True, iterations=1, n_slots=40, reason="") for i, m in enumerate(ms)]


def _flight(name: str) -> bp.StoredFlight:
    return bp.StoredFlight(name, Path(f"{name}.json"), Path(f"{name}.jsonl"), {"speedup": 1.0})


def test_the_headline_pools_every_replan_after_each_first_plan() -> None:
    a, b = _rows([900.0, 4.0, 6.0, 8.0]), _rows([3000.0, 5.0, 400.0])
    doc = bp.closed_loop([_flight("a"), _flight("b")], [a, b])
    pooled = [4.0, 6.0, 8.0, 5.0, 400.0]
    head = doc["headline"]
    assert head["replans"] == len(pooled) and head["flights"] == 2
    assert head["p50_ms"] == pytest.approx(float(np.percentile(pooled, 50)))
    assert head["p95_ms"] == pytest.approx(float(np.percentile(pooled, 95)))
    assert head["max_ms"] == 400.0
    assert head["cpu_max_ms"] == 200.0
    assert head["met"] == {"p50": True, "p95": False, "max": False}
    assert doc["by_mission"]["a"]["first_plan_ms"] == 900.0 and doc["by_mission"]["a"]["max_ms"] == 8.0
    assert doc["first_plans"]["max_ms"] == 3000.0


def test_a_stored_flight_is_replayed_without_flying(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    d = tmp_path / "paper-dynamic-jamming"
    d.mkdir()
    (d / "planner.jsonl").write_text("")
    (d / "mission.json").write_text(MISSION_PATH.read_text())
    (d / "flight.json").write_text(json.dumps({"speedup": 1.0, "completed": True}))

    def no_flying(*args: object, **kwargs: object) -> None:
        raise AssertionError("a stored flight must not be flown again")

    monkeypatch.setattr(bp, "record_flight", no_flying)
    f = bp.stored_flight(MISSION_PATH, record=False, speedup=1.0, flights=tmp_path)
    assert f.log == d / "planner.jsonl" and f.meta["completed"] is True
    with pytest.raises(AssertionError, match="flown again"):
        bp.stored_flight(MISSION_PATH, record=True, speedup=1.0, flights=tmp_path)


def test_a_closed_loop_run_s_px4_flights_become_the_stored_flights(tmp_path: Path) -> None:
    mission = load_mission(MISSION_PATH)
    rec = tmp_path / "records" / f"{MISSION_PATH.stem}-px4"
    rec.mkdir(parents=True)
    (rec / "mission.json").write_text(MISSION_PATH.read_text())
    rows = planner_log(mission, scripted_flight(mission, [(250.0, 80.0, 30.0)]))
    (rec / "planner.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    (rec / "summary.json").write_text(json.dumps({"completed": True, "time_scale": 1.0, "replans": len(rows),
                                                  "replan_latency_ms": {"p50": 9.0, "p95": 20.0, "max": 40.0}}))
    flights = tmp_path / "flights"
    bp.keep_closed_loop_flights(tmp_path / "records", flights)
    (stored,) = flights.iterdir()  # the missions the run did not fly are left alone
    assert stored.name == MISSION_PATH.stem
    meta = json.loads((stored / "flight.json").read_text())
    assert meta["completed"] is True and meta["speedup"] == 1.0 and meta["latency_ms_in_flight"]["p50"] == 9.0
    kept = [json.loads(x) for x in (stored / "planner.jsonl").read_text().splitlines()]
    assert [r["t_s"] for r in kept] == [r["t_s"] for r in rows]
    assert load_mission(stored / "mission.json").name == mission.name
