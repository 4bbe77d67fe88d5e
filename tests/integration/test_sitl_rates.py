"""The advertised streams arrive at their rates (±20 %), seen by a plain pymavlink connection."""

from __future__ import annotations

import asyncio
import socket
import time
from collections import Counter

import pytest
from pymavlink import mavutil

pytestmark = pytest.mark.timeout(60)

SPEEDUP = 3.0
# msg id -> advertised rate (Hz of simulated time, per instance).
EXPECTED = {
    0: 1.0,  # HEARTBEAT (autopilot component)
    1: 2.0,  # SYS_STATUS
    245: 2.0,  # EXTENDED_SYS_STATE
    33: 30.0,  # GLOBAL_POSITION_INT
    32: 30.0,  # LOCAL_POSITION_NED
    30: 30.0,  # ATTITUDE
    147: 1.0,  # BATTERY_STATUS
    2: 1.0,  # SYSTEM_TIME
    24: 5.0,  # GPS_RAW_INT
    62101: 10.0,  # SENSOR_LINK, one sensor
    62100: 10.0,  # JAMMER_BEARING, two jammers at 5 Hz
}


def _listen(port: int, wall_s: float) -> tuple[Counter[int], float]:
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
        assert rate == pytest.approx(hz, rel=0.2), f"msg {msg_id}: {rate:.2f} Hz, expected {hz} Hz"
