"""Setpoint continuity, tracking error, replan latency and handovers, against independent loops.

The tlogs are built message by message so the numbers the review must find are known: a
constant-velocity flight whose setpoints step sideways for ten seconds, with a gap in the stream.
"""

from __future__ import annotations

import bisect
import itertools
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from companion.review.html_report import FAIL, PASS, UNKNOWN, checks
from companion.review.metrics import (
    compute_summary,
    handover_times_s,
    replan_latency_ms,
    replan_pacing,
    replan_solve_ms,
    setpoint_jumps,
    tracking_error,
)
from companion.review.record import SetpointClock, load_record
from tests.support.synthetic_flight import DEFAULT_BOOT_UNIX_S, TlogBuilder
from uavdc.dialect import uavdc as mavlink

SPEED_MPS = 5.0
T_TAKEOFF_S, T_LAND_S = 10.0, 70.0
SP_START_S, SP_END_S = 5.0, 75.0
OFFSET_FROM_S, OFFSET_TO_S, OFFSET_EAST_M = 30.0, 40.0, 1.0
GAP_FROM_S, GAP_TO_S = 50.0, 53.0
H_M = 20.0
LPN_HZ, SP_HZ, EXT_HZ = 10.0, 50.0, 10.0
COMPANION = 191


def _vehicle(t: float) -> tuple[float, float, float]:
    """Reported NED position: hovering, then north at SPEED_MPS, then hovering, all at H_M.

    Take-off and touch-down are the landed state's (EXTENDED_SYS_STATE) alone, so the heights
    add no motion the test would have to model.
    """
    x = SPEED_MPS * min(max(t - T_TAKEOFF_S, 0.0), T_LAND_S - T_TAKEOFF_S)
    return x, 0.0, -H_M


def _commanded(t: float) -> tuple[float, float, float]:
    x, y, z = _vehicle(t)
    if OFFSET_FROM_S <= t < OFFSET_TO_S:
        y += OFFSET_EAST_M
    return x, y, z


def _times(t0: float, t1: float, hz: float) -> list[float]:
    return [round(t0 + k / hz, 6) for k in range(round((t1 - t0) * hz))]


def _setpoint_times() -> list[float]:
    return [t for t in _times(SP_START_S, SP_END_S, SP_HZ) if not GAP_FROM_S <= t < GAP_TO_S]


def _build(*, setpoints: bool = True, stamp_offset_s: float = 0.0, type_mask: int = 2048,
           stamped: bool = True) -> TlogBuilder:
    b = TlogBuilder()
    u0 = DEFAULT_BOOT_UNIX_S
    for t in _times(0.0, 80.0, LPN_HZ):
        x, y, z = _vehicle(t)
        vx = SPEED_MPS if T_TAKEOFF_S <= t < T_LAND_S else 0.0
        b.add(u0 + t + 0.001, mavlink.MAVLink_local_position_ned_message(round(t * 1e3), x, y, z, vx, 0.0, 0.0))
    for t in _times(0.0, 80.0, EXT_HZ):
        air = T_TAKEOFF_S <= t < T_LAND_S
        b.add(u0 + t + 0.002, mavlink.MAVLink_extended_sys_state_message(
            0, mavlink.MAV_LANDED_STATE_IN_AIR if air else mavlink.MAV_LANDED_STATE_ON_GROUND))
    if setpoints:
        for t in _setpoint_times():
            x, y, z = _commanded(t)
            vx = SPEED_MPS if T_TAKEOFF_S <= t < T_LAND_S else 0.0
            b.add(u0 + t + 0.003, mavlink.MAVLink_set_position_target_local_ned_message(
                round((t + stamp_offset_s) * 1e3) if stamped else 0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, type_mask,
                x, y, z, vx, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0), component=COMPANION)
    return b


def _planner(rows: list[dict[str, Any]]) -> str:
    return "".join(json.dumps(r) + "\n" for r in rows)


# -- independent loops ----------------------------------------------------------------------------

