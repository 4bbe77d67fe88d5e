"""The handover from one plan to the next: C² at the switch, the blend's bounds, late plans blended in, and
re-anchoring on a diverged vehicle without a jump (fake clock, scripted planner, no sockets)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.planning.bspline import UniformBSpline
from companion.planning.types import VehicleState
from companion.runtime.replan_loop import REANCHOR_ERROR_M
from companion.runtime.sources import (
    BlendLimits,
    BlendSource,
    HandoverSource,
    HoldSource,
    QuinticOffset,
    SetpointSource,
    SplineSource,
    Unblendable,
    active_offset,
    blend_duration_s,
    reference_at,
)
from tests.support.replan_harness import MISSION, ReplanHarness, jerk_plan, plan_result, spline_source

LIMITS = BlendLimits.of(MISSION.vehicle.a_max_mps2, MISSION.planner.slot_s, MISSION.vehicle.safe_distance_m)
DT_S = 1.0 / MISSION.planner.setpoint_hz


def _state(src: SetpointSource, t: float) -> np.ndarray:
    p, v, a = src.at(t)
    return np.array([p, v, a])


def _stream(src: SetpointSource, t0: float, t1: float, dt: float = DT_S) -> tuple[np.ndarray, np.ndarray]:
    """What the setpoint stream sends: times and (T, 3, 3) states."""
    ts = np.arange(t0, t1, dt)
    return ts, np.array([_state(src, float(t)) for t in ts])


def _step_m(ts: np.ndarray, states: np.ndarray) -> np.ndarray:
    """The record's continuity measure: p_i − p_{i−1} − ½(v_{i−1} + v_i)Δt."""
    p, v = states[:, 0], states[:, 1]
    return np.linalg.norm(p[1:] - p[:-1] - 0.5 * (v[1:] + v[:-1]) * np.diff(ts)[:, None], axis=1)


def _cruise(h: ReplanHarness, t0: float = 0.0, slots: int = 40) -> SetpointSource:
    """The old plan: 10 m/s north at 30 m, flown since ``t0``."""
    start = VehicleState(t_s=t0, p=np.array([0.0, 0.0, 30.0]), v=np.array([10.0, 0.0, 0.0]), a=np.zeros(3))
    src = spline_source(jerk_plan(start, np.zeros((slots, 3))))
    h.streamer.source = src
    return src


# -- the quintic offset and its bounds ---------------------------------------------------------------------


def test_the_offset_starts_in_the_given_state_and_vanishes_with_two_derivatives() -> None:
    off = QuinticOffset(2.0, 3.0, (1.0, -2.0, 0.5), (0.3, 0.0, -0.7), (0.2, 0.1, 0.0))
    start = np.array(off.at(2.0))
    assert np.allclose(start, [off.e0, off.e1, off.e2], atol=1e-12)
    assert np.allclose(np.array(off.at(5.0 - 1e-9)), 0.0, atol=1e-6)
    assert np.array(off.at(5.0)).tolist() == [[0.0] * 3] * 3
    # The derivatives are those of the position (central differences).
    for t in np.linspace(2.1, 4.9, 9):
        h = 1e-5
        (pm, vm, _), (pp, vp, _) = off.at(t - h), off.at(t + h)
        _, v, a = off.at(t)
        assert np.allclose((np.array(pp) - pm) / (2 * h), v, atol=1e-6)
        assert np.allclose((np.array(vp) - vm) / (2 * h), a, atol=1e-6)


