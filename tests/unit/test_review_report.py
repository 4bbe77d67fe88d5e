"""``companion review``: the report and figures from full, partial, damaged and compared records."""

from __future__ import annotations

import base64
import json
import re
from pathlib import Path

import numpy as np
import pytest

from companion.review.report import ReviewResult, review
from tests.support.synthetic_flight import flight_tlog, planner_log, scripted_flight
from uavdc.errors import UavdcError
from uavdc.mission import Mission, load_mission

ROOT = Path(__file__).resolve().parents[2]
PATH = [(0.0, 0.0, 30.0), (120.0, -40.0, 30.0), (250.0, 60.0, 30.0), (500.0, 0.0, 30.0)]
ALL_FIGURES = {"top_view", "data_remaining", "rate", "speed_height", "energy", "timing", "tracking", "view3d",
               "jammer_tracking"}
COMMON_ONLY = ["HEARTBEAT", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "GPS_GLOBAL_ORIGIN",
               "SET_POSITION_TARGET_LOCAL_NED", "EXTENDED_SYS_STATE"]


def _mission(name: str) -> tuple[Mission, Path]:
    path = ROOT / "missions" / f"{name}.json"
    return load_mission(path), path


def _write_record(d: Path, mission_name: str, *, speed_mps: float = 15.0, include: list[str] | None = None,
                  with_planner: bool = True, with_mission: bool = True) -> Path:
    mission, path = _mission(mission_name)
    f = scripted_flight(mission, PATH, speed_mps=speed_mps)
    d.mkdir(parents=True, exist_ok=True)
    flight_tlog(mission, f, include=include).write(d / "flight.tlog")
    if with_mission:
        (d / "mission.json").write_text(path.read_text())
    if with_planner:
        (d / "planner.jsonl").write_text("".join(json.dumps(r) + "\n" for r in planner_log(mission, f)))
    return d


def _png_size(png: bytes) -> tuple[int, int]:
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    return int.from_bytes(png[16:20], "big"), int.from_bytes(png[20:24], "big")


def _embedded_images(html: str) -> list[bytes]:
    return [base64.b64decode(m) for m in re.findall(r'src="data:image/png;base64,([A-Za-z0-9+/=]+)"', html)]


@pytest.fixture(scope="module")
def full(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, ReviewResult]:
    d = _write_record(tmp_path_factory.mktemp("full") / "rec", "paper-dynamic-jamming")
    return d, review(d, d / "review")


def test_full_record_gives_every_figure_and_a_self_contained_report(full: tuple[Path, ReviewResult]) -> None:
    _, result = full
    assert {p.stem for p in result.figures} == ALL_FIGURES
    html = result.report.read_text()
    images = _embedded_images(html)
    assert len(images) == len(ALL_FIGURES)
    assert {_png_size(png) for png in images} == {_png_size(p.read_bytes()) for p in result.figures}
    # Self-contained: nothing is fetched from elsewhere.
    assert not re.search(r'(src|href)="(?!data:)', html)
    assert result.warnings == ()
    assert result.notes == ()


def test_report_table_has_pass_fail_against_the_mission(full: tuple[Path, ReviewResult]) -> None:
    _, result = full
    html = result.report.read_text()
    s = result.summaries[0]
    # 15 m/s past the SN does not collect 200 kbit with this radio script: that is a FAIL row.
    assert s["sensors"][0]["bits_collected"] < s["sensors"][0]["bits_required"]
    row = re.search(r"<tr><td>data from sn1</td><td>([^<]*)</td><td class=\"(\w+)\">", html)
    assert row is not None and row.group(2) == "FAIL"
    assert f"{s['sensors'][0]['bits_collected'] / 1e3:.1f} / 200.0 kbit" == row.group(1)
    clear = re.search(r"obstacle clearance \(eq. 44 margin\)</td><td>([-\d.]+) m</td><td class=\"(\w+)\">", html)
    assert clear is not None
    assert clear.group(2) == ("PASS" if s["min_clearance_m"] >= 0 else "FAIL")
    assert re.search(r"mission completed[^<]*</td><td>yes</td><td class=\"PASS\">", html)
    # The record's own limits: continuity, tracking, replan latency, each judged from the summary's numbers.
    jump = re.search(r"setpoint continuity \(largest jump, ≤ 0.3 m\)</td><td>([\d.]+) m</td><td class=\"(\w+)\">", html)
    assert jump is not None and float(jump.group(1)) == pytest.approx(s["setpoint_jump_max_m"], abs=0.005)
    assert jump.group(2) == ("PASS" if s["setpoint_jump_max_m"] <= 0.3 else "FAIL")
    track = re.search(r"tracking error \(p99 ≤ 2, max ≤ 5 m\)</td><td>p99 ([\d.]+), max ([\d.]+) m</td>"
                      r"<td class=\"(\w+)\">", html)
    assert track is not None
    assert float(track.group(2)) == pytest.approx(s["tracking_error_m"]["max"], abs=0.005)
    ok = s["tracking_error_m"]["p99"] <= 2.0 and s["tracking_error_m"]["max"] <= 5.0
    assert track.group(3) == ("PASS" if ok else "FAIL")
    lat = re.search(r"replan latency after the first plan \([^)]*\)</td><td>p50 ([\d.]+), p95 ([\d.]+), "
                    r"max ([\d.]+) ms</td><td class=\"(\w+)\">", html)
    assert lat is not None and float(lat.group(3)) == pytest.approx(s["replan_latency_ms"]["max"], abs=0.005)


