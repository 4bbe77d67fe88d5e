"""Payloads-only mode against the full SITL playing the real autopilot."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sitl.link import LinkUrl, Scheme, parse_link_url
from sitl.payloads_only import PayloadsOnly, parse_udp_url
from sitl.physics.bearing_geometry import azimuth_deg
from uavdc.dialect import uavdc as mavlink
from uavdc.errors import UsageError

M = mavlink
pytestmark = pytest.mark.timeout(60)


def test_parse_urls() -> None:
    assert parse_udp_url("udpout:127.0.0.1:14540") == ("out", ("127.0.0.1", 14540))
    assert parse_udp_url("udp:0.0.0.0:14550") == ("in", ("0.0.0.0", 14550))
    with pytest.raises(UsageError):
        parse_udp_url("tcp:127.0.0.1:5760")  # --listen of payloads-only serves UDP
    # --vehicle takes every form of --connect (docs/cli.md, "Link URLs").
    assert parse_link_url("tcp:127.0.0.1:5760") == LinkUrl(Scheme.TCP, "127.0.0.1", 5760)
    assert parse_link_url("tcpin:0.0.0.0:5760").scheme is Scheme.TCPIN
    assert parse_link_url("udpout:[::1]:14540") == LinkUrl(Scheme.UDPOUT, "::1", 14540)
    assert parse_link_url("/dev/ttyUSB0,921600") == LinkUrl(Scheme.SERIAL, device="/dev/ttyUSB0", baud=921600)
    assert parse_link_url("serial:/dev/ttyAMA0:57600").baud == 57600
    for bad in ("", "ftp:x:1", "udp:host", "tcp:h:99999", "udpout:::1:5"):
        with pytest.raises(UsageError):
            parse_link_url(bad)


async def test_payloads_follow_the_autopilot_position(start_sitl, mav_client, default_mission) -> None:  # type: ignore[no-untyped-def]
    autopilot = await start_sitl(default_mission, speedup=5.0)
    async with PayloadsOnly(default_mission, vehicle_url=f"udpout:127.0.0.1:{autopilot.port}",
                            listen=("127.0.0.1", 0)) as payloads:
        pc = await mav_client(payloads.port)  # the companion's payload link
        ac = await mav_client(autopilot.port)  # the companion's autopilot link
        await ac.wait("HEARTBEAT")
        await autopilot.wait_for(lambda t: t.t_s > 1.1, 10.0)
        assert await ac.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
        amsl = autopilot.core.spawn.alt_m + 30.0
        assert await ac.command(M.MAV_CMD_NAV_TAKEOFF, *[math.nan] * 6, amsl) == M.MAV_RESULT_ACCEPTED
        await autopilot.wait_for(lambda t: t.mode == "HOLD" and t.in_air, 30.0)
        # Fly towards the sensor node in offboard.
        for _ in range(15):
            ac.position_target_local(240.0, 50.0, -30.0)
            await autopilot.sleep(0.1)
        assert await ac.command(M.MAV_CMD_DO_SET_MODE, 1, 6, 0) == M.MAV_RESULT_ACCEPTED
        start = len(pc.received)
        for _ in range(600):  # fly there (MPC_XY_VEL_MAX: about 20 s), then take 5 s of payload data
            ac.position_target_local(240.0, 50.0, -30.0)
            await autopilot.sleep(0.1)
            if math.dist(autopilot.truth.position_ned, (240.0, 50.0, -30.0)) < 1.0:
                break
        for _ in range(50):
            ac.position_target_local(240.0, 50.0, -30.0)
            await autopilot.sleep(0.1)
        msgs = pc.received[start:]
        assert payloads.position_xyh is not None
        assert np.linalg.norm(payloads.position_xyh - np.array(autopilot.truth.position_xyh)) < 2.0
        payloads_t0_ms = payloads.first_time_boot_ms
        assert payloads_t0_ms is not None

    links = [m for m in msgs if m.get_type() == "SENSOR_LINK"]
    bearings = [m for m in msgs if m.get_type() == "JAMMER_BEARING"]
    assert len(links) > 50 and len(bearings) > 50
    assert links[-1].bits_received > links[0].bits_received
    # Bearings are from where the autopilot says it is (near the sensor by the end), to the true jammers.
    truth_xyh = np.array(autopilot.truth.position_xyh)
    late = [b for b in bearings if b.time_usec >= bearings[-1].time_usec - 3_000_000]
    t0_us = payloads_t0_ms * 1000
    errs = []
    for b in late:
        jam = payloads.payloads.jammers.position_xyh((b.time_usec - t0_us) / 1e6)[b.jammer_id]
        errs.append((b.bearing_deg - azimuth_deg(truth_xyh, jam) + 180.0) % 360.0 - 180.0)
    # The direction finder is realistic: about 5 % of bearings are reflections 20-40 degrees off.
    inliers = np.array([e for e in errs if abs(e) < 15.0])
    assert len(inliers) >= 0.8 * len(errs)
    assert abs(float(np.mean(inliers))) < 2.0
    assert float(np.std(inliers)) < 4.0
    # The link improved as the vehicle approached the sensor node.
    assert np.mean([m.sinr_db for m in links[-20:]]) > np.mean([m.sinr_db for m in links[:20]])


async def test_over_tcp_from_a_silent_ardupilot_it_asks_for_positions_and_again_after_a_reboot(
        start_sitl, default_mission) -> None:  # type: ignore[no-untyped-def]
    """ArduPilot SITL's TCP port, SRn_* = 0: payloads-only asks for GLOBAL_POSITION_INT (SET_MESSAGE_INTERVAL),
    checks it arrives at the rate asked for, and asks again when a reboot forgot it."""
    autopilot = await start_sitl(default_mission, speedup=5.0, autopilot="ardupilot", payloads=False, listen=None,
                                 tcp_listen=("127.0.0.1", 0))
    async with PayloadsOnly(default_mission, vehicle_url=f"tcp:127.0.0.1:{autopilot.tcp_port}",
                            listen=("127.0.0.1", 0)) as payloads:
        gpi = M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
        await autopilot.wait_for(lambda t: autopilot.core.streams.hz(gpi) > 0, 20.0)
        assert autopilot.core.streams.hz(gpi) == pytest.approx(payloads.position_hz)
        await autopilot.sleep(3.0)
        rate = payloads.position_rate_hz()
        assert rate is not None and rate == pytest.approx(payloads.position_hz, rel=0.1)
        assert payloads.position_xyh is not None and payloads.position_ok()
        requests = payloads.counters["position_requests"]
        t_before = payloads.t_s
        assert autopilot.reboot() == M.MAV_RESULT_ACCEPTED
        await autopilot.wait_for(lambda t: autopilot.core.ap.booting, 1.0)
        await autopilot.wait_for(lambda t: not autopilot.core.ap.booting, 10.0)  # the reboot forgot the request
        # Back from its silence: asked again at once (well before the 3 s of missing positions).
        await autopilot.wait_for(lambda t: autopilot.core.streams.hz(gpi) > 0, 6.0)
        assert payloads.counters["position_requests"] > requests
        assert payloads.counters["autopilot_silences"] == 1
        await autopilot.sleep(3.0)
        assert payloads.counters["autopilot_reboots"] == 1  # time_boot_ms restarted
        assert payloads.t_s > t_before  # payload (jammer) time runs on across the reboot