def _jumps_by_loop(ts: list[float]) -> list[float]:
    out = []
    for a, b in itertools.pairwise(ts):
        pa, pb = np.array(_commanded(a)), np.array(_commanded(b))
        va = np.array([SPEED_MPS if T_TAKEOFF_S <= a < T_LAND_S else 0.0, 0.0, 0.0])
        vb = np.array([SPEED_MPS if T_TAKEOFF_S <= b < T_LAND_S else 0.0, 0.0, 0.0])
        out.append(float(np.linalg.norm(pb - pa - 0.5 * (va + vb) * (b - a))))
    return out


def _tracking_by_loop(window: tuple[float, float]) -> tuple[list[float], int]:
    ts = _setpoint_times()
    errors, left_out = [], 0
    for t in _times(0.0, 80.0, LPN_HZ):
        if not (max(window[0], ts[0]) <= t <= min(window[1], ts[-1])):
            continue
        k = bisect.bisect_left(ts, t)
        lo, hi = ts[max(k - 1, 0)], ts[min(k, len(ts) - 1)]
        if hi - lo > 0.5:
            left_out += 1
            continue
        w = 0.0 if hi == lo else (t - lo) / (hi - lo)
        cmd = (1 - w) * np.array(_commanded(lo)) + w * np.array(_commanded(hi))
        errors.append(float(np.linalg.norm(cmd - np.array(_vehicle(t)))))
    return errors, left_out


# -- tests ----------------------------------------------------------------------------------------

def test_continuity_and_tracking_match_independent_loops(tmp_path: Path) -> None:
    _build().write(tmp_path / "flight.tlog")
    rec = load_record(tmp_path / "flight.tlog")
    assert rec.setpoints is not None and rec.setpoints.clock is SetpointClock.OWN_STAMPS
    jumps = setpoint_jumps(rec.setpoints)
    assert jumps is not None
    expected = _jumps_by_loop(_setpoint_times())
    np.testing.assert_allclose(jumps.jump_m, expected, atol=1e-4)  # float32 positions on the wire
    assert jumps.max_m == pytest.approx(OFFSET_EAST_M, abs=1e-4)  # the step on and off, not the gap
    big = jumps.t_s[jumps.jump_m > 0.5]
    np.testing.assert_allclose(big, [OFFSET_FROM_S, OFFSET_TO_S], atol=1e-6)

    s = compute_summary(rec)
    window = tuple(s["flight_window_s"])
    assert window == pytest.approx((T_TAKEOFF_S, T_LAND_S), abs=0.01)
    err = tracking_error(rec.setpoints, rec.local_positions, (window[0], window[1]))
    assert err is not None
    by_loop, left_out = _tracking_by_loop((window[0], window[1]))
    assert err.left_out == left_out > 20  # the 3 s gap in the stream: about 30 samples at 10 Hz
    np.testing.assert_allclose(err.error_m, by_loop, atol=1e-4)
    assert s["setpoint_jump_max_m"] == pytest.approx(max(expected), abs=1e-4)
    for key, q in (("p50", 50), ("p99", 99)):
        assert s["tracking_error_m"][key] == pytest.approx(float(np.percentile(by_loop, q)), abs=1e-4)
    assert s["tracking_error_m"]["max"] == pytest.approx(OFFSET_EAST_M, abs=1e-3)
    assert any("left out" in n for n in s["notes"])
    json.dumps(s, allow_nan=False)


def test_foreign_setpoint_stamps_are_replaced_by_the_tlog_mapping(tmp_path: Path) -> None:
    # A sender stamping its own boot clock (1000 s after the vehicle's): its stamps mean nothing here.
    _build(stamp_offset_s=1000.0).write(tmp_path / "flight.tlog")
    rec = load_record(tmp_path / "flight.tlog")
    assert rec.setpoints is not None and rec.setpoints.clock is SetpointClock.TLOG_MAPPED
    jumps = setpoint_jumps(rec.setpoints)
    assert jumps is not None and jumps.max_m == pytest.approx(OFFSET_EAST_M, abs=0.01)
    s = compute_summary(rec)
    assert s["tracking_error_m"]["max"] == pytest.approx(OFFSET_EAST_M, abs=0.05)


