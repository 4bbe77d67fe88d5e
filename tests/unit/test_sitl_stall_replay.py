"""A SITL process stalled by a loaded host: what its peer sent meanwhile is replayed over the stall; a host
that froze with its peers (they sent nothing meanwhile) pauses the simulation instead.

Without the replay, the whole stall's setpoints were handled at its start and the vehicle flew the rest of it
on the newest one; PX4's offboard-loss timeout expired inside the catch-up (a fall-back no real autopilot has).
Without the pause, a frozen host had the vehicle fly the freeze on its last setpoint, the same fall-back.
"""

from __future__ import annotations

import numpy as np
import pytest

from sitl.clock import RealClock
from sitl.core import SYSTEM_ID
from sitl.server import BACKLOG_AFTER_S, FROZEN_PEER_SHARE, Sitl
from tests.support.sitl_driver import MISSION_PATH, POS_ONLY
from uavdc.dialect import uavdc as mavlink
from uavdc.mission import load_mission

PEER = ("127.0.0.1", 14999)


def _stream_for_a_second(sitl: Sitl, wall: list[float], mav: mavlink.MAVLink) -> None:
    """The peer streams setpoints at 25 Hz for a second of ticks (the SITL learns its rate)."""
    for i in range(25):
        sitl._tick(sitl.clock.now_s())
        sitl._datagram(_setpoint(mav, -1.0 - i), PEER)
        wall[0] += 0.04
    sitl._tick(sitl.clock.now_s())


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
    _stream_for_a_second(sitl, wall, mav)
    handled.clear()
    t_stall = sitl.core.t_s
    sitl._datagram(_setpoint(mav, 0.0), PEER)  # in step: handled at once
    assert handled == [(t_stall, 0.0)]
    wall[0] += 2.0  # stalled for 2 s while the peer streamed at 25 Hz
    for i in range(1, 51):
        sitl._datagram(_setpoint(mav, float(i)), PEER)
    assert len(handled) == 1 and sitl.clock.now_s() - sitl.core.t_s > BACKLOG_AFTER_S
    sitl._tick(sitl.clock.now_s())
    assert sitl.core.t_s == pytest.approx(t_stall + 2.0, abs=sitl.core.dt_s)  # caught up, no pause
    assert "pauses" not in sitl.counters
    t = np.array([h[0] for h in handled[1:]]) - t_stall
    assert [h[1] for h in handled[1:]] == [float(i) for i in range(1, 51)]  # in order
    assert np.all(np.diff(t) >= 0.0)
    assert t[0] <= 0.05 + sitl.core.dt_s and t[-1] >= 2.0 - sitl.core.dt_s  # over the whole stall
    assert float(np.max(np.diff(t))) <= 0.04 + sitl.core.dt_s + 1e-9  # none held back longer than they were sent
    assert sitl.counters["rx_replayed"] == 50


@pytest.mark.parametrize("sent_during", [0, 5])
async def test_a_host_frozen_with_its_peers_pauses_the_simulation(sent_during: int) -> None:
    wall = [100.0]
    sitl = Sitl(load_mission(MISSION_PATH), listen=("127.0.0.1", 0), clock=RealClock(monotonic=lambda: wall[0]))
    mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    _stream_for_a_second(sitl, wall, mav)
    t_freeze = sitl.core.t_s
    wall[0] += 2.0  # the host froze for 2 s: the peer sent nothing (or a few datagrams once it woke first)
    assert sent_during < FROZEN_PEER_SHARE * 25 * 2.0
    for i in range(sent_during):
        sitl._datagram(_setpoint(mav, float(i)), PEER)
    sitl._tick(sitl.clock.now_s())
    assert sitl.core.t_s == pytest.approx(t_freeze, abs=2 * sitl.core.dt_s)  # paused, not flown through
    assert sitl.clock.now_s() - sitl.core.t_s <= sitl.core.dt_s
    assert sitl.counters["pauses"] == 1 and sitl.counters["paused_ms"] == pytest.approx(2000.0, abs=20.0)
    _stream_for_a_second(sitl, wall, mav)  # and then on at the speed-up again
    assert sitl.core.t_s == pytest.approx(t_freeze + 1.0, abs=2 * sitl.core.dt_s)
    assert sitl.counters["pauses"] == 1
