"""The setpoint streamer (in-memory sender) and the vehicle clock."""

from __future__ import annotations

import asyncio
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from companion.planning.bspline import UniformBSpline
from companion.runtime.clock import VehicleClock
from companion.runtime.guard import SetpointGuard
from companion.runtime.setpoints import TYPE_MASK_POS_VEL_ACC_YAW, HoldSource, SetpointStreamer, SplineSource
from uavdc.dialect import uavdc as mavlink
from uavdc.frames import FrameMap, Geodetic, LocalFrame
from uavdc.mission import load_mission

ROOT = Path(__file__).resolve().parents[2]
MISSION = load_mission(ROOT / "missions" / "paper-static-jamming.json")


class MemorySender:
    def __init__(self) -> None:
        self.mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=191)
        self.sent: list[Any] = []

    async def send(self, msg: Any) -> None:
        self.sent.append(msg)


def _streamer(clock: list[float], frame_map: FrameMap, sender: MemorySender) -> SetpointStreamer:
    return SetpointStreamer(sender, (1, 1), SetpointGuard.from_mission(MISSION), frame_map,
                            clock=lambda: clock[0], boot_ms=lambda: int(clock[0] * 1000), rate_hz=50.0,
                            time_scale=10.0)


def _vehicle_frame() -> FrameMap:
    home = Geodetic(MISSION.home.lat_deg, MISSION.home.lon_deg, MISSION.home.alt_m)
    origin = LocalFrame(home).geodetic_from_mission([MISSION.start[0], MISSION.start[1], 0.0])
    return FrameMap.between(home, origin)


async def test_streams_spline_in_vehicle_ned_with_pos_vel_acc() -> None:
    clock = [0.0]
    sender = MemorySender()
    fm = _vehicle_frame()
    s = _streamer(clock, fm, sender)
    pts = np.array([[0.0, 0.0, 30.0], [5.0, 0.0, 30.0], [10.0, 0.0, 30.0], [15.0, 0.0, 30.0], [20.0, 0.0, 30.0]])
    s.set_source(SplineSource(UniformBSpline.from_points(pts, 0.0, 1.0)))
    s.enabled = True
    task = asyncio.create_task(s.run())
    for _ in range(20):
        clock[0] += 0.05
        await asyncio.sleep(0.003)
    task.cancel()
    msg = sender.sent[-1]
    assert msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED"
    assert msg.coordinate_frame == mavlink.MAV_FRAME_LOCAL_NED and msg.type_mask == TYPE_MASK_POS_VEL_ACC_YAW
    assert msg.z == pytest.approx(-30.0, abs=1e-3)  # h up -> NED down
    assert msg.vx == pytest.approx(5.0, rel=0.05)  # 5 m per 1 s slot, north
    assert msg.yaw == pytest.approx(0.0, abs=1e-6)  # yaw along the velocity: north
    assert len(sender.sent) >= 10
    assert s.commanded is not None and s.commanded.p[0] > 0


async def test_guard_refusal_holds_last_safe_point() -> None:
    clock = [0.0]
    sender = MemorySender()
    reasons: list[str] = []
    s = _streamer(clock, _vehicle_frame(), sender)
    s._on_guard = reasons.append
    s.set_source(HoldSource((200.0, 0.0, 30.0)))
    s.enabled = True
    await s._tick(0.0)
    s.set_source(HoldSource((120.0, 5.0, 30.0)))  # the axis of a 250 m tower
    await s._tick(0.02)
    await s._tick(0.04)
    assert reasons and "inside obstacle" in reasons[0]
    assert s.refused == 1
    last = sender.sent[-1]
    assert (last.x, last.y) != (0.0, 0.0)
    assert s.commanded is not None and s.commanded.p == (200.0, 0.0, 30.0)
    assert isinstance(s.source, HoldSource) and s.source.p == (200.0, 0.0, 30.0)