def test_unstamped_setpoints_are_ordered_and_timed_by_their_arrival(tmp_path: Path) -> None:
    _build(stamped=False).write(tmp_path / "flight.tlog")
    rec = load_record(tmp_path / "flight.tlog")
    assert rec.setpoints is not None and rec.setpoints.clock is SetpointClock.TLOG_MAPPED
    np.testing.assert_allclose(rec.setpoints.stamp_s, _setpoint_times(), atol=0.005)
    jumps = setpoint_jumps(rec.setpoints)
    assert jumps is not None and jumps.max_m == pytest.approx(OFFSET_EAST_M, abs=0.01)
    assert any("without time_boot_ms" in n for n in rec.notes)


def test_an_ignored_velocity_counts_as_zero(tmp_path: Path) -> None:
    ignore_v = 2048 | mavlink.POSITION_TARGET_TYPEMASK_VX_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_VY_IGNORE \
        | mavlink.POSITION_TARGET_TYPEMASK_VZ_IGNORE
    _build(type_mask=ignore_v).write(tmp_path / "flight.tlog")
    jumps = setpoint_jumps(load_record(tmp_path / "flight.tlog").setpoints)
    assert jumps is not None
    # Position-only setpoints: each step is the distance flown in one setpoint period, 5 m/s x 20 ms.
    assert float(np.median(jumps.jump_m[(jumps.t_s > 20) & (jumps.t_s < 29)])) == pytest.approx(0.1, abs=1e-3)
    # Across the gap, with no velocity to advance by, the 15 m flown is a jump.
    assert jumps.max_m == pytest.approx(SPEED_MPS * (GAP_TO_S - GAP_FROM_S + 1 / SP_HZ), abs=1e-3)


def test_replan_latency_leaves_out_the_first_plan() -> None:
    rows = [{"t_s": 3.0, "solve_ms": 5.0}, {"t_s": 1.0, "solve_ms": 900.0}, {"t_s": 2.0, "solve_ms": 7.0},
            {"t_s": 4.0, "solve_ms": 300.0}, {"t_s": 5.0, "solve_ms": 6.0}]
    st = replan_latency_ms(rows)
    assert st is not None
    assert st["max"] == 300.0
    assert st["p50"] == pytest.approx(6.5)
    assert st["p95"] == pytest.approx(float(np.percentile([5.0, 7.0, 300.0, 6.0], 95)))
    assert replan_latency_ms(rows[1:2]) is None  # the first plan alone: nothing to judge


def test_replan_latency_leaves_out_the_plan_ahead_even_when_a_replan_starts_with_it() -> None:
    # The first plan starts a lead ahead; the next replan may start at the same time (never before it).
    rows = [{"t_s": 3.0, "kind": "ahead", "solve_ms": 400.0}, {"t_s": 3.0, "kind": "replan", "solve_ms": 9.0},
            {"t_s": 4.0, "kind": "replan", "solve_ms": 8.0}]
    st = replan_latency_ms(rows[::-1])  # whatever the order of the lines
    assert st is not None and st["max"] == 9.0 and st["p50"] == pytest.approx(8.5)


def test_replan_latency_is_request_to_adoption_when_the_log_records_it() -> None:
    rows = [{"t_s": 1.0, "kind": "ahead", "solve_ms": 400.0, "latency_ms": 420.0},
            {"t_s": 2.0, "solve_ms": 9.0, "latency_ms": 30.0}, {"t_s": 3.0, "solve_ms": 8.0, "latency_ms": 12.0}]
    lat, solve = replan_latency_ms(rows), replan_solve_ms(rows)
    assert lat is not None and lat["max"] == 30.0 and lat["p50"] == pytest.approx(21.0)
    assert solve is not None and solve["max"] == 9.0 and solve["p50"] == pytest.approx(8.5)


def test_replan_pacing_sums_up_budgets_leads_and_the_clock_rate_after_the_first_plan() -> None:
    rows = [{"t_s": 1.0, "kind": "ahead", "solve_ms": 400.0, "budget_ms": 150.0, "lead_s": 3.0, "clock_rate": 10.0},
            *({"t_s": 2.0 + k, "solve_ms": 9.0, "budget_ms": b, "lead_s": lead, "clock_rate": 9.5}
              for k, (b, lead) in enumerate(((50.0, 0.75), (40.0, 1.5), (50.0, 0.9))))]
    pacing = replan_pacing(rows)
    assert pacing == {"budget_ms": {"min": 40.0, "p50": 50.0, "max": 50.0},
                      "lead_s": {"min": 0.75, "p50": 0.9, "max": 1.5},
                      "clock_rate": {"min": 9.5, "p50": 9.5, "max": 9.5}}
    assert replan_pacing([{"t_s": 1.0, "solve_ms": 5.0}, {"t_s": 2.0, "solve_ms": 6.0}]) is None  # older logs


