"""The companion flies within the autopilot's own limits, set over MAVLink before it connects.

Judged from the record alone: the horizontal speed of LOCAL_POSITION_NED in the tlog. PX4's
position controller clamps to MPC_XY_VEL_MAX and ArduPilot's GUIDED flies the companion's velocity
feed-forward at whatever WPNAV_SPEED says for its correction, so a plan at the mission's 25 m/s
would not be flown as planned: the companion must read the limits and plan within them.
"""

from __future__ import annotations

import asyncio
import math
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil

from companion.link.connection import MavConnection
from companion.review.metrics import tracking_error
from companion.review.record import load_record
from companion.runtime.app import Companion
from companion.runtime.config import RuntimeConfig
from sitl.server import Sitl
from uavdc.dialect import uavdc as mavlink
from uavdc.mission import Sim, load_mission

MISSIONS = Path(__file__).resolve().parents[2] / "missions"
SPEEDUP = 5.0


async def _set_param(port: int, name: str, value: float) -> float:
    """PARAM_SET over MAVLink as a ground station does; returns the value the autopilot echoes."""
    async with MavConnection([f"udpout:127.0.0.1:{port}"], system_id=255) as gcs:
        await gcs.wait_heartbeat(10.0, system=1)
        for _ in range(5):
            await gcs.send(gcs.mav.param_set_encode(1, 1, name.encode(), value, mavlink.MAV_PARAM_TYPE_REAL32))
            try:
                while True:
                    msg = await gcs.next("PARAM_VALUE", system=1, component=1, timeout_s=1.0)
                    got = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode()
                    if got.split("\x00")[0] == name:
                        return float(msg.param_value)
            except Exception:  # no echo within the second: send again
                continue
    raise AssertionError(f"{name} was not acknowledged")


def _speeds_mps(tlog: Path) -> np.ndarray:
    m = mavutil.mavlink_connection(str(tlog), robust_parsing=True)
    v = []
    while (msg := m.recv_match(type="LOCAL_POSITION_NED", blocking=False)) is not None:
        if msg.get_srcComponent() == 1:
            v.append(math.hypot(msg.vx, msg.vy))
    return np.array(v)


@pytest.mark.parametrize(("autopilot", "param", "value", "planned"), [("px4", "MPC_XY_VEL_MAX", 8.0, 6.4),
                                                                       ("ardupilot", "WPNAV_SPEED", 800.0, 7.2)])
async def test_a_lowered_autopilot_speed_limit_is_flown_within(tmp_path: Path, autopilot: str, param: str,
                                                               value: float, planned: float) -> None:
    mission = load_mission(MISSIONS / "paper-no-jamming.json")  # plans at 25 m/s
    async with Sitl(mission, listen=("127.0.0.1", 0), speedup=SPEEDUP, autopilot=autopilot, seed=5) as sitl:
        assert await _set_param(sitl.port, param, value) == pytest.approx(value)
        config = RuntimeConfig(connect=(f"udpout:127.0.0.1:{sitl.port}",), out_dir=tmp_path, time_scale=SPEEDUP)
        async with Companion(mission, config) as companion:
            outcome = await asyncio.wait_for(companion.fly(), 400.0)
            envelope = companion.envelope
    assert outcome.completed, outcome.reason
    assert envelope is not None and envelope.v_xy_mps == pytest.approx(planned)
    assert any(e.kind == "limits" and param in e.text for e in outcome.events)
    speeds = _speeds_mps(tmp_path / "flight.tlog")
    assert float(np.max(speeds)) > 0.8 * planned  # it did fly the mission at about its planned speed
    assert float(np.percentile(speeds, 99)) <= 8.5


async def test_an_absurd_autopilot_limit_is_refused_before_take_off(tmp_path: Path) -> None:
    mission = load_mission(MISSIONS / "paper-no-jamming.json")
    async with Sitl(mission, listen=("127.0.0.1", 0), speedup=SPEEDUP, autopilot="px4", seed=5) as sitl:
        await _set_param(sitl.port, "MPC_XY_VEL_MAX", -3.0)
        config = RuntimeConfig(connect=(f"udpout:127.0.0.1:{sitl.port}",), out_dir=tmp_path, time_scale=SPEEDUP)
        async with Companion(mission, config) as companion:
            outcome = await asyncio.wait_for(companion.fly(), 120.0)
        assert not sitl.truth.armed
    assert not outcome.completed
    assert "MPC_XY_VEL_MAX" in outcome.reason and "refusing" in outcome.reason


