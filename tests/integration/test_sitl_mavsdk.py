"""MAVSDK (4.x native binding) as an independent client of the PX4-flavour SITL."""

from __future__ import annotations

import asyncio
import math

import pytest
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync, PositionNedYaw
from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync

from sitl.server import Sitl

pytestmark = pytest.mark.timeout(120)

SPEEDUP = 5.0  # MAVSDK streams offboard setpoints at 20 Hz wall: 4 Hz simulated, above PX4's 2 Hz minimum


async def test_mavsdk_takeoff_offboard_hold_land(start_sitl) -> None:  # type: ignore[no-untyped-def]
    sitl: Sitl = await start_sitl(speedup=SPEEDUP)
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as mavsdk:
        await mavsdk.add_any_connection(f"udpout://127.0.0.1:{sitl.port}")
        system = await mavsdk.first_autopilot(timeout_s=10.0)
        assert system is not None
        telemetry, action, offboard = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)

        async def healthy() -> None:
            async for h in telemetry.subscribe_health():
                if h.is_global_position_ok and h.is_local_position_ok and h.is_home_position_ok and h.is_armable:
                    return

        await asyncio.wait_for(healthy(), 20.0)

        async def armed_is(value: bool) -> None:
            async for a in telemetry.subscribe_armed():
                if a is value:
                    return

        await action.set_takeoff_altitude(20.0)
        await action.arm()
        await asyncio.wait_for(armed_is(True), 10.0)
        await action.takeoff()
        tr = await sitl.wait_for(lambda t: t.mode == "HOLD" and t.in_air, 60.0)
        assert abs(-tr.position_ned[2] - 20.0) < 0.6

        await offboard.set_position_ned(PositionNedYaw(0.0, 0.0, -20.0, 0.0))
        await sitl.sleep(1.5 * SPEEDUP)  # > 1 s of setpoints before OFFBOARD
        await offboard.start()
        assert sitl.truth.mode == "OFFBOARD"

        async def mode_is(mode: FlightMode) -> None:
            async for m in telemetry.subscribe_flight_mode():
                if m == mode:
                    return

        await asyncio.wait_for(mode_is(FlightMode.OFFBOARD), 5.0)
        await offboard.set_position_ned(PositionNedYaw(30.0, 40.0, -20.0, 0.0))
        await sitl.wait_for(lambda t: math.dist(t.position_ned, (30.0, 40.0, -20.0)) < 1.0, 40.0)
        # Holds it: stays within 1 m for a while.
        for _ in range(20):
            await sitl.sleep(0.25)
            assert math.dist(sitl.truth.position_ned, (30.0, 40.0, -20.0)) < 1.0
        pos = await telemetry.position_velocity_ned()
        assert math.hypot(pos.position.north_m - 30.0, pos.position.east_m - 40.0) < 1.0

        await offboard.stop()
        assert sitl.truth.mode == "HOLD"
        await asyncio.wait_for(mode_is(FlightMode.HOLD), 5.0)
        await action.land()
        tr = await sitl.wait_for(lambda t: not t.armed, 60.0)
        assert tr.position_ned[2] == pytest.approx(0.0, abs=0.05)
        await asyncio.wait_for(armed_is(False), 10.0)