@pytest.mark.parametrize("e0, e1, e2", [
    ((8.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)),  # a re-anchor on a vehicle 8 m behind
    ((0.3, -0.2, 0.0), (0.2, 0.3, 0.0), (0.4, 0.0, 0.0)),  # a late plan
    ((20.0, 0.0, 1.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)),  # a GPS glitch of 20 m
])
def test_the_blend_stays_within_its_margins_and_is_the_shortest_that_does(
        e0: tuple[float, float, float], e1: tuple[float, float, float], e2: tuple[float, float, float]) -> None:
    duration = blend_duration_s(e0, e1, e2, LIMITS)
    assert isinstance(duration, float) and duration > 0.0
    off = QuinticOffset(0.0, duration, e0, e1, e2)
    acc_cap = LIMITS.accel_fraction * LIMITS.a_max_mps2
    jerk_cap = LIMITS.jerk_fraction * LIMITS.jerk_mps3
    assert off.max_accel_mps2() <= acc_cap * (1 + 1e-6) and off.max_jerk_mps3() <= jerk_cap * (1 + 1e-6)
    # The bounds hold for the offset itself, sampled finely (jerk by differences of the acceleration).
    ts = np.linspace(0.0, duration, 4001)
    acc = np.array([off.at(float(t))[2] for t in ts[:-1]])
    assert float(np.max(np.linalg.norm(acc, axis=1))) <= acc_cap * (1 + 1e-6)
    jerk = np.linalg.norm(np.diff(acc, axis=0), axis=1) / (ts[1] - ts[0])
    assert float(np.max(jerk)) <= jerk_cap * (1 + 1e-3)
    pos = np.array([off.at(float(t))[0] for t in ts[:-1]])
    assert float(np.max(np.linalg.norm(pos, axis=1))) <= off.max_offset_m() + 1e-9
    assert off.max_offset_m() - float(np.linalg.norm(e0)) <= LIMITS.excursion_m
    # A blend 10 % shorter breaks one of the bounds: the duration is not padded.
    shorter = QuinticOffset(0.0, 0.9 * duration, e0, e1, e2)
    assert shorter.max_accel_mps2() > acc_cap or shorter.max_jerk_mps3() > jerk_cap


