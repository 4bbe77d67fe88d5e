"""A host that freezes: the vehicle clock may pause with us (a simulator on the same host) or run on (a real
autopilot, or a simulator that was not frozen). The runtime clock tells the two apart from the stamps after
the freeze; the setpoint stream sends nothing until it has."""

from __future__ import annotations

import asyncio
import time
from typing import Any

import pytest

from companion.runtime.clock import SLIP_SETTLE_WALL_S, VehicleClock
from companion.runtime.guard import SetpointGuard
from companion.runtime.setpoints import FREEZE_WALL_S, RESYNC_HOLD_MAX_WALL_S, HoldSource, SetpointStreamer
from tests.unit.test_runtime_setpoints import MISSION, MemorySender, _vehicle_frame

K = 10.0  # a sped-up simulator
STAMP_WALL_S = 0.002  # LOCAL_POSITION_NED at 50 Hz of vehicle time


def _clock() -> tuple[VehicleClock, list[float]]:
    wall = [0.0]
    return VehicleClock(time_scale=K, monotonic=lambda: wall[0]), wall


def _stream(c: VehicleClock, wall: list[float], vehicle_t0: float, span_wall_s: float) -> float:
    """Stamps every STAMP_WALL_S over ``span_wall_s`` of wall from vehicle time ``vehicle_t0`` at K; the end."""
    v = vehicle_t0
    for _ in range(round(span_wall_s / STAMP_WALL_S)):
        wall[0] += STAMP_WALL_S
        v += K * STAMP_WALL_S
        c.observe_boot_ms(round(v * 1000))
    return v


def test_a_vehicle_clock_that_paused_with_us_is_followed_back() -> None:
    c, wall = _clock()
    v = _stream(c, wall, 10.0, 1.0)
    assert c.now() == pytest.approx(v, abs=0.05)
    wall[0] += 0.3  # the host froze for 0.3 s, the simulator with us: its clock stopped at v
    assert c.now() == pytest.approx(v + 3.0, abs=0.05)  # extrapolated: 3 s ahead of a vehicle that paused
    v = _stream(c, wall, v, 2 * SLIP_SETTLE_WALL_S)
    assert c.slips == 1 and c.settled
    assert c.now() == pytest.approx(v, abs=0.05)  # back on the vehicle's time


def test_stamps_queued_while_only_we_were_frozen_do_not_slip_the_clock() -> None:
    c, wall = _clock()
    v = _stream(c, wall, 10.0, 1.0)
    wall[0] += 0.3  # we were frozen; the vehicle ran on and its stamps queued up in the socket
    for k in range(1, 151):  # read in one go: 3 s of stamps, oldest first
        c.observe_boot_ms(round((v + k * K * STAMP_WALL_S) * 1000))
    v += 3.0
    v = _stream(c, wall, v, 2 * SLIP_SETTLE_WALL_S)
    assert c.slips == 0 and c.settled
    assert c.now() == pytest.approx(v, abs=0.05)


def test_a_queue_drained_slowly_whose_newest_stamps_were_dropped_does_not_slip_the_clock() -> None:
    c, wall = _clock()
    v = _stream(c, wall, 10.0, 1.0)
    wall[0] += 0.3  # we were frozen; a full socket kept only the first 1.5 s of the vehicle's 3 s of stamps
    c.expect_resync()
    for k in range(1, 76):  # parsed over 30 ms of wall, oldest first: 1.5 s of stamps at 5x the clock's pace
        wall[0] += 0.0004
        c.observe_boot_ms(round((v + k * K * STAMP_WALL_S) * 1000))
    assert not c.settled
    v = _stream(c, wall, v + 3.0 + 10 * 0.03, 2 * SLIP_SETTLE_WALL_S)  # then the fresh ones, at the clock's pace
    assert c.slips == 0 and c.settled
    assert c.now() == pytest.approx(v, abs=0.05)


def test_told_of_a_freeze_the_clock_is_unsettled_until_it_has_judged_fresh_stamps() -> None:
    c, wall = _clock()
    v = _stream(c, wall, 10.0, 1.0)
    c.expect_resync()
    assert not c.settled
    v = _stream(c, wall, v, SLIP_SETTLE_WALL_S / 2)
    assert not c.settled  # too few wall seconds of stamps yet
    _stream(c, wall, v, SLIP_SETTLE_WALL_S)
    assert c.settled and c.slips == 0


class _Resync:
    def __init__(self) -> None:
        self.settled = True
        self.asked = 0

    def expect_resync(self) -> None:
        self.asked += 1
        self.settled = False


def _streamer(sender: MemorySender, resync: Any, time_scale: float) -> SetpointStreamer:
    s = SetpointStreamer(sender, (1, 1), SetpointGuard.from_mission(MISSION), _vehicle_frame(),
                         clock=time.monotonic, boot_ms=lambda: 0, rate_hz=50.0, time_scale=time_scale, resync=resync)
    s.set_source(HoldSource((0.0, 0.0, 30.0)))
    s.enabled = True
    return s


