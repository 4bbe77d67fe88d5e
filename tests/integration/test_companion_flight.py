"""Closed-loop flights: the companion against the SITL over real UDP, with failsafes.

Flights run sped up (the SITL and the companion share the factor) so the suite fits CI;
`test_simulate_cli_*` go through the real `companion simulate` command and its record.
"""

from __future__ import annotations

import asyncio
import json
import math
import os
import signal
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from companion.motion import jammers_xy
from companion.runtime.app import Companion
from companion.runtime.autopilot import sleep_until
from companion.runtime.config import RuntimeConfig
from companion.runtime.outcome import FlightOutcome
from companion.runtime.phases import Phase
from companion.runtime.planner_worker import WorkerFault
from sitl.server import Sitl
from uavdc.mission import Mission, load_mission, parse_mission

ROOT = Path(__file__).resolve().parents[2]
MISSIONS = ROOT / "missions"
SPEEDUP = 5.0


def _simulate(mission: Path, out: Path, *args: str, speedup: float = SPEEDUP, timeout: float = 600) -> dict[str, Any]:
    proc = subprocess.run(
        [sys.executable, "-m", "companion", "simulate", str(mission), "--out", str(out), "--speedup", str(speedup),
         "--quiet", "--no-report", *args],
        capture_output=True, text=True, timeout=timeout,
    )
    assert "Traceback" not in proc.stderr, proc.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    summary["_returncode"] = proc.returncode
    summary["_stdout"] = proc.stdout
    return summary


def _landed_xy(out: Path, mission: Mission) -> np.ndarray:
    """Where the vehicle was at the end of the tlog, in the mission frame (independent of the summary)."""
    from companion.review.tlog_reader import read_tlog
    from uavdc.frames import Geodetic, LocalFrame

    gp = read_tlog(out / "flight.tlog", ["GLOBAL_POSITION_INT"]).get("GLOBAL_POSITION_INT")
    assert gp is not None
    home = LocalFrame(Geodetic(mission.home.lat_deg, mission.home.lon_deg, mission.home.alt_m))
    last = gp[-1]
    p = home.mission_from_geodetic(Geodetic(last["lat"] * 1e-7, last["lon"] * 1e-7, last["alt"] * 1e-3))
    return np.asarray(p[:2])


def _assert_mission_done(summary: dict[str, Any], out: Path, mission: Mission) -> None:
    assert summary["_returncode"] == 0, summary["_stdout"]
    assert summary["completed"] is True
    for s in summary["sensors"]:
        assert s["bits_collected"] >= s["bits_required"], s
    assert summary["min_clearance_m"] is None or summary["min_clearance_m"] >= 0.0
    assert float(np.linalg.norm(_landed_xy(out, mission) - np.asarray(mission.goal[:2]))) <= 3.0


def test_simulate_cli_paper_dynamic_px4(tmp_path: Path) -> None:
    path = MISSIONS / "paper-dynamic-jamming.json"
    summary = _simulate(path, tmp_path)
    _assert_mission_done(summary, tmp_path, load_mission(path))
    assert summary["replans"] >= 10
    # Jamming shaped the plan: the record holds corridors cut by the two jammers.
    lines = [json.loads(x) for x in (tmp_path / "planner.jsonl").read_text().splitlines()]
    assert any(c.get("polygon") for ln in lines for c in ln["corridors"])
    # Jammer tracking from the SITL's realistic payload (faded, biased power, reflections): the final
    # error varies with the seed (bench.sensing: median 21 m, p95 108 m over 20 seeds, open loop), so
    # the guard is that the tracker knows its error: the truth lies within the 99.9 % ellipse of the
    # covariance the planner was given (NEES <= 13.8, 2 dof) at >= 90 % of the replans.
    errors = summary["jammer_error_m"]
    assert set(errors) == {"j1", "j2"} and all(math.isfinite(e) for e in errors.values()), errors
    mission = load_mission(path)
    nees = []
    for ln in lines:
        truth = jammers_xy(mission, float(ln["t_s"]))
        for est in ln.get("jammers") or []:
            e = np.asarray(est["position"]) - truth[[j.id for j in mission.jammers].index(est["id"])]
            nees.append(float(e @ np.linalg.solve(np.asarray(est["cov"]), e)))
    assert len(nees) >= 20
    assert np.mean(np.asarray(nees) <= 13.8) >= 0.9, sorted(nees)[-10:]


