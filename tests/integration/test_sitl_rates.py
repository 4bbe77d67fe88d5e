"""The advertised streams arrive at their rates (±20 %), seen by a plain pymavlink connection; ArduPilot's
only once asked, which the companion's stream keeper does (and does again after a reboot)."""

from __future__ import annotations

import asyncio
import socket
import time
from collections import Counter

import pytest
from pymavlink import mavutil

from uavdc.dialect import uavdc as mavlink

pytestmark = pytest.mark.timeout(60)

SPEEDUP = 3.0
# msg id -> advertised rate (Hz of simulated time, per instance): PX4's onboard-mode defaults.
EXPECTED = {
    0: 1.0,  # HEARTBEAT (autopilot component)
    1: 5.0,  # SYS_STATUS
    245: 5.0,  # EXTENDED_SYS_STATE
    33: 50.0,  # GLOBAL_POSITION_INT
    32: 30.0,  # LOCAL_POSITION_NED
    30: 100.0,  # ATTITUDE
    147: 0.5,  # BATTERY_STATUS
    2: 1.0,  # SYSTEM_TIME
    24: 5.0,  # GPS_RAW_INT
    242: 0.5,  # HOME_POSITION
    49: 1.0,  # GPS_GLOBAL_ORIGIN
    62101: 10.0,  # SENSOR_LINK, one sensor
    62100: 10.0,  # JAMMER_BEARING, two jammers at 5 Hz
}


def _listen(port: int, wall_s: float) -> tuple[Counter[int], float]:
    """Counts per message id from the first GLOBAL_POSITION_INT on, and the simulated span."""
    conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=255, source_component=190)
    conn.port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 * 1024 * 1024)  # a busy machine must not drop
    try:
        conn.mav.heartbeat_send(6, 8, 0, 0, 0)
        counts: Counter[int] = Counter()
        t_first = t_last = None
        end = time.monotonic() + wall_s
        while time.monotonic() < end:
            m = conn.recv_msg()
            if m is None:
                time.sleep(0.0005)
                continue
            kind = m.get_type()
            if kind == "BAD_DATA":
                continue
            # Without our dialect pymavlink still frames SENSOR_LINK / JAMMER_BEARING, as UNKNOWN_<id>.
            msg_id = int(kind[len("UNKNOWN_"):]) if kind.startswith("UNKNOWN_") else m.get_msgId()
            if msg_id == 33:
                t = m.time_boot_ms / 1000.0
                t_first = t if t_first is None else t_first
                t_last = t
            if t_first is None:
                continue  # count from the first position report on
            if msg_id == 0 and m.get_srcComponent() != 1:
                continue
            counts[msg_id] += 1
        assert t_first is not None and t_last is not None
        return counts, t_last - t_first
    finally:
        conn.close()


async def test_streams_at_advertised_rates(start_sitl) -> None:  # type: ignore[no-untyped-def]
    sitl = await start_sitl(speedup=SPEEDUP)
    counts, span_s = await asyncio.get_running_loop().run_in_executor(None, _listen, sitl.port, 4.0)
    assert span_s > 8.0
    for msg_id, hz in EXPECTED.items():
        rate = counts[msg_id] / span_s
        assert rate == pytest.approx(hz, rel=0.2, abs=1.5 / span_s), f"msg {msg_id}: {rate:.2f} Hz, expected {hz} Hz"


async def test_the_stream_keeper_brings_ardupilot_telemetry_and_restores_it_after_a_reboot(start_sitl) -> None:  # type: ignore[no-untyped-def]
    from companion.link.clock import LinkClock
    from companion.link.connection import MavConnection
    from companion.link.streams import keep_streams
    from sitl.server import Sitl

    sitl: Sitl = await start_sitl(speedup=SPEEDUP, autopilot="ardupilot")
    started = time.monotonic()
    clock = LinkClock(monotonic_s=lambda: (time.monotonic() - started) * SPEEDUP)
    async with MavConnection([f"udpout:127.0.0.1:{sitl.port}"], system_id=254, clock=clock,
                             link_timeout_s=6.0) as conn:
        peer = await conn.wait_heartbeat(10.0, system=1)
        await asyncio.sleep(0.5)
        assert conn.latest("LOCAL_POSITION_NED") is None  # silent until asked
        keeper = await keep_streams(conn, (1, 1), peer.autopilot)
        await asyncio.sleep(1.5)
        rates = {s.need.name: s.rate_hz for s in keeper.states()}
        assert rates["LOCAL_POSITION_NED"] == pytest.approx(30.0, rel=0.15)
        assert rates["GLOBAL_POSITION_INT"] == pytest.approx(10.0, rel=0.15)
        assert conn.latest("EXTENDED_SYS_STATE") is not None and conn.latest("GPS_GLOBAL_ORIGIN") is not None
        sent = keeper.requests_sent
        assert sitl.reboot() == mavlink.MAV_RESULT_ACCEPTED
        # The reboot forgets every request (tests/unit/test_sitl_streams.py); here the rate must come back because
        # the keeper asked again. (Reading the rate as 0 after a wall-clock sleep raced the keeper on a busy machine.)
        await asyncio.sleep(5.0 / SPEEDUP)  # SitlOptions.reboot_s of silence
        deadline = time.monotonic() + 15.0
        while abs(sitl.core.streams.hz(mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED) - 30.0) > 0.01:
            assert time.monotonic() < deadline, "not asked again after the reboot"
            await asyncio.sleep(0.1)
        assert keeper.requests_sent > sent
        lp = await conn.next("LOCAL_POSITION_NED", system=1, timeout_s=5.0)
        assert lp.time_boot_ms < 60_000