def test_nothing_to_blend_is_no_blend_and_what_the_margins_cannot_absorb_is_not_blendable() -> None:
    assert blend_duration_s((1e-9, 0.0, 0.0), (0.0, 1e-9, 0.0), (0.0, 0.0, 1e-9), LIMITS) == 0.0
    too_much = 1.01 * LIMITS.accel_fraction * LIMITS.a_max_mps2
    acc = blend_duration_s((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (too_much, 0.0, 0.0), LIMITS)
    assert isinstance(acc, Unblendable) and "off the commanded acceleration" in acc.reason
    # 10 m/s apart: absorbing it within 1.25 m/s^2 takes > 30 s and carries the command tens of metres off.
    vel = blend_duration_s((0.0, 0.0, 0.0), (10.0, 0.0, 0.0), (0.0, 0.0, 0.0), LIMITS)
    assert isinstance(vel, Unblendable) and "off the commanded velocity" in vel.reason


def test_a_position_offset_is_closed_monotonically_on_the_straight_way() -> None:
    e0 = (6.0, -3.0, 1.0)
    duration = blend_duration_s(e0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), LIMITS)
    assert isinstance(duration, float)
    off = QuinticOffset(0.0, duration, e0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    pos = np.array([off.at(float(t))[0] for t in np.linspace(0.0, duration, 500)])
    along = pos @ np.array(e0) / float(np.dot(e0, e0))
    assert np.all(np.diff(along) <= 1e-12) and along[0] == 1.0
    assert np.allclose(pos, along[:, None] * np.array(e0), atol=1e-12)  # no sideways excursion


def test_a_blended_handover_is_c2_at_the_switch_and_becomes_the_new_plan() -> None:
    h = ReplanHarness()
    old = _cruise(h)
    # A different plan through a state 1.5 m east of the old command, 1 m/s slower: blend from old into new.
    start = VehicleState(t_s=12.0, p=np.array([120.0, 1.5, 30.0]), v=np.array([9.8, 0.0, 0.0]), a=np.zeros(3))
    new = spline_source(jerk_plan(start, np.zeros((20, 3))))
    e = np.array(old.at(12.0)) - np.array(new.at(12.0))
    duration = blend_duration_s(tuple(e[0]), tuple(e[1]), tuple(e[2]), LIMITS)
    assert isinstance(duration, float)
    blend = BlendSource.between(old, new, 12.0, duration)
    src = HandoverSource.between(old, blend, 12.0, now_s=11.0)
    assert np.allclose(_state(src, 12.0), _state(old, 12.0), atol=1e-9)  # p, v, a continue at the switch
    assert np.allclose(_state(src, 12.0 + duration), _state(new, 12.0 + duration), atol=1e-9)
    assert reference_at(src, 13.0) is new and reference_at(src, 11.0) is old
    assert active_offset(src, 13.0) is blend.offset and active_offset(src, 12.0 + duration) is None
    ts, states = _stream(src, 11.0, 12.0 + duration + 1.0)
    assert float(np.max(_step_m(ts, states))) < 0.01
    acc = np.linalg.norm(states[:, 2], axis=1)
    assert float(np.max(acc)) <= (1 + LIMITS.accel_fraction) * LIMITS.a_max_mps2


# -- the replan loop: late plans and re-anchors -----------------------------------------------------------


def _late_by(h: ReplanHarness, late_s: float, jerk_east: float, slots: int = 30):  # type: ignore[no-untyped-def]
    """A planner that answers ``late_s`` after the plan's start with a plan turning east (constant jerk for
    two slots, then the opposite)."""

    def plan(start: VehicleState):  # type: ignore[no-untyped-def]
        h.clock.t = start.t_s + late_s
        jerks = np.zeros((slots, 3))
        jerks[:2, 1] = jerk_east
        jerks[2:4, 1] = -jerk_east
        return plan_result(jerk_plan(start, jerks))

    return plan


async def test_a_plan_on_time_hands_over_at_its_start_without_a_blend() -> None:
    h = ReplanHarness(t0_s=10.0)
    old = _cruise(h)
    h.measured = VehicleState(t_s=10.0, p=np.array(old.at(10.0)[0]), v=np.array(old.at(10.0)[1]), a=np.zeros(3))
    h.worker.plans.append(_late_by(h, -0.1, 0.5))  # back 0.1 s before its start
    assert await h.loop.replan_once()
    start = h.worker.starts[0]
    assert start.t_s > 10.0 and np.allclose(start.p, old.at(start.t_s)[0])  # the commanded state a lead ahead
    src = h.streamer.source
    assert isinstance(src, HandoverSource) and src.switch_t_s == start.t_s and src.next is h.loop.flown.source
    ts, states = _stream(src, 10.0, start.t_s + 5.0)
    assert float(np.max(_step_m(ts, states))) < 0.01
    assert not [t for t in h.events() if "late" in t]


async def test_a_replan_is_recorded_with_its_budget_lead_clock_rate_and_end_to_end_latency() -> None:
    h = ReplanHarness(t0_s=10.0)
    old = _cruise(h)
    h.measured = VehicleState(t_s=10.0, p=np.array(old.at(10.0)[0]), v=np.array(old.at(10.0)[1]), a=np.zeros(3))
    h.worker.delay_s = 0.05  # the worker's answer takes 50 ms of wall time; its own solve says 1 ms
    h.worker.plans.append(_late_by(h, -0.1, 0.5))
    assert await h.loop.replan_once()
    (logged,) = h.logged
    pacing = logged["pacing"]
    assert logged["adopted"] and pacing.budget_ms == h.loop.budget_ms()
    assert pacing.lead_s == pytest.approx(h.worker.starts[0].t_s - 10.0) and pacing.lead_s >= 0.25
    assert pacing.clock_rate == 1.0
    assert 50.0 <= pacing.latency_ms < 1000.0  # request to adoption: the wait, not the worker's 1 ms


async def test_a_late_plan_is_blended_in_from_the_command_it_replaces() -> None:
    h = ReplanHarness(t0_s=10.0)
    old = _cruise(h)
    h.measured = VehicleState(t_s=10.0, p=np.array(old.at(10.0)[0]), v=np.array(old.at(10.0)[1]), a=np.zeros(3))
    h.worker.plans.append(_late_by(h, 1.2, 0.4))
    assert await h.loop.replan_once()
    now = h.clock.t
    src = h.streamer.source
    assert isinstance(src, BlendSource) and src.offset.t0_s == now
    assert np.allclose(_state(src, now), _state(old, now), atol=1e-9)  # C² with what was being commanded
    # The stream sent the old plan until now, the blend from then on.
    ts, states = _stream(HandoverSource(old, src, now), now - 1.0, now + src.offset.duration_s + 2.0)
    assert float(np.max(_step_m(ts, states))) < 0.01
    # The blend ends on the new plan, within the margins.
    assert reference_at(src, now) is h.loop.flown.source
    assert np.allclose(_state(src, src.offset.end_s), _state(h.loop.flown.source, src.offset.end_s), atol=1e-9)
    assert float(np.max(np.linalg.norm(states[:, 2], axis=1))) <= (1 + LIMITS.accel_fraction) * LIMITS.a_max_mps2
    (late,) = [t for t in h.events() if "late" in t]
    assert late.startswith("late by 1.20 s; blended in over") and "discarded" not in late


async def test_a_late_plan_that_cannot_be_blended_within_limits_is_discarded() -> None:
    h = ReplanHarness(t0_s=10.0)
    old = _cruise(h)
    h.measured = VehicleState(t_s=10.0, p=np.array(old.at(10.0)[0]), v=np.array(old.at(10.0)[1]), a=np.zeros(3))
    h.worker.plans.append(_late_by(h, 1.5, 2.0))  # 3 m/s² of acceleration apart by now
    assert not await h.loop.replan_once()
    assert h.streamer.source is old and h.loop.flown is None
    (late,) = [t for t in h.events() if "late" in t]
    assert "cannot be blended within limits" in late and late.endswith("discarded")


async def test_a_diverged_vehicle_is_re_anchored_without_a_jump() -> None:
    h = ReplanHarness(t0_s=10.0)
    old = _cruise(h)
    # A gust pushed the vehicle 8 m west of the command and it drifts west at 2 m/s.
    p_cmd, v_cmd, _ = old.at(10.0)
    west = np.array([0.0, -1.0, 0.0])
    h.measured = VehicleState(t_s=10.0, p=np.array(p_cmd) + 8.0 * west, v=np.array(v_cmd) + 2.0 * west, a=np.zeros(3))
    h.worker.plans.append(_late_by(h, -0.05, 0.0))
    assert await h.loop.replan_once()
    start = h.worker.starts[0]
    lead = start.t_s - 10.0
    # The plan starts where the vehicle will be, with the commanded velocity: the blend closes a gap in position.
    assert np.allclose(start.p, h.measured.p + h.measured.v * lead) and np.allclose(start.v, v_cmd)
    assert any(t.startswith("tracking error 8.0 m: replanning from the measured position") for t in h.events())
    src = h.streamer.source
    assert src is not None
    ts, states = _stream(src, 10.0, start.t_s + 20.0)
    assert float(np.max(_step_m(ts, states))) < 0.01  # the old 8 m step is gone
    assert float(np.max(np.linalg.norm(states[:, 2], axis=1))) <= (1 + LIMITS.accel_fraction) * LIMITS.a_max_mps2
    jerk = np.linalg.norm(np.diff(states[:, 2], axis=0), axis=1) / DT_S
    assert float(np.max(jerk)) <= LIMITS.jerk_fraction * LIMITS.jerk_mps3 * 1.01
    # ... and the command ends on the plan from the vehicle.
    off = active_offset(src, start.t_s)
    assert off is not None and math.isclose(np.linalg.norm(off.e0), 8.0 + 2.0 * lead, rel_tol=1e-6)
    assert np.linalg.norm(off.e1) < 1e-9 and np.linalg.norm(off.e2) < 1e-9
    assert np.allclose(_state(src, off.end_s), _state(h.loop.flown.source, off.end_s), atol=1e-9)


async def test_a_re_anchor_blend_is_continued_not_restarted_by_the_next_replan() -> None:
    h = ReplanHarness(t0_s=10.0)
    old = _cruise(h)
    p_cmd, v_cmd, _ = old.at(10.0)
    h.measured = VehicleState(t_s=10.0, p=np.array(p_cmd) - np.array([0.0, 8.0, 0.0]), v=np.array(v_cmd), a=np.zeros(3))
    h.worker.plans.append(_late_by(h, -0.05, 0.0))
    assert await h.loop.replan_once()
    first = active_offset(h.streamer.source, h.clock.t + 0.5)  # type: ignore[arg-type]
    assert first is not None
    # One second later the vehicle flies the plan from where it was (it follows the reference, not the blend):
    # the next replan starts from the reference, and the running blend goes on exactly as before.
    h.clock.t = 11.0
    ref = reference_at(h.streamer.source, 11.0)  # type: ignore[arg-type]
    p, v, _ = ref.at(11.0)
    assert float(np.linalg.norm(np.array(p) - h.measured.p - h.measured.v)) < REANCHOR_ERROR_M
    h.measured = VehicleState(t_s=11.0, p=np.array(p), v=np.array(v), a=np.zeros(3))
    before = h.streamer.source
    h.worker.plans.append(_late_by(h, -0.05, 0.0))
    assert await h.loop.replan_once()
    assert len([t for t in h.events() if t.startswith("tracking error")]) == 1
    after = h.streamer.source
    for t in np.linspace(h.worker.starts[1].t_s, first.end_s + 1.0, 50):
        assert np.allclose(_state(after, float(t)), _state(before, float(t)), atol=1e-6)  # type: ignore[arg-type]


async def test_a_stale_measurement_is_moved_forward_by_its_age_and_is_no_divergence() -> None:
    h = ReplanHarness(t0_s=10.0)
    old = _cruise(h)
    # The latest LOCAL_POSITION_NED is 1.5 s old (a busy link): taken as of now, it lies 15 m behind the command.
    p_then, v_then, _ = old.at(8.5)
    h.measured = VehicleState(t_s=8.5, p=np.array(p_then), v=np.array(v_then), a=np.zeros(3))
    h.measured_age_s = 1.5
    h.worker.plans.append(_late_by(h, -0.05, 0.0))
    assert await h.loop.replan_once()
    assert not [t for t in h.events() if t.startswith("tracking error")]
    start = h.worker.starts[0]
    assert np.allclose(start.p, old.at(start.t_s)[0])  # planned on from the command, no re-anchor


async def test_a_second_re_anchor_during_the_first_blend_closes_the_rest_in_position_only() -> None:
    h = ReplanHarness(t0_s=10.0)
    old = _cruise(h)
    p_cmd, v_cmd, _ = old.at(10.0)
    h.measured = VehicleState(t_s=10.0, p=np.array(p_cmd) - np.array([0.0, 8.0, 0.0]), v=np.array(v_cmd),
                              a=np.zeros(3))
    h.worker.plans.append(_late_by(h, -0.05, 0.0))
    assert await h.loop.replan_once()
    first = h.streamer.source
    assert first is not None
    # Two seconds on, the vehicle is still (or again) 6 m east of the reference: re-anchor once more.
    h.clock.t = 12.0
    p_ref, v_ref, _ = reference_at(first, 12.0).at(12.0)
    h.measured = VehicleState(t_s=12.0, p=np.array(p_ref) + np.array([0.0, 6.0, 0.0]), v=np.array(v_ref),
                              a=np.zeros(3))
    h.worker.plans.append(_late_by(h, -0.05, 0.0))
    assert await h.loop.replan_once()
    assert len([t for t in h.events() if t.startswith("tracking error")]) == 2
    switch = h.worker.starts[1].t_s
    off = active_offset(h.streamer.source, switch)  # type: ignore[arg-type]
    assert off is not None and off.t0_s == switch
    assert np.linalg.norm(off.e1) < 1e-9 and np.linalg.norm(off.e2) < 1e-9  # the command's v, a carried on
    ts, states = _stream(HandoverSource(first, h.streamer.source, switch), 11.0, off.end_s + 1.0)  # type: ignore[arg-type]
    assert float(np.max(_step_m(ts, states))) < 0.01
    assert float(np.max(np.linalg.norm(states[:, 2], axis=1))) <= (1 + LIMITS.accel_fraction) * LIMITS.a_max_mps2


async def test_after_a_guard_stop_the_next_plan_starts_from_the_held_state() -> None:
    h = ReplanHarness(t0_s=10.0)
    h.streamer.source = HoldSource((100.0, 5.0, 30.0))  # the streamer's own stop where the vehicle was
    h.measured = VehicleState(t_s=10.0, p=np.array([102.5, 5.0, 30.0]), v=np.array([1.0, 0.0, 0.0]),
                              a=np.zeros(3))  # overshooting a little
    h.worker.plans.append(_late_by(h, -0.05, 0.0))
    assert await h.loop.replan_once()
    start = h.worker.starts[0]
    assert start.p.tolist() == [100.0, 5.0, 30.0] and not start.v.any() and not start.a.any()
    assert not [t for t in h.events() if t.startswith("tracking error")]
    # Far past it (a fast vehicle stopped hard): the plan starts where the vehicle is, at rest as commanded, and
    # the command moves there without a step.
    h.streamer.source = HoldSource((100.0, 5.0, 30.0))
    h.clock.t = 12.0
    h.measured = VehicleState(t_s=12.0, p=np.array([110.0, 5.0, 30.0]), v=np.zeros(3), a=np.zeros(3))
    h.worker.plans.append(_late_by(h, -0.05, 0.0))
    assert await h.loop.replan_once()
    start = h.worker.starts[1]
    assert start.p.tolist() == [110.0, 5.0, 30.0] and not start.v.any()
    src = h.streamer.source
    assert src is not None
    ts, states = _stream(HandoverSource(HoldSource((100.0, 5.0, 30.0)), src, start.t_s), 12.0, start.t_s + 15.0)
    assert float(np.max(_step_m(ts, states))) < 0.01
    assert np.allclose(states[-1, 0], [110.0, 5.0, 30.0], atol=1e-6)


@pytest.mark.parametrize("where", ["commanded", "measured"])
async def test_a_replan_never_starts_outside_the_height_band(where: str) -> None:
    """Every slot of a plan, its start too, must lie in [h_min, h_max] (26f), and the start is the one slot the
    planner cannot move: asked from a command a little under h_min (the guard's tolerance) or from a vehicle
    well under it (after a fall-back), every replan was infeasible for the rest of the flight. The start is
    brought into the band; the blend from the command covers the difference."""
    h = ReplanHarness()
    h_min = MISSION.vehicle.h_min_m
    low = h_min - 0.14
    start = VehicleState(t_s=0.0, p=np.array([0.0, 0.0, low]), v=np.array([10.0, 0.0, 0.0]), a=np.zeros(3))
    h.streamer.source = spline_source(jerk_plan(start, np.zeros((40, 3))))
    here = h.streamer.source.at(10.0)[0]
    vehicle = (here[0], here[1], low) if where == "commanded" else (here[0] - 2.0 * REANCHOR_ERROR_M, here[1], 7.0)
    h.measured = VehicleState(t_s=10.0, p=np.array(vehicle), v=np.array([10.0, 0.0, 0.0]), a=np.zeros(3))
    h.worker.plans.append(lambda s: plan_result(jerk_plan(s, np.zeros((20, 3)))))
    await h.loop.replan_once()
    (asked,) = h.worker.starts
    assert asked.p[2] == pytest.approx(h_min)
    assert ("tracking error" in " ".join(h.events())) is (where == "measured")


async def test_a_blend_that_would_take_the_command_out_of_the_height_band_is_discarded() -> None:
    """Both plans keep h >= h_min, but their blend need not: from a vehicle 6 m above a command at h_min, the new plan
    descends to h_min while the offset (old − new, 6 m down at the switch) has not decayed yet. Adopted, the command
    sank ~2 m under h_min, the guard stopped it there, and (held outside the band) the flight never went on."""
    h = ReplanHarness()
    h_min = MISSION.vehicle.h_min_m
    cruise = VehicleState(t_s=0.0, p=np.array([0.0, 0.0, h_min + 0.1]), v=np.array([10.0, 0.0, 0.0]), a=np.zeros(3))
    old = spline_source(jerk_plan(cruise, np.zeros((40, 3))))
    h.streamer.source = old
    here = old.at(10.0)[0]
    h.measured = VehicleState(t_s=10.0, p=np.array([here[0], here[1], here[2] + 6.0]), v=np.array([10.0, 0.0, 0.0]),
                              a=np.zeros(3))
    down = np.zeros((20, 3))
    down[:4, 2] = [-3.0, 3.0, 3.0, -3.0]  # 6 m down in 4 s, at rest vertically after it (a <= 3 m/s^2)

    def plan(s: VehicleState):  # type: ignore[no-untyped-def]
        return plan_result(jerk_plan(s, down))

    h.worker.plans.append(plan)
    assert await h.loop.replan_once() is False
    assert h.streamer.source is old
    assert any("height band" in e and "discarded" in e for e in h.events()), h.events()


async def test_a_take_off_leg_being_replaced_is_not_held_to_the_height_band() -> None:
    """The climb is below h_min by design: the blend from it into the first plan may be too. Checked against the
    band, the plan taking over a climb was discarded and the take-off timed out on the ground."""
    h = ReplanHarness()
    climb = VehicleState(t_s=0.0, p=np.array([0.0, 0.0, 0.0]), v=np.array([0.0, 0.0, 0.5]), a=np.zeros(3))
    tr = jerk_plan(climb, np.zeros((40, 3)))
    old = SplineSource(UniformBSpline.from_states(tr.p, tr.v, tr.a, float(tr.t_s[0]), tr.slot_s), near_ground_ok=True)
    h.streamer.source = old
    here = old.at(10.0)[0]  # 5 m up, climbing: under h_min
    h.measured = VehicleState(t_s=10.0, p=np.array([here[0], here[1], here[2] + 6.0]), v=np.array([0.0, 0.0, 0.5]),
                              a=np.zeros(3))
    h.worker.plans.append(lambda s: plan_result(jerk_plan(s, np.zeros((20, 3)))))
    assert await h.loop.replan_once() is True
    assert h.streamer.source is not old