def test_simulate_cli_paper_dynamic_ardupilot(tmp_path: Path) -> None:
    path = MISSIONS / "paper-dynamic-jamming.json"
    summary = _simulate(path, tmp_path, "--autopilot", "ardupilot")
    _assert_mission_done(summary, tmp_path, load_mission(path))


def test_simulate_cli_multi_sensor(tmp_path: Path) -> None:
    path = MISSIONS / "multi-sensor.json"
    summary = _simulate(path, tmp_path)
    _assert_mission_done(summary, tmp_path, load_mission(path))


def test_simulate_bad_mission_is_exit_2(tmp_path: Path) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "companion", "simulate", str(ROOT / "tests/data/invalid/02-negative-sensor-power.json"),
         "--out", str(tmp_path)], capture_output=True, text=True, timeout=60,
    )
    assert proc.returncode == 2 and "tx_power_mw" in proc.stderr and "Traceback" not in proc.stderr


# ---------------------------------------------------------------------------- failsafes, in-process


async def _fly(mission: Mission, tmp_path: Path, inject: Any = None, *, autopilot: str = "px4",
               timeout_s: float = 300.0, **cfg: Any) -> tuple[FlightOutcome, Companion, Sitl]:
    async with Sitl(mission, listen=("127.0.0.1", 0), speedup=SPEEDUP, autopilot=autopilot, seed=3) as sitl:
        config = RuntimeConfig(connect=(f"udpout:127.0.0.1:{sitl.port}",), out_dir=tmp_path, time_scale=SPEEDUP,
                               **cfg)
        async with Companion(mission, config) as companion:
            task = asyncio.create_task(companion.fly())
            if inject is not None:
                await inject(sitl, companion, task)
            outcome = await asyncio.wait_for(task, timeout_s)
            return outcome, companion, sitl


async def _wait_phase(companion: Companion, phases: set[Phase], timeout_s: float = 120.0) -> None:
    reached = asyncio.Event()
    companion.events.subscribe(lambda ev: reached.set() if companion.events.phase in phases else None)
    if companion.events.phase not in phases:
        await asyncio.wait_for(reached.wait(), timeout_s)


def _kinds(companion: Companion) -> list[str]:
    return [f"{e.kind}: {e.text}" for e in companion.events.history]


async def test_uplink_dropped_3s_vehicle_holds_companion_reengages_and_completes(tmp_path: Path) -> None:
    mission = load_mission(MISSIONS / "paper-no-jamming.json")

    async def inject(sitl: Sitl, companion: Companion, task: Any) -> None:
        await _wait_phase(companion, {Phase.TRANSIT, Phase.COLLECT})
        await sitl.sleep(8.0)
        sitl.faults.drop_up_for(3.0)
        await sitl.wait_for(lambda t: t.mode != "OFFBOARD", 5.0)  # PX4 leaves OFFBOARD after COM_OF_LOSS_T

    outcome, companion, _ = await _fly(mission, tmp_path, inject)
    events = _kinds(companion)
    assert any("fell back" in e for e in events), events
    assert any("back in control" in e for e in events), events
    assert outcome.completed, (outcome.reason, events[-10:])


async def _wait_climbing(sitl: Sitl, companion: Companion, above_m: float) -> None:
    await _wait_phase(companion, {Phase.TAKEOFF})
    await sitl.wait_for(lambda t: t.armed and t.position_xyh[2] > above_m, 60.0)


