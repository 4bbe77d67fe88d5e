"""MAVSDK (4.x native binding) as an independent client: its own flows, unchanged, against the SITL.

* the offboard position flow: one ``set_position_ned``, then ``start()`` at once (PX4 needs only a
  setpoint newer than COM_OF_LOSS_T, not a pre-stream);
* action: arm, take-off (PX4 via MIS_TAKEOFF_ALT, which ``set_takeoff_altitude`` writes with the
  param plugin; ArduPilot via GUIDED + NAV_TAKEOFF), land;
* the telemetry subscriptions a ground station uses;
* the param plugin reading and setting float and int parameters of both firmwares (PX4 byte-wise,
  ArduPilot cast), and a vehicle that obeys what it set.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any

import pytest
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync, PositionNedYaw
from mavsdk.asyncio.plugins.param import ParamAsync, ParamError
from mavsdk.asyncio.plugins.telemetry import FlightMode, LandedState, TelemetryAsync

from sitl.server import Sitl

pytestmark = pytest.mark.timeout(180)

SPEEDUP = 5.0
# MAVSDK resends offboard setpoints at 20 Hz of wall time. At 5x that is 4 Hz simulated, and a 0.2 s stall of a busy
# test machine is already COM_OF_LOSS_T (1 s) without a setpoint: PX4's offboard-loss failsafe, as the firmware would
# do it, but not MAVSDK's flow under test. At 2x a stall may last 0.5 s.
OFFBOARD_SPEEDUP = 2.0


@asynccontextmanager
async def _system(sitl: Sitl) -> AsyncIterator[Any]:
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as mavsdk:
        await mavsdk.add_any_connection(f"udpout://127.0.0.1:{sitl.port}")
        system = await mavsdk.first_autopilot(timeout_s=10.0)
        assert system is not None
        yield system


async def _first(stream: Any, pred: Any, timeout_s: float) -> Any:
    async def go() -> Any:
        async for x in stream:
            if pred(x):
                return x
        raise AssertionError("stream ended")

    return await asyncio.wait_for(go(), timeout_s)


async def test_mavsdk_offboard_position_flow_and_action_takeoff_land_px4(start_sitl) -> None:  # type: ignore[no-untyped-def]
    sitl: Sitl = await start_sitl(speedup=OFFBOARD_SPEEDUP)
    async with _system(sitl) as system:
        telemetry, action, offboard = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)
        await _first(telemetry.subscribe_health(), lambda h: h.is_global_position_ok and h.is_local_position_ok
                     and h.is_home_position_ok and h.is_armable, 20.0)
        await action.set_takeoff_altitude(20.0)  # writes MIS_TAKEOFF_ALT
        assert sitl.core.params.get("MIS_TAKEOFF_ALT") == 20.0
        await action.arm()
        await _first(telemetry.subscribe_armed(), lambda a: a is True, 10.0)
        await action.takeoff()
        tr = await sitl.wait_for(lambda t: t.mode == "HOLD" and t.in_air, 60.0)
        assert abs(-tr.position_ned[2] - 20.0) < 0.6

        # MAVSDK's offboard flow exactly: one setpoint, then start() at once.
        await offboard.set_position_ned(PositionNedYaw(0.0, 0.0, -20.0, 0.0))
        await offboard.start()
        assert sitl.truth.mode == "OFFBOARD"
        await _first(telemetry.subscribe_flight_mode(), lambda m: m == FlightMode.OFFBOARD, 5.0)
        await offboard.set_position_ned(PositionNedYaw(30.0, 40.0, -20.0, 0.0))
        await sitl.wait_for(lambda t: math.dist(t.position_ned, (30.0, 40.0, -20.0)) < 0.3
                            and math.hypot(*t.velocity_ned) < 0.2, 40.0)
        for _ in range(20):  # and holds it
            await sitl.sleep(0.25)
            assert math.dist(sitl.truth.position_ned, (30.0, 40.0, -20.0)) < 0.5
        pos = await telemetry.position_velocity_ned()
        assert math.hypot(pos.position.north_m - 30.0, pos.position.east_m - 40.0) < 1.0

        await offboard.stop()
        assert sitl.truth.mode == "HOLD"
        await _first(telemetry.subscribe_flight_mode(), lambda m: m == FlightMode.HOLD, 5.0)
        await action.land()
        tr = await sitl.wait_for(lambda t: not t.armed, 90.0)
        assert tr.position_ned[2] == pytest.approx(0.0, abs=0.05)
        await _first(telemetry.subscribe_armed(), lambda a: a is False, 10.0)


async def test_mavsdk_telemetry_subscriptions_of_a_ground_station(start_sitl) -> None:  # type: ignore[no-untyped-def]
    sitl: Sitl = await start_sitl(speedup=SPEEDUP)
    async with _system(sitl) as system:
        t = TelemetryAsync(system)
        home = sitl.core.spawn
        pos = await _first(t.subscribe_position(), lambda p: True, 10.0)
        assert pos.latitude_deg == pytest.approx(home.lat_deg, abs=1e-6)
        assert pos.absolute_altitude_m == pytest.approx(home.alt_m, abs=0.1)
        pv = await _first(t.subscribe_position_velocity_ned(), lambda p: True, 10.0)
        assert abs(pv.position.north_m) < 0.01
        h = await _first(t.subscribe_home(), lambda p: True, 10.0)
        assert h.latitude_deg == pytest.approx(home.lat_deg, abs=1e-6)
        assert await _first(t.subscribe_in_air(), lambda x: True, 10.0) is False
        assert await _first(t.subscribe_landed_state(), lambda x: True, 10.0) == LandedState.ON_GROUND
        assert await _first(t.subscribe_armed(), lambda x: True, 10.0) is False
        assert await _first(t.subscribe_flight_mode(), lambda x: True, 10.0) == FlightMode.HOLD
        batt = await _first(t.subscribe_battery(), lambda x: True, 15.0)
        assert 0.0 < batt.remaining_percent <= 100.0
        att = await _first(t.subscribe_attitude_euler(), lambda x: True, 10.0)
        assert abs(att.roll_deg) < 0.5
        assert await _first(t.subscribe_health_all_ok(), lambda ok: ok, 20.0) is True


async def test_mavsdk_param_plugin_px4_bytewise_and_the_vehicle_obeys(start_sitl) -> None:  # type: ignore[no-untyped-def]
    sitl: Sitl = await start_sitl(speedup=SPEEDUP)
    async with _system(sitl) as system:
        param = ParamAsync(system)
        assert await param.get_param_float("MPC_XY_VEL_MAX") == pytest.approx(12.0)
        assert await param.get_param_int("COM_OBL_RC_ACT") == 0  # INT32, byte-wise in the float field
        await param.set_param_int("COM_OBL_RC_ACT", 5)
        assert await param.get_param_int("COM_OBL_RC_ACT") == 5 and sitl.core.params.get("COM_OBL_RC_ACT") == 5
        await param.set_param_float("MPC_XY_VEL_MAX", 6.5)
        assert sitl.core.params.get("MPC_XY_VEL_MAX") == pytest.approx(6.5)
        with pytest.raises(ParamError):
            await param.get_param_float("NO_SUCH_PARAM")
        with pytest.raises(ParamError):
            await param.get_param_int("MPC_XY_VEL_MAX")  # a FLOAT read as an int: WRONG_TYPE
        all_params = await param.get_all_params()
        names = {p.name for p in all_params.int_params} | {p.name for p in all_params.float_params}
        assert {"COM_OF_LOSS_T", "COM_OBL_RC_ACT", "MPC_TILTMAX_AIR"} <= names and "_HASH_CHECK" not in names
        # The vehicle flies by what was set: the offboard loss now falls back to Hold (5).
        action, offboard = ActionAsync(system), OffboardAsync(system)
        await sitl.wait_for(lambda t: t.t_s > 1.5, 10.0)
        await offboard.set_position_ned(PositionNedYaw(0.0, 0.0, -10.0, 0.0))
        await offboard.start()
        await action.arm()
        await sitl.wait_for(lambda t: t.position_ned[2] < -9.5, 40.0)
        sitl.faults.drop_up_for(5.0)  # MAVSDK's setpoints stop arriving
        await sitl.wait_for(lambda t: t.mode == "HOLD", 5.0)


async def test_mavsdk_param_plugin_and_action_on_ardupilot(start_sitl) -> None:  # type: ignore[no-untyped-def]
    sitl: Sitl = await start_sitl(speedup=SPEEDUP, autopilot="ardupilot")
    async with _system(sitl) as system:
        param, action = ParamAsync(system), ActionAsync(system)
        assert await param.get_param_float("WPNAV_SPEED") == pytest.approx(1000.0)
        assert await param.get_param_int("ANGLE_MAX") == 3000  # INT16, cast
        await param.set_param_int("ANGLE_MAX", 2000)
        assert sitl.core.params.get("ANGLE_MAX") == 2000
        await param.set_param_float("WPNAV_SPEED_UP", 150.0)
        await sitl.wait_for(lambda t: t.t_s > 1.5, 10.0)
        await action.set_takeoff_altitude(10.0)
        await action.arm()
        await action.takeoff()  # MAVSDK sets GUIDED, then NAV_TAKEOFF
        climbs: list[float] = []

        def climbing(t: Any) -> bool:
            if -8.0 < t.position_ned[2] < -3.0:
                climbs.append(-t.velocity_ned[2])
            return bool(t.position_ned[2] < -9.5)

        await sitl.wait_for(climbing, 60.0)
        assert sitl.truth.mode == "GUIDED"
        assert sorted(climbs)[len(climbs) // 2] == pytest.approx(1.5, abs=0.2)  # WPNAV_SPEED_UP as set
        await action.land()
        await sitl.wait_for(lambda t: not t.armed, 90.0)