async def test_a_guard_stop_below_h_min_holds_inside_the_height_band() -> None:
    """A command that sinks below h_min (a blend under a late plan) is refused; the hold it ends in is lifted into
    [h_min, h_max]. Held where it was (9.86 m for h_min 10 m, inside the guard's tolerance) every later replan
    started outside the band and was infeasible: the vehicle hovered there until the flight timed out."""
    clock = [0.0]
    sender = MemorySender()
    reasons: list[str] = []
    s = _streamer(clock, _vehicle_frame(), sender)
    s._on_guard = reasons.append
    h_min = MISSION.vehicle.h_min_m
    s.set_source(HoldSource((200.0, 0.0, h_min - 0.14)))  # passes: within the guard's height tolerance
    s.enabled = True
    await s._tick(0.0)
    assert s.refused == 0 and s.commanded is not None
    s.set_source(HoldSource((200.5, 0.0, h_min - 0.3)))  # sinks on: refused
    await s._tick(0.02)
    assert reasons and "below h_min" in reasons[0]
    assert isinstance(s.source, HoldSource)
    assert s.source.p[:2] == (200.0, 0.0) and s.source.p[2] == pytest.approx(h_min)
    await s._tick(0.04)
    assert -sender.sent[-1].z == pytest.approx(h_min, abs=0.5)  # NED z of the vehicle frame: h up


async def test_disabled_streamer_sends_nothing() -> None:
    clock = [0.0]
    sender = MemorySender()
    s = _streamer(clock, _vehicle_frame(), sender)
    s.set_source(HoldSource((200.0, 0.0, 30.0)))
    task = asyncio.create_task(s.run())
    await asyncio.sleep(0.02)
    task.cancel()
    assert sender.sent == []


def test_vehicle_clock_syncs_to_boot_time_and_resyncs_on_reboot() -> None:
    mono = [100.0]
    c = VehicleClock(time_scale=2.0, monotonic=lambda: mono[0])
    assert not c.synced
    c.observe_boot_ms(50_000)
    assert c.now() == pytest.approx(50.0)
    mono[0] += 1.0  # one wall second = two vehicle seconds
    assert c.now() == pytest.approx(52.0)
    c.observe_boot_ms(51_900)  # a delayed stamp: keeps the tighter offset
    assert c.now() == pytest.approx(52.0)
    c.observe_boot_ms(1_000)  # the autopilot rebooted
    assert c.now() == pytest.approx(1.0) and c.resyncs == 1
    assert math.isclose(c.wall_s(4.0), 2.0)


def test_a_plan_that_arrives_early_takes_over_at_its_start_time() -> None:
    """Regression: a new plan adopted before its start time sent its start state early (a jump of v·lead)."""
    from companion.runtime.setpoints import HandoverSource

    old = SplineSource(UniformBSpline.from_points(np.array([[0.0, 0, 30], [10, 0, 30], [20, 0, 30], [30, 0, 30]]),
                                                  0.0, 1.0))
    new = SplineSource(UniformBSpline.from_points(np.array([[20.0, 0, 30], [20, 10, 30], [20, 20, 30]]), 2.0, 1.0))
    src = HandoverSource.between(old, new, switch_t_s=2.0, now_s=1.0)
    assert src.at(1.5) == old.at(1.5)
    assert src.at(2.5) == new.at(2.5)
    assert not src.near_ground_ok
    # Already past the start: the new plan at once; a pending handover that fell due is collapsed.
    assert HandoverSource.between(old, new, switch_t_s=2.0, now_s=2.0) is new
    newer = SplineSource(UniformBSpline.from_points(np.array([[20.0, 20, 30], [30, 20, 30]]), 3.5, 1.0))
    chained = HandoverSource.between(src, newer, switch_t_s=3.5, now_s=3.0)
    assert isinstance(chained, HandoverSource) and chained.current is new and chained.next is newer
    assert HandoverSource.between(None, new, switch_t_s=9.0, now_s=0.0) is new


_NO_JAMMING = load_mission(Path(__file__).resolve().parents[2] / "missions" / "paper-no-jamming.json")


