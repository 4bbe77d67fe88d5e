"""A SITL process stalled by a loaded host: what its peer sent meanwhile is replayed over the stall.

Without it, the whole stall's setpoints were handled at its start and the vehicle flew the rest of it on
the newest one; PX4's offboard-loss timeout expired inside the catch-up (a fall-back no real autopilot has).
"""

from __future__ import annotations

import numpy as np
import pytest

from sitl.clock import RealClock
from sitl.core import SYSTEM_ID
from sitl.server import BACKLOG_AFTER_S, Sitl
from tests.support.sitl_driver import MISSION_PATH, POS_ONLY
from uavdc.dialect import uavdc as mavlink
from uavdc.mission import load_mission

PEER = ("127.0.0.1", 14999)


def _setpoint(mav: mavlink.MAVLink, x_m: float) -> bytes:
    msg = mav.set_position_target_local_ned_encode(0, SYSTEM_ID, 1, mavlink.MAV_FRAME_LOCAL_NED, POS_ONLY,
                                                   x_m, 0.0, -20.0, 0, 0, 0, 0, 0, 0, 0, 0)
    return bytes(msg.pack(mav))


async def test_datagrams_queued_during_a_stall_are_handled_spread_over_it() -> None:
    wall = [100.0]
    sitl = Sitl(load_mission(MISSION_PATH), listen=("127.0.0.1", 0), clock=RealClock(monotonic=lambda: wall[0]))
    handled: list[tuple[float, float]] = []
    handle = sitl.core.handle

    def spy(msg, src):  # type: ignore[no-untyped-def]
        if msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED":
            handled.append((sitl.core.t_s, msg.x))
        return handle(msg, src)

    sitl.core.handle = spy  # type: ignore[method-assign]
    mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    sitl._tick(sitl.clock.now_s())
    sitl._datagram(_setpoint(mav, 0.0), PEER)  # in step: handled at once
    assert handled == [(0.0, 0.0)]
    wall[0] += 2.0  # stalled for 2 s while the peer streamed at 25 Hz
    for i in range(1, 51):
        sitl._datagram(_setpoint(mav, float(i)), PEER)
    assert len(handled) == 1 and sitl.clock.now_s() - sitl.core.t_s > BACKLOG_AFTER_S
    sitl._tick(sitl.clock.now_s())
    assert sitl.core.t_s == pytest.approx(2.0, abs=sitl.core.dt_s)
    t = np.array([h[0] for h in handled[1:]])
    assert [h[1] for h in handled[1:]] == [float(i) for i in range(1, 51)]  # in order
    assert np.all(np.diff(t) >= 0.0)
    assert t[0] <= 0.05 + sitl.core.dt_s and t[-1] >= 2.0 - sitl.core.dt_s  # over the whole stall
    assert float(np.max(np.diff(t))) <= 0.04 + sitl.core.dt_s + 1e-9  # none held back longer than they were sent
    assert sitl.counters["rx_replayed"] == 50