async def test_after_a_freeze_the_stream_repeats_its_last_setpoint_until_the_clock_settles() -> None:
    sender, resync = MemorySender(), _Resync()
    s = _streamer(sender, resync, time_scale=1.0)
    task = asyncio.create_task(s.run())
    await asyncio.sleep(0.2)
    assert sender.sent and resync.asked == 0
    asyncio.get_running_loop().call_soon(time.sleep, FREEZE_WALL_S + 0.1)  # the process frozen
    await asyncio.sleep(0.01)
    last = sender.sent[-1]
    before = len(sender.sent)
    await asyncio.sleep(0.2)
    assert resync.asked == 1 and s.freezes == 1
    held = sender.sent[before:]
    assert len(held) >= 5  # the stream stays alive for the autopilot...
    assert {(m.time_boot_ms, m.x, m.y, m.z, m.vx) for m in held} == {(last.time_boot_ms, last.x, last.y, last.z,
                                                                     last.vx)}  # ...with the command it had
    resync.settled = True
    await asyncio.sleep(0.1)
    assert sender.sent[-1].time_boot_ms > last.time_boot_ms  # evaluated at the clock's time again
    task.cancel()


async def test_a_clock_that_never_settles_holds_the_stream_no_longer_than_its_limit() -> None:
    sender, resync = MemorySender(), _Resync()
    s = _streamer(sender, resync, time_scale=1.0)
    task = asyncio.create_task(s.run())
    await asyncio.sleep(0.1)
    asyncio.get_running_loop().call_soon(time.sleep, FREEZE_WALL_S + 0.05)
    await asyncio.sleep(0.01)
    t0, stamp = time.monotonic(), sender.sent[-1].time_boot_ms
    for _ in range(400):  # until the stream evaluates its source again (2 s at most)
        if sender.sent[-1].time_boot_ms != stamp:
            break
        await asyncio.sleep(0.005)
    assert not resync.settled and sender.sent[-1].time_boot_ms != stamp
    assert time.monotonic() - t0 == pytest.approx(RESYNC_HOLD_MAX_WALL_S, abs=0.1)
    task.cancel()


async def test_a_replan_back_during_a_freeze_is_handed_over_only_once_the_clock_has_settled() -> None:
    from tests.unit.test_runtime_pacing import _cruising, _plan

    h = _cruising(rate=1.0)
    h.clock.settled = False  # judging the stamps after a freeze
    old = h.streamer.source
    _plan(h, out_of_budget=False)
    task = asyncio.create_task(h.loop.replan_once())
    await asyncio.sleep(0.05)
    assert not task.done() and h.streamer.source is old  # the plan waits, the command is not touched
    h.clock.settled = True
    assert await task
    assert h.streamer.source is not old


async def test_a_clock_that_steps_back_never_takes_the_stamps_back() -> None:
    sender = MemorySender()
    now = [50.0]
    s = SetpointStreamer(sender, (1, 1), SetpointGuard.from_mission(MISSION), _vehicle_frame(),
                         clock=lambda: now[0], boot_ms=lambda: 0, rate_hz=50.0, time_scale=1.0)
    s.set_source(HoldSource((0.0, 0.0, 30.0)))
    s.enabled = True
    await s._tick(0.0)
    now[0] = 49.8  # the clock judged that the vehicle paused: 0.2 s back
    await s._tick(0.02)
    now[0] = 50.1
    await s._tick(0.04)
    assert [m.time_boot_ms for m in sender.sent] == [50000, 50000, 50100]


def test_stale_stamps_of_a_drained_queue_never_set_the_rate() -> None:
    c, wall = _clock()
    v = _stream(c, wall, 10.0, 1.0)
    wall[0] += 0.3  # we were frozen; the vehicle ran on, its first 1.5 s of stamps waited in the socket
    for k in range(1, 76):  # drained over 30 ms of wall, oldest first
        wall[0] += 0.0004
        c.observe_boot_ms(round((v + k * K * STAMP_WALL_S) * 1000))
    v += 3.0 + K * 0.03
    worst_rate, worst_ahead = 0.0, 0.0
    for _ in range(30):  # 3 s of wall: the drained stamps pass through the rate's 2 s window
        v = _stream(c, wall, v, 0.1)
        worst_rate = max(worst_rate, abs(c.rate / K - 1.0))
        worst_ahead = max(worst_ahead, abs(c.now() - v))
    assert worst_rate < 0.02
    assert worst_ahead < 0.1  # vehicle s: 10 ms of wall at 10x


def test_stamps_that_never_come_at_the_clock_s_pace_end_the_judging_without_a_slip() -> None:
    c, wall = _clock()
    v = _stream(c, wall, 10.0, 1.0)
    c.expect_resync()
    for _ in range(400):  # 0.8 s of stamps at 3x the clock's rate (a vehicle clock far faster than estimated)
        wall[0] += STAMP_WALL_S
        v += 3 * K * STAMP_WALL_S
        c.observe_boot_ms(round(v * 1000))
    assert c.settled and c.slips == 0 and c.resyncs == 0  # not held back for good, and not by a reset