async def test_offboard_lost_mid_climb_climbs_on_and_completes(tmp_path: Path) -> None:
    """Regression: re-engaging during the take-off held the vehicle below h_min (the guard refused the hold)
    and the take-off timed out into ABORT."""
    mission = load_mission(MISSIONS / "paper-no-jamming.json")

    async def inject(sitl: Sitl, companion: Companion, task: Any) -> None:
        await _wait_climbing(sitl, companion, 4.0)
        sitl.faults.drop_up_for(2.5)
        await sitl.wait_for(lambda t: t.mode != "OFFBOARD", 5.0)

    outcome, companion, _ = await _fly(mission, tmp_path, inject)
    events = _kinds(companion)
    assert any("fell back" in e for e in events), events
    assert not any("below h_min" in e for e in events), events
    assert outcome.completed, (outcome.reason, events[-10:])


async def test_telemetry_lost_mid_climb_holds_then_climbs_on_and_completes(tmp_path: Path) -> None:
    """Regression: a telemetry loss during the take-off ended in HOLD with nothing to resume."""
    mission = load_mission(MISSIONS / "paper-no-jamming.json")

    async def inject(sitl: Sitl, companion: Companion, task: Any) -> None:
        await _wait_climbing(sitl, companion, 4.0)
        # Longer than telemetry_timeout_s (1.5 s) and kept up until the companion has seen the loss: a 3 s
        # block left its watchdog 0.3 s of wall time at speedup 5, too little on a loaded machine. Never as
        # long as rtl_after_s (10 s): the loss must end in the climb resumed, not in an RTL.
        until = sitl.t_s + 7.0
        sitl.block_telemetry(3.0)
        while companion.events.phase is not Phase.HOLD and sitl.t_s < until:
            sitl.block_telemetry(1.0)  # extends the block (it never shortens it)
            await sitl.sleep(0.2)

    outcome, companion, _ = await _fly(mission, tmp_path, inject)
    events = _kinds(companion)
    assert any("TAKEOFF -> HOLD" in e for e in events), events
    assert any("HOLD -> TAKEOFF" in e for e in events), events
    assert outcome.completed, (outcome.reason, events[-10:])


def _feasible_replans_after(out: Path, t_s: float) -> int:
    """Replans in the planner log that started after ``t_s`` (vehicle s) and found a plan."""
    lines = [json.loads(x) for x in (out / "planner.jsonl").read_text().splitlines()]
    return sum(1 for ln in lines if ln["t_s"] > t_s and ln["feasible"])


async def _kill_planner_mid_flight(companion: Companion, sig: signal.Signals) -> int:
    """Once a few replans were flown, send ``sig`` to the planner worker; its pid."""
    await _wait_phase(companion, {Phase.TRANSIT, Phase.COLLECT})
    await sleep_until(lambda: companion.replans >= 3, 60.0, what="three replans")
    worker = companion.planner_worker
    assert worker is not None and worker.pid is not None
    pid = worker.pid
    os.kill(pid, sig)
    return pid


@pytest.mark.parametrize(("sig", "fault", "said"), [
    (signal.SIGKILL, WorkerFault.DIED, "killed by SIGKILL"),
    (signal.SIGSTOP, WorkerFault.HUNG, "stopped and silent"),  # hung: killed after SILENT_AFTER_S
])
async def test_a_planner_worker_that_dies_or_hangs_mid_flight_is_replaced_and_the_flight_completes(
        tmp_path: Path, sig: signal.Signals, fault: WorkerFault, said: str) -> None:
    mission = load_mission(MISSIONS / "paper-no-jamming.json")
    victim: list[int] = []

    async def inject(sitl: Sitl, companion: Companion, task: Any) -> None:
        victim.append(await _kill_planner_mid_flight(companion, sig))

    outcome, companion, _ = await _fly(mission, tmp_path, inject)
    events = _kinds(companion)
    assert outcome.completed, (outcome.reason, events[-10:])
    worker = companion.planner_worker
    assert worker is not None
    restart = worker.restarts[0]
    assert restart.pid == victim[0] and restart.fault is fault and said in restart.detail, worker.restarts
    gone = next(e for e in companion.events.history if e.kind == "planner" and f"pid {victim[0]}:" in e.text)
    assert said in gone.text and "flying the last trajectory meanwhile" in gone.text
    assert any(e.kind == "planner" and "cold one" in e.text for e in companion.events.history)
    # The record: the new worker planned (the flight may have flown its last trajectory nearly to the end).
    assert _feasible_replans_after(tmp_path, gone.t_s) >= 1


