"""bench.chance counts collection slots from a record's files: inside the adopted plan's corridor, data missing."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from bench.chance import collection_slots
from tests.support.synthetic_flight import flight_tlog, planner_log, range_gated_rate, scripted_flight
from uavdc.mission import Mission, load_mission, parse_mission

ROOT = Path(__file__).resolve().parents[2]


def _record(tmp_path: Path, mission: Mission) -> tuple[Path, dict[str, int], np.ndarray, np.ndarray]:
    """A scripted flight over the SN, heard within 60 m (3-D), with 100 m octagons as the corridors."""
    sn = np.asarray(mission.sensors[0].position, dtype=float)
    f = scripted_flight(mission, [(250.0, 0.0, 30.0), (250.0, 60.0, 30.0)], speed_mps=5.0)
    d = tmp_path / "rec"
    d.mkdir()
    (d / "mission.json").write_text(mission.model_dump_json())
    flight_tlog(mission, f, link_hz=5.0, rate_fn=range_gated_rate(2.0 * mission.radio.min_rate_bps, 60.0)).write(
        d / "flight.tlog")
    rows = planner_log(mission, f, corridor_radius_m=100.0)
    for n, r in enumerate(rows):
        r["adopted"] = n % 2 == 0  # only the adopted plans' corridors count (all the same here)
        r["corridors"] = [{"sensor_id": s.id, "height_m": 30.0, "polygon": poly}  # as runtime/planner_log.py
                          for s, poly in zip(mission.sensors, r["corridors"], strict=True)]
    (d / "planner.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    # Independently: the 5 Hz samples from the first adopted plan on, their distance from the SN.
    t = np.arange(f.t_s[0], f.t_s[-1], 0.2)
    t = t[t >= rows[0]["t_s"]]
    p = np.column_stack([np.interp(t, f.t_s, f.p[:, k]) for k in range(3)])
    return d, collection_slots(d, mission), np.linalg.norm(p[:, :2] - sn[:2], axis=1), np.linalg.norm(p - sn, axis=1)


def test_slots_are_the_samples_inside_the_corridor_and_those_heard_below_r_th_are_counted(tmp_path: Path) -> None:
    _, got, r_xy, d3 = _record(tmp_path, load_mission(ROOT / "missions" / "paper-no-jamming.json"))
    # inside the octagon: surely within its inscribed radius (100 cos 22.5°), surely not beyond 100 m
    surely_in, maybe_in = r_xy <= 100.0 * np.cos(np.pi / 8), r_xy <= 100.0
    assert 50 < int(surely_in.sum()) <= got["slots"] <= int(maybe_in.sum())
    # below r_th as received: inside the corridor but beyond the 60 m the SN is heard
    assert 0 < int((surely_in & (d3 > 60.0)).sum()) <= got["received_below"] <= int((maybe_in & (d3 > 60.0)).sum())
    # no jammer: the SN's expected rate (11) is above r_th over the whole corridor
    assert got["expected_below"] == 0


@pytest.mark.parametrize("on_the_sn", [True, False])
def test_expected_rate_below_r_th_is_judged_at_the_true_jammers(tmp_path: Path, on_the_sn: bool) -> None:
    doc = json.loads(load_mission(ROOT / "missions" / "paper-static-jamming.json").model_dump_json())
    if on_the_sn:  # a 5 W jammer on top of the SN: no point of any corridor gets r_th
        doc["sim"]["jammer_motion"]["j1"] = {"type": "static", "position": [250.0, 60.0]}
    else:  # both jammers 5 km away: every point does
        doc["sim"]["jammer_motion"] = {j: {"type": "static", "position": [5000.0, 5000.0 + 10 * i]}
                                      for i, j in enumerate(("j1", "j2"))}
    _, got, _, _ = _record(tmp_path, parse_mission(doc))
    assert got["slots"] > 50
    assert got["expected_below"] == (got["slots"] if on_the_sn else 0)