def test_only_common_messages_drops_data_plots_with_a_note(tmp_path: Path) -> None:
    d = _write_record(tmp_path / "rec", "paper-static-jamming", include=COMMON_ONLY, with_planner=False)
    result = review(d, tmp_path / "out")
    made = {p.stem for p in result.figures}
    assert {"top_view", "speed_height", "energy", "timing", "tracking", "view3d"} <= made
    assert "data_remaining" not in made and "rate" not in made
    html = result.report.read_text()
    assert "no SENSOR_LINK in the log: data plots skipped" in html
    assert "no planner log" in html
    assert result.summaries[0]["sensors"][0]["bits_collected"] is None
    assert result.summaries[0]["replan_latency_ms"] is None
    assert re.search(r"replan latency after the first plan \([^)]*\)</td><td>no planner log</td><td class=\"na\">",
                     html)


def test_without_setpoints_the_tracking_figure_is_dropped_with_a_note(tmp_path: Path) -> None:
    include = [m for m in COMMON_ONLY if m != "SET_POSITION_TARGET_LOCAL_NED"]
    d = _write_record(tmp_path / "rec", "paper-static-jamming", include=include)
    result = review(d, tmp_path / "out")
    assert "tracking" not in {p.stem for p in result.figures}
    assert any(n.startswith("tracking: ") and "SET_POSITION_TARGET_LOCAL_NED" in n for n in result.notes)
    s = result.summaries[0]
    assert s["setpoint_jump_max_m"] is None and s["tracking_error_m"] is None
    assert s["replan_latency_ms"] is not None  # the planner log is there


def test_lone_tlog_without_mission_or_planner(tmp_path: Path) -> None:
    d = _write_record(tmp_path / "rec", "paper-no-jamming", with_planner=False, with_mission=False)
    lone = tmp_path / "somewhere" / "capture.tlog"
    lone.parent.mkdir()
    lone.write_bytes((d / "flight.tlog").read_bytes())
    result = review(lone, tmp_path / "out")
    assert "top_view" in {p.stem for p in result.figures}
    assert any("no mission" in n for n in result.notes)
    assert result.summaries[0]["min_clearance_m"] is None
    assert result.report.exists()