def _replans() -> list[dict[str, Any]]:
    return [{"t_s": t, "solve_ms": 5.0, "status": st, "feasible": st == "converged"}
            for t, st in ((10.0, "converged"), (11.0, "converged"), (12.0, "infeasible"), (13.0, "converged"),
                          (14.0, "failed"), (15.0, "converged"))]


def test_handovers_are_the_adopted_replans(tmp_path: Path) -> None:
    b = _build()
    # The companion's event: the replan starting at 13.0 came back at 13.6, 0.6 s late, and was discarded.
    text = b"uavdc replan: late by 0.60 s; discarded (lead now 1"
    b.add(DEFAULT_BOOT_UNIX_S + 13.6, mavlink.MAVLink_statustext_message(6, text), component=COMPANION)
    b.write(tmp_path / "flight.tlog")
    (tmp_path / "planner.jsonl").write_text(_planner(_replans()))
    rec = load_record(tmp_path)
    np.testing.assert_allclose(handover_times_s(rec), [10.0, 11.0, 15.0])
    # The companion's summary events say the same, and win over the tlog's truncated texts.
    (tmp_path / "summary.json").write_text(json.dumps(
        {"events": [{"t_s": 11.7, "kind": "replan", "text": "late by 0.70 s; discarded (lead now 1.5 s)"}]}))
    np.testing.assert_allclose(handover_times_s(load_record(tmp_path)), [10.0, 13.0, 15.0])
    # A planner log that says what was adopted is taken at its word.
    rows = [{**r, "adopted": r["t_s"] in (10.0, 15.0)} for r in _replans()]
    (tmp_path / "planner.jsonl").write_text(_planner(rows))
    np.testing.assert_allclose(handover_times_s(load_record(tmp_path)), [10.0, 15.0])


def test_a_foreign_tlog_without_planner_log_says_n_a(tmp_path: Path) -> None:
    _build(setpoints=False).write(tmp_path / "capture.tlog")
    rec = load_record(tmp_path / "capture.tlog")
    s = compute_summary(rec)
    assert s["setpoint_jump_max_m"] is None and s["tracking_error_m"] is None and s["replan_latency_ms"] is None
    assert len(handover_times_s(rec)) == 0
    rows = {c.name.split(" (")[0]: c for c in checks(s)}
    for name in ("setpoint continuity", "tracking error", "replan latency after the first plan"):
        assert rows[name].status == UNKNOWN, rows[name]
    assert rows["replan latency after the first plan"].value == "no planner log"


@pytest.mark.parametrize(("summary", "expected"), [
    ({"setpoint_jump_max_m": 0.3, "tracking_error_m": {"p50": 0.1, "p99": 2.0, "max": 5.0},
      "replan_latency_ms": {"p50": 10.0, "p95": 50.0, "max": 250.0}}, (PASS, PASS, PASS)),
    ({"setpoint_jump_max_m": 0.31, "tracking_error_m": {"p50": 0.1, "p99": 1.0, "max": 5.1},
      "replan_latency_ms": {"p50": 10.1, "p95": 20.0, "max": 30.0}}, (FAIL, FAIL, FAIL)),
    ({"setpoint_jump_max_m": 0.1, "tracking_error_m": {"p50": 0.1, "p99": 2.5, "max": 3.0},
      "replan_latency_ms": {"p50": 1.0, "p95": 2.0, "max": 251.0}}, (PASS, FAIL, FAIL)),
])
def test_limits_pass_and_fail(summary: dict[str, Any], expected: tuple[str, str, str]) -> None:
    rows = {c.name.split(" (")[0]: c.status for c in checks(summary)}
    got = (rows["setpoint continuity"], rows["tracking error"], rows["replan latency after the first plan"])
    assert got == expected
    assert not math.isnan(summary["setpoint_jump_max_m"])