async def test_an_error_in_flight_returns_to_launch_instead_of_leaving_the_vehicle_uncommanded(
        tmp_path: Path) -> None:
    """Regression (fault soak): an error while airborne entered ABORT and the companion exited with the vehicle
    hovering in OFFBOARD. Here the mission time limit runs out mid-flight."""
    mission = load_mission(MISSIONS / "paper-no-jamming.json")
    outcome, companion, sitl = await _fly(mission, tmp_path, mission_timeout_s=15.0, goal_grace_s=5.0)
    events = _kinds(companion)
    assert not outcome.completed and "not finished" in outcome.reason
    assert any("-> RTL" in e for e in events) and outcome.phase == Phase.DONE, events[-8:]
    t = sitl.truth
    assert not t.armed
    assert math.hypot(t.position_xyh[0] - mission.start[0], t.position_xyh[1] - mission.start[1]) < 5.0


async def test_out_of_time_the_missing_sensors_are_given_up_and_the_vehicle_lands_at_the_goal(
        tmp_path: Path) -> None:
    """The mission time limit gives up the SNs still missing data and flies the planned way to the goal (a
    straight-line RTL could cross a tower); the shortfall is reported, and the flight is not a success: the
    time limit is no radio reason for the missing data."""
    mission = load_mission(MISSIONS / "paper-data-1m.json")  # 1 Mbit: far from done after 12 s
    outcome, companion, sitl = await _fly(mission, tmp_path, mission_timeout_s=12.0)
    events = _kinds(companion)
    assert any("giving up on sn1: mission time limit" in e for e in events), "\n".join(events)
    assert not any("-> RTL" in e for e in events), (outcome.reason, events[-8:])
    assert not outcome.completed and "short of data" in outcome.reason, outcome.reason
    assert math.dist(sitl.truth.position_xyh[:2], mission.goal[:2]) < 5.0  # landed at the goal, not at home
    (sn,) = outcome.sensors
    assert sn["bits_collected"] < sn["bits_required"] and not sn["servable"] and "time limit" in sn["reason"]


async def test_telemetry_lost_holds_then_rtl(tmp_path: Path) -> None:
    mission = load_mission(MISSIONS / "paper-no-jamming.json")
    phases: list[Phase] = []

    async def inject(sitl: Sitl, companion: Companion, task: Any) -> None:
        companion.events.subscribe(lambda ev: phases.append(ev.phase))
        await _wait_phase(companion, {Phase.TRANSIT, Phase.COLLECT})
        await sitl.sleep(5.0)
        sitl.block_telemetry(20.0)  # longer than rtl_after_s (10 s)
        await _wait_phase(companion, {Phase.RTL}, timeout_s=60)
        held = sitl.truth.position_xyh
        assert held[2] > 5.0  # still flying while the companion decided

    outcome, companion, sitl = await _fly(mission, tmp_path, inject, timeout_s=400)
    events = _kinds(companion)
    hold_i = next(i for i, e in enumerate(events) if "-> HOLD" in e)
    rtl_i = next(i for i, e in enumerate(events) if "-> RTL" in e)
    assert hold_i < rtl_i
    assert not outcome.completed and outcome.phase in (Phase.DONE, Phase.RTL)
    # The SITL obeyed the blind RTL: it went home and landed near the start.
    t = sitl.truth
    assert not t.armed
    assert math.hypot(t.position_xyh[0] - mission.start[0], t.position_xyh[1] - mission.start[1]) < 5.0


