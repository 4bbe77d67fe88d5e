"""SENSOR_LINK and JAMMER_BEARING on the wire: rate statistics, bit cap, bearing noise."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from companion.planning.channel import Channel
from sitl.physics.bearing_geometry import azimuth_deg
from uavdc.dialect import uavdc as mavlink
from uavdc.mission import parse_mission

M = mavlink
DEFAULT_MISSION = Path(__file__).resolve().parents[2] / "missions" / "paper-dynamic-jamming.json"
pytestmark = pytest.mark.timeout(60)
JAMMERS = [[1000.0, 1000.0], [-800.0, 900.0]]


def _mission(data_bits: int) -> object:
    raw = json.loads(DEFAULT_MISSION.read_text())
    raw["radio"]["rician_k_db"] = 40.0
    raw["sensors"][0]["data_bits"] = data_bits
    raw["sim"]["jammer_motion"] = {
        "j1": {"type": "static", "position": JAMMERS[0]},
        "j2": {"type": "static", "position": JAMMERS[1]},
    }
    return parse_mission(raw)


async def test_link_rate_mean_and_bit_cap_and_bearing_noise(start_sitl, mav_client) -> None:  # type: ignore[no-untyped-def]
    mission = _mission(data_bits=100_000)
    sitl = await start_sitl(mission, speedup=5.0)
    client = await mav_client(sitl.port)
    await client.wait("HEARTBEAT")
    assert await client.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 62101, 10_000) == M.MAV_RESULT_ACCEPTED
    assert await client.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 62100, 10_000) == M.MAV_RESULT_ACCEPTED
    start = len(client.received)
    await sitl.sleep(22.0)
    msgs = client.received[start:]
    links = [m for m in msgs if m.get_type() == "SENSOR_LINK"]
    bearings = [m for m in msgs if m.get_type() == "JAMMER_BEARING"]
    assert len(links) >= 2000 and len(bearings) >= 2000
    assert all(m.get_srcComponent() == 159 for m in links)
    assert all(m.get_srcComponent() == 158 for m in bearings)

    # The vehicle sits on the ground at start = (0, 0, 0): a fixed geometry.
    channel = Channel.from_mission(mission)
    jam = channel.jammer_positions(JAMMERS)
    expected = float(channel.rate_bps(np.zeros((1, 3)), 0, jam)[0])
    assert np.mean([m.rate_bps for m in links]) == pytest.approx(expected, rel=0.05)

    bits = [m.bits_received for m in links]
    assert bits == sorted(bits)
    assert bits[-1] == links[-1].bits_required == 100_000  # 22 s at ~11.8 kbit/s would be more
    assert bits[len(bits) // 4] < 100_000

    # The default direction finder is realistic (docs/sitl-fidelity.md): 2-degree noise, and 5 % of the
    # bearings multipath reflections 20-40 degrees off either way, still reported with the nominal 2 degrees.
    errs: dict[int, list[float]] = {0: [], 1: []}
    for b in bearings:
        truth = azimuth_deg((0.0, 0.0, 0.0), jam[b.jammer_id])
        errs[b.jammer_id].append((b.bearing_deg - truth + 180.0) % 360.0 - 180.0)
        assert b.stddev_deg == pytest.approx(2.0)
    for e in map(np.asarray, errs.values()):
        reflected = np.abs(e) > 12.0
        assert reflected.mean() == pytest.approx(0.05, abs=0.02)
        assert np.all(np.abs(e[reflected]) < 40.0 + 4 * 2.0)
        assert abs(np.mean(e[~reflected])) < 0.3
        assert np.std(e[~reflected]) == pytest.approx(2.0, rel=0.2)
    assert len({round(m.power_dbm, 6) for m in bearings if m.jammer_id == 0}) > 100  # faded, not the exact power