async def test_a_silent_payload_is_an_error_before_take_off(tmp_path: Path) -> None:
    """Regression: a flight whose payload link was silent collected nothing and still said 'completed'."""
    mission = load_mission(MISSIONS / "paper-dynamic-jamming.json")
    async with Sitl(mission, listen=("127.0.0.1", 0), speedup=SPEEDUP, autopilot="ardupilot", seed=5,
                    payloads=False) as sitl:
        config = RuntimeConfig(connect=(f"udpout:127.0.0.1:{sitl.port}",), out_dir=tmp_path, time_scale=SPEEDUP,
                               payload_timeout_s=3.0)
        async with Companion(mission, config) as companion:
            outcome = await asyncio.wait_for(companion.fly(), 120.0)
        assert not sitl.truth.armed
    assert not outcome.completed
    assert "no SENSOR_LINK" in outcome.reason


async def _run_check(port: int, mission: Path) -> tuple[int, str, str]:
    import sys

    proc = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "companion", "run", "--check", "--connect", f"udpout:127.0.0.1:{port}",
        "--mission", str(mission), "--time-scale", str(SPEEDUP),
        stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE)
    out, err = await asyncio.wait_for(proc.communicate(), 120.0)
    assert proc.returncode is not None
    return proc.returncode, out.decode(), err.decode()


async def test_run_check_reads_the_limits_and_plans_within_them_without_arming() -> None:
    path = MISSIONS / "paper-no-jamming.json"
    mission = load_mission(path)
    async with Sitl(mission, listen=("127.0.0.1", 0), speedup=SPEEDUP, autopilot="px4", seed=5) as sitl:
        await _set_param(sitl.port, "MPC_XY_VEL_MAX", 8.0)
        code, out, err = await _run_check(sitl.port, path)
        assert not sitl.truth.armed
        await _set_param(sitl.port, "MPC_XY_VEL_MAX", 0.0)
        bad_code, _, bad_err = await _run_check(sitl.port, path)
    assert code == 0, err
    assert "MPC_XY_VEL_MAX = 8 m/s" in out and "verdict: this vehicle can fly paper-no-jamming" in out
    assert bad_code == 2 and "MPC_XY_VEL_MAX" in bad_err and "Traceback" not in bad_err


async def test_a_vehicle_slower_than_its_limits_is_planned_within_what_it_flies(tmp_path: Path) -> None:
    """A 6 m/s headwind on PX4's defaults: 9.6 m/s is planned (80 % of MPC_XY_VEL_MAX), but the airframe tops
    out at 14.2 m/s of air speed at MPC_TILTMAX_AIR's 45°, about 8 m/s over the ground upwind. The companion
    must notice the growing lag, lower the envelope to what the vehicle flew, and the lag must stop growing."""
    base = load_mission(MISSIONS / "paper-data-0.json")
    # 600 m due north, straight into the wind, nothing in the way and no data to slow the plan down.
    mission = base.model_copy(update={
        "goal": (600.0, 0.0, base.goal[2]), "obstacles": [],
        "sim": (base.sim or Sim()).model_copy(update={"wind_mps": (-6.0, 0.0, 0.0)})})
    async with Sitl(mission, listen=("127.0.0.1", 0), speedup=SPEEDUP, autopilot="px4", seed=5) as sitl:
        config = RuntimeConfig(connect=(f"udpout:127.0.0.1:{sitl.port}",), out_dir=tmp_path, time_scale=SPEEDUP)
        async with Companion(mission, config) as companion:
            outcome = await asyncio.wait_for(companion.fly(), 400.0)
            envelope = companion.envelope
    assert outcome.completed, outcome.reason
    lowered = [e for e in outcome.events if e.kind == "limits" and "flies at most" in e.text]
    assert len(lowered) >= 1, [e.text for e in outcome.events if e.kind == "limits"]
    assert envelope is not None and envelope.v_xy_mps < 8.5
    assert any(n.source.startswith("demonstrated") for n in envelope.notes)
    # From the record: after the first lowering (and the plan it asks for), the vehicle keeps up again.
    record = load_record(tmp_path)
    track = tracking_error(record.setpoints, record.local_positions, (lowered[0].t_s + 5.0, math.inf))
    assert track is not None and len(track.error_m) > 50
    assert float(np.percentile(track.error_m, 99)) <= 2.5, float(np.percentile(track.error_m, 99))