async def test_third_party_mode_switch_stops_commanding(tmp_path: Path) -> None:
    mission = load_mission(MISSIONS / "paper-no-jamming.json")
    counts: dict[str, int] = {}

    async def inject(sitl: Sitl, companion: Companion, task: Any) -> None:
        await _wait_phase(companion, {Phase.TRANSIT, Phase.COLLECT})
        await sitl.sleep(5.0)
        sitl.set_mode_external("POSCTL")
        await _wait_phase(companion, {Phase.ABORT}, timeout_s=30)
        assert companion.streamer is not None
        counts["at_abort"] = companion.streamer.sent
        await sitl.sleep(5.0)
        counts["later"] = companion.streamer.sent
        task.cancel()

    with pytest.raises(asyncio.CancelledError):
        await _fly(mission, tmp_path, inject)
    assert counts["later"] - counts["at_abort"] <= 2  # at most a tick in flight when it stopped


async def test_jammer_parked_on_sensor_is_unservable_and_mission_goes_to_goal(tmp_path: Path) -> None:
    raw = json.loads((MISSIONS / "paper-static-jamming.json").read_text())
    sn = raw["sensors"][0]["position"]
    raw["jammers"][0]["prior"] = sn[:2]
    raw["sim"]["jammer_motion"]["j1"] = {"type": "static", "position": sn[:2]}
    mission = parse_mission(raw)
    outcome, _, sitl = await _fly(mission, tmp_path)
    assert outcome.completed, outcome.reason
    s = outcome.sensors[0]
    assert s["servable"] is False and s["reason"] and "jammer" in s["reason"]
    t = sitl.truth
    assert math.hypot(t.position_xyh[0] - mission.goal[0], t.position_xyh[1] - mission.goal[1]) < 3.0


async def test_a_gently_limited_vehicle_takes_off_on_setpoints_and_completes(tmp_path: Path) -> None:
    """Regression: with a_max below 2 m/s² the guard refused every setpoint of the PX4 take-off climb
    (the trapezoid's spline asked for twice its acceleration), and the flight timed out on the ground."""
    raw = json.loads((MISSIONS / "paper-no-jamming.json").read_text())
    raw["vehicle"]["a_max_mps2"] = 1.0
    mission = parse_mission(raw)
    outcome, companion, _ = await _fly(mission, tmp_path)
    assert outcome.completed, outcome.reason
    assert not [e.text for e in companion.events.history if e.kind == "guard"]


def test_run_with_two_links_autopilot_and_payloads_only(tmp_path: Path) -> None:
    """`companion run` against an autopilot-only SITL plus a payloads-only SITL, as with PX4 SITL + our payloads."""
    from companion.runtime.simulate import free_udp_port

    path = MISSIONS / "paper-no-jamming.json"
    ap_port, pl_port = free_udp_port(), free_udp_port()
    py = sys.executable
    ap = subprocess.Popen([py, "-m", "sitl", "--mission", str(path), "--listen", f"udp:127.0.0.1:{ap_port}",
                           "--speedup", str(SPEEDUP), "--no-payloads"], stderr=subprocess.PIPE, text=True)
    pl = subprocess.Popen([py, "-m", "sitl", "--mission", str(path), "--payloads-only",
                           "--vehicle", f"udpout:127.0.0.1:{ap_port}", "--listen", f"udp:127.0.0.1:{pl_port}"],
                          stderr=subprocess.PIPE, text=True)
    try:
        proc = subprocess.run(
            [py, "-m", "companion", "run", "--connect", f"udpout:127.0.0.1:{ap_port}",
             "--connect", f"udpout:127.0.0.1:{pl_port}", "--mission", str(path), "--out", str(tmp_path),
             "--time-scale", str(SPEEDUP), "--quiet"],
            capture_output=True, text=True, timeout=400,
        )
    finally:
        for p in (ap, pl):
            p.terminate()
            p.wait(timeout=10)
    assert proc.returncode == 0, proc.stdout + proc.stderr[-2000:]
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["completed"] is True
    s = summary["sensors"][0]
    assert s["bits_collected"] >= s["bits_required"]
    # The data came over the second link: SENSOR_LINK in the tlog is from the payloads instance only.
    from companion.review.tlog_reader import read_tlog

    links = read_tlog(tmp_path / "flight.tlog", ["SENSOR_LINK"]).get("SENSOR_LINK")
    assert links is not None and len(links) > 50