def test_truncated_tlog_gives_partial_report_and_warning(tmp_path: Path) -> None:
    d = _write_record(tmp_path / "rec", "paper-dynamic-jamming")
    raw = (d / "flight.tlog").read_bytes()
    (d / "flight.tlog").write_bytes(raw[: len(raw) // 2 + 5])
    result = review(d, tmp_path / "out")
    assert any("truncated" in w for w in result.warnings)
    assert "truncated" in result.report.read_text()
    assert result.summaries[0]["completed"] is False  # the log ends mid-flight
    assert "speed_height" in {p.stem for p in result.figures}


def test_corrupted_tlog_gives_report_and_warning(tmp_path: Path) -> None:
    d = _write_record(tmp_path / "rec", "paper-dynamic-jamming")
    raw = bytearray((d / "flight.tlog").read_bytes())
    rng = np.random.default_rng(11)
    for i in rng.choice(len(raw), size=300, replace=False):
        raw[i] = int(rng.integers(0, 256))
    (d / "flight.tlog").write_bytes(bytes(raw))
    (d / "planner.jsonl").write_text((d / "planner.jsonl").read_text()[:-40] + "\n{not json\n")
    result = review(d, tmp_path / "out")
    assert any("CRC" in w or "corrupted" in w for w in result.warnings)
    assert any("planner.jsonl" in w for w in result.warnings)
    assert result.report.exists() and len(result.figures) >= 5


def test_garbage_file_still_reports(tmp_path: Path) -> None:
    junk = tmp_path / "junk.tlog"
    junk.write_bytes(np.random.default_rng(5).integers(0, 256, 20_000, dtype=np.uint8).tobytes())
    result = review(junk, tmp_path / "out")
    assert result.figures == ()
    assert result.warnings
    assert "skipped" in result.report.read_text()


def test_missing_input_is_an_error(tmp_path: Path) -> None:
    with pytest.raises(UavdcError, match="no such file"):
        review(tmp_path / "nope", tmp_path / "out")
    (tmp_path / "empty").mkdir()
    with pytest.raises(UavdcError, match=r"no flight\.tlog"):
        review(tmp_path / "empty", tmp_path / "out")


def test_compare_overlays_runs_with_their_names(tmp_path: Path) -> None:
    a = _write_record(tmp_path / "data100k", "paper-data-100k", speed_mps=10.0)
    b = _write_record(tmp_path / "data1m", "paper-data-1m", speed_mps=20.0)
    result = review(a, tmp_path / "cmp", compare=[b])
    names = {p.name for p in result.figures}
    assert {"compare_data_remaining.png", "compare_energy.png", "compare_speed_height.png",
            "compare_energy_bars.png"} <= names
    assert len(result.summaries) == 2
    html = result.report.read_text()
    for mission_name in ("paper-data-100k", "paper-data-1m"):
        assert re.search(rf"<th>{mission_name} \(\w+\)</th>", html)
    # Different flights, different energies: the overlay has two distinct series to show.
    e = [s["energy"]["paper_effort"] for s in result.summaries]
    assert e[0] != pytest.approx(e[1])


def test_compare_same_mission_labels_by_directory(tmp_path: Path) -> None:
    a = _write_record(tmp_path / "runA", "paper-no-jamming", speed_mps=10.0)
    b = _write_record(tmp_path / "runB", "paper-no-jamming", speed_mps=14.0)
    result = review(a, tmp_path / "cmp", compare=[b])
    html = result.report.read_text()
    assert "[runA]" in html and "[runB]" in html


def test_the_jammer_tracking_figure_judges_the_estimates_and_finds_the_reflections(tmp_path: Path) -> None:
    """The planner log's estimates against the truth (the synthetic log's are 20 m north shrinking to 0, 2 m σ):
    errors and NEES exactly as scripted; the tlog's bearings replayed through the tracker: the 30° reflections
    are rejected once the track has converged, the true bearings are not, and each bearing's error is known."""
    from companion.review.jammer_tracking import estimate_series, replay_bearings
    from companion.review.record import load_record

    mission, path = _mission("paper-static-jamming")
    f = scripted_flight(mission, PATH, speed_mps=10.0)
    d = tmp_path / "rec"
    d.mkdir()
    flight_tlog(mission, f, bearing_hz=5.0).write(d / "flight.tlog")
    (d / "mission.json").write_text(path.read_text())
    log = planner_log(mission, f)
    (d / "planner.jsonl").write_text("".join(json.dumps(r) + "\n" for r in log))
    rec = load_record(d, mission=mission)
    series = estimate_series(rec, mission)
    assert [s.jammer_id for s in series] == [j.id for j in mission.jammers]
    t_a, t_b = f.t_takeoff_s, f.t_landed_s
    expected = 20.0 * (1.0 - (series[0].t_s - t_a) / (t_b - t_a))
    assert series[0].error_m == pytest.approx(expected, abs=1e-6)
    assert series[0].sigma_m == pytest.approx(2.0)
    assert series[0].nees == pytest.approx(expected**2 / 4.0, rel=1e-6)
    replay = replay_bearings(rec, mission)
    assert replay is not None and len(replay.t_s) == rec.bearings
    reflected = np.abs(replay.error_deg) > 15.0
    assert reflected.mean() == pytest.approx(0.1, abs=0.01)
    assert np.abs(replay.error_deg[~reflected]).max() < 0.01 and np.abs(replay.error_deg[reflected]).min() > 29.9
    late = replay.t_s > t_a + 15.0
    assert replay.gated[reflected & late].mean() >= 0.8
    assert replay.gated[~reflected].mean() <= 0.02
    result = review(d, tmp_path / "out")
    assert "jammer_tracking" in {p.stem for p in result.figures}