async def test_the_warm_up_plan_is_not_the_next_warm_start() -> None:
    """Regression: the plan made while climbing was never flown, yet the first replan started from it."""
    from companion.planning.types import VehicleState
    from companion.runtime import planner_worker
    from companion.runtime.planner_worker import PlannerWorker, ReplanOutcome

    mission = _NO_JAMMING
    bits = np.array([s.data_bits for s in mission.sensors], dtype=float)
    hover = VehicleState.at_rest(mission.start, t_s=5.0)
    async with PlannerWorker(mission, in_process=True) as worker:
        first = await worker.replan(hover, [], bits, remember=False)
        assert isinstance(first, ReplanOutcome) and first.result.feasible
        assert planner_worker._replanner.last is None
        second = await worker.replan(hover, [], bits)
        assert isinstance(second, ReplanOutcome) and second.result.feasible
        assert planner_worker._replanner.last is second.result


def test_no_setpoint_sent_gives_null_interval_stats_that_json_accepts() -> None:
    """Regression: an abort before the first setpoint made summary.json fail on NaN."""
    import json

    stats = _streamer([0.0], _vehicle_frame(), MemorySender()).interval_stats_ms()
    assert stats == {"p50": None, "p99": None, "max": None}
    json.dumps(stats, allow_nan=False)


async def test_a_vehicle_far_behind_across_an_obstacle_is_stopped_where_it_is() -> None:
    """Regression (fault soak, ArduPilot, 280 ms latency): the vehicle lagged 30 m behind its setpoints and
    cut through an obstacle's safety zone on the way to them; the point check alone let that pass."""
    clock = [10.0]
    sender = MemorySender()
    here: list[tuple[float, float, float]] = [(80.0, 5.0, 30.0)]  # west of tower1 (120, 5)
    streamer = SetpointStreamer(sender, (1, 1), SetpointGuard.from_mission(MISSION), _vehicle_frame(),
                                clock=lambda: clock[0], boot_ms=lambda: int(clock[0] * 1000), rate_hz=50.0,
                                time_scale=10.0, vehicle_position=lambda: here[0])
    refused: list[str] = []
    streamer._on_guard = refused.append
    streamer.set_source(HoldSource((160.0, 5.0, 30.0)))  # east of the tower: the chord crosses it
    await streamer._tick(0.0)
    assert sender.sent == [] and refused and "crosses obstacle" in refused[0]
    assert isinstance(streamer.source, HoldSource) and streamer.source.p == here[0]
    await streamer._tick(0.02)  # holding where it is: nothing to cross
    assert len(sender.sent) == 1
    here[0] = (160.0, 60.0, 30.0)  # elsewhere, clear of everything: the far setpoint is fine
    streamer.set_source(HoldSource((160.0, 5.0, 30.0)))
    await streamer._tick(0.04)
    assert len(sender.sent) == 2


def test_vehicle_clock_follows_a_simulation_that_falls_behind() -> None:
    """Regression: the clock assumed the nominal speedup and ran up to 22 s ahead of a lagging 10x SITL."""
    mono = [0.0]
    c = VehicleClock(time_scale=10.0, monotonic=lambda: mono[0])
    vehicle = 0.0
    for k in range(2000):  # 20 wall s of stamps at 100 Hz: 10x for 5 s, then the SITL only manages 4x
        rate = 10.0 if k < 500 else 4.0
        mono[0] += 0.01
        vehicle += 0.01 * rate
        c.observe_boot_ms(int(vehicle * 1000) - 20)  # 20 ms of transport delay
    assert c.rate == pytest.approx(4.0, rel=0.02)
    assert abs(c.now() - vehicle) < 0.1  # not 15 s ahead
    assert c.wall_s(4.0) == pytest.approx(1.0, rel=0.02)
    before = c.now()
    c.observe_boot_ms(int(vehicle * 1000) - 500)  # a late stamp never moves the clock back
    assert c.now() >= before
