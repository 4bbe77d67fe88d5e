"""How old the flown plan is and how far ahead it is verified: the stall event, the verified stop (never past
``verified_until_s``), and the status fields (fake clock, scripted planner, no sockets)."""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
from collections.abc import Callable
from types import SimpleNamespace

import numpy as np

from companion.ground.payloads import encode_status
from companion.planning.types import PlanResult, VehicleState
from companion.runtime.autopilot import sleep_until
from companion.runtime.control import FlightControl
from companion.runtime.phases import EventLog, Phase
from companion.runtime.replan_loop import verified_until_s
from companion.runtime.sensors import SensorService
from companion.runtime.sources import BlendLimits, SetpointSource, SplineSource, StopSource, Vec3, stop_duration_s
from companion.runtime.status import FlightStatus, StatusReporter
from tests.support.replan_harness import MISSION, ReplanHarness, jerk_plan, plan_result, spline_source

LIMITS = BlendLimits.of(MISSION.vehicle.a_max_mps2, MISSION.planner.slot_s, MISSION.vehicle.safe_distance_m)
DT_S = 1.0 / MISSION.planner.setpoint_hz
A_CAP = (1 + LIMITS.accel_fraction) * LIMITS.a_max_mps2


def _cruise_start(t_s: float) -> VehicleState:
    return VehicleState(t_s=t_s, p=np.array([0.0, 0.0, 30.0]), v=np.array([20.0, 0.0, 0.0]), a=np.zeros(3))


def _answer(h: ReplanHarness, jerks: np.ndarray, **fields: float) -> Callable[[VehicleState], PlanResult]:
    """A planner answering on time (0.1 s before the plan's start) with the jerks from the start it was given;
    ``fields`` are offsets from the plan's start for the plan's own fields (``verified_until_s``)."""

    def plan(start: VehicleState) -> PlanResult:
        h.clock.t = start.t_s - 0.1
        return plan_result(jerk_plan(start, jerks), **{k: start.t_s + v for k, v in fields.items()})

    return plan


def _at_rest(h: ReplanHarness, t_s: float) -> None:
    h.measured = VehicleState(t_s=t_s, p=np.array([0.0, 0.0, 30.0]), v=np.zeros(3), a=np.zeros(3))


def _turning(slots: int) -> np.ndarray:
    """Jerks of a plan that swings east and back while flying north (it does not end at rest)."""
    j = np.zeros((slots, 3))
    j[2:4, 1], j[4:8, 1], j[8:10, 1] = 0.5, -0.5, 0.5
    return j


# -- plan age ------------------------------------------------------------------------------------------------


async def test_no_adopted_replan_for_three_seconds_is_one_event_and_resuming_is_another() -> None:
    h = ReplanHarness(t0_s=10.0)
    _at_rest(h, 10.0)
    h.loop.check(10.0)  # replanning allowed from now; no plan yet
    h.loop.check(12.9)
    assert h.events() == [] and h.loop.plan_age_s() is None and h.loop.verified_until_s is None
    h.loop.check(13.2)
    h.loop.check(14.0)
    assert h.events() == ["no replan adopted for 3.2 s"]
    h.clock.t = 15.1
    h.worker.plans.append(_answer(h, np.zeros((20, 3))))
    assert await h.loop.replan_once()
    adopted = h.clock.t
    assert h.events()[-1] == f"replanning resumed: a plan adopted after {adopted - 10.0:.1f} s without one"
    # From the adoption on, the plan's age runs and the stall is judged from it.
    h.clock.t = adopted + 2.5
    assert h.loop.plan_age_s() is not None and math.isclose(h.loop.plan_age_s() or 0.0, 2.5)
    h.loop.check(adopted + 2.5)
    assert len(h.events()) == 2
    h.loop.check(adopted + 3.5)
    verified = h.loop.verified_until_s
    assert verified is not None and verified == h.loop.flown.start_s + 20.0  # type: ignore[union-attr]
    assert h.events()[-1] == f"no replan adopted for 3.5 s; trajectory verified until t={verified:.1f} s"


async def test_the_running_loop_watches_the_plan_age_by_itself() -> None:
    h = ReplanHarness(t0_s=10.0)  # no measured state: every replan returns at once without a plan
    task = asyncio.create_task(h.loop.run())
    try:
        await asyncio.sleep(0.25)  # the watch has seen replanning allowed from t = 10 s
        h.clock.t = 13.5
        await sleep_until(lambda: bool(h.events()), 2.0, poll_s=0.01)
    finally:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task
    assert h.events() == ["no replan adopted for 3.5 s"]


def test_no_stall_is_reported_while_replanning_is_not_allowed() -> None:
    h = ReplanHarness(t0_s=10.0)
    h.loop.check(10.0)
    h.control.enter(Phase.HOLD, "telemetry lost")
    for t in (12.0, 20.0, 40.0):
        h.loop.check(t)
    assert h.events() == []
    h.control.enter(Phase.TRANSIT, "resuming")
    h.loop.check(41.0)
    h.loop.check(43.9)
    assert h.events() == []  # counted from the resume, not from the last plan before the hold
    h.loop.check(44.1)
    assert h.events() == ["no replan adopted for 3.1 s"]


# -- the verified horizon ------------------------------------------------------------------------------------


def test_the_verified_field_is_read_and_never_trusted_beyond_the_trajectory() -> None:
    tr = jerk_plan(_cruise_start(5.0), np.zeros((10, 3)))
    assert verified_until_s(plan_result(tr)) == 15.0
    assert verified_until_s(plan_result(tr, verified_until_s=9.5)) == 9.5
    assert verified_until_s(plan_result(tr, verified_until_s=99.0)) == 15.0  # never beyond what exists
    assert verified_until_s(plan_result(tr, verified_until_s=math.nan)) == 5.0  # nonsense: nothing verified


class _Recording:
    """A path source that remembers the latest time it was evaluated at."""

    def __init__(self, path: SetpointSource) -> None:
        self.path = path
        self.latest_s = -math.inf

    @property
    def near_ground_ok(self) -> bool:
        return False

    def at(self, t_s: float) -> tuple[Vec3, Vec3, Vec3]:
        self.latest_s = max(self.latest_s, t_s)
        return self.path.at(t_s)


def test_a_stop_brakes_along_the_path_to_rest_within_limits_and_never_looks_past_its_end() -> None:
    tr = jerk_plan(_cruise_start(0.0), _turning(30))
    path = _Recording(spline_source(tr))
    duration = stop_duration_s(20.0 + LIMITS.a_max_mps2 / 2, LIMITS)
    stop = StopSource(path, 12.0, duration)
    ts = np.arange(0.0, stop.end_s + 30.0, DT_S)
    states = np.array([np.array(stop.at(float(t))) for t in ts])
    assert path.latest_s <= stop.path_end_s + 1e-12
    p, v, a = states[:, 0], states[:, 1], states[:, 2]
    step = np.linalg.norm(p[1:] - p[:-1] - 0.5 * (v[1:] + v[:-1]) * DT_S, axis=1)
    assert float(np.max(step)) < 0.01
    assert float(np.max(np.linalg.norm(a, axis=1))) <= A_CAP
    # At rest from the stop's end on, at the path's point where the stop ends.
    after = ts >= stop.end_s
    assert np.all(v[after] == 0.0) and np.all(a[after] == 0.0)
    assert np.allclose(p[after], path.path.at(stop.path_end_s)[0])
    # Every commanded position is a point of the planned path (the slowed stop follows it).
    dense = np.array([path.path.at(float(t))[0] for t in np.arange(0.0, stop.path_end_s + 1e-9, 1e-3)])
    for q in p[::10]:
        assert float(np.min(np.linalg.norm(dense - q, axis=1))) < 0.02


def test_a_stop_from_a_straight_cruise_only_slows_and_uses_half_its_duration_of_plan_time() -> None:
    path = spline_source(jerk_plan(_cruise_start(0.0), np.zeros((40, 3))))
    duration = stop_duration_s(20.0, LIMITS)
    stop = StopSource(path, 10.0, duration)
    ts = np.arange(10.0, stop.end_s + 1.0, DT_S)
    speed = np.array([np.linalg.norm(stop.at(float(t))[1]) for t in ts])
    assert float(np.max(np.diff(speed))) <= 1e-9 and speed[0] == 20.0 and speed[-1] == 0.0
    assert math.isclose(stop.at(stop.end_s)[0][0], 20.0 * (10.0 + duration / 2), rel_tol=1e-9)
    # Its duration is the shortest for which a plan at a_max braking at full speed stays within the margin:
    # max over u of a_max·(1 − S)² + V·6u(1 − u)/T_b is (1 + margin)·a_max.
    u = np.linspace(0.0, 1.0, 100001)
    worst = LIMITS.a_max_mps2 * (1 - (3 * u**2 - 2 * u**3)) ** 2 + 20.0 * 6 * u * (1 - u) / duration
    assert A_CAP * 0.995 <= float(np.max(worst)) <= A_CAP


async def test_a_plan_not_ending_at_rest_is_flown_as_a_verified_stop_and_said_when_it_begins() -> None:
    h = ReplanHarness(t0_s=10.0)
    h.streamer.source = spline_source(jerk_plan(_cruise_start(0.0), np.zeros((40, 3))))
    p, v, _ = h.streamer.source.at(10.0)
    h.measured = VehicleState(t_s=10.0, p=np.array(p), v=np.array(v), a=np.zeros(3))
    h.worker.plans.append(_answer(h, _turning(30), verified_until_s=20.0))
    assert await h.loop.replan_once()
    flown = h.loop.flown
    assert flown is not None and isinstance(flown.source, StopSource)
    verified = flown.verified_until_s
    assert verified == flown.start_s + 20.0 and flown.stop_start_s == flown.source.start_s
    assert flown.source.path_end_s <= verified + 1e-9 and flown.source.start_s > flown.start_s
    # No new plan comes: the stream brakes on the path and holds at rest inside the verified part.
    src = h.streamer.source
    assert src is not None
    end = src.at(verified + 60.0)
    assert end[1] == (0.0, 0.0, 0.0) and end[2] == (0.0, 0.0, 0.0)
    assert end[0] == flown.source.path.at(flown.source.path_end_s)[0]
    h.loop.check(flown.source.start_s - 0.05)
    assert not [t for t in h.events() if "verified horizon" in t]
    h.loop.check(flown.source.start_s + 0.05)
    h.loop.check(flown.source.start_s + 1.0)
    assert [t for t in h.events() if "verified horizon" in t] == [
        f"verified horizon ends at t={verified:.1f} s: stopping along the planned path"]


async def test_a_plan_ending_at_rest_inside_its_verified_part_holds_its_own_end() -> None:
    h = ReplanHarness(t0_s=10.0)
    _at_rest(h, 10.0)
    jerks = np.zeros((12, 3))
    jerks[0, 0], jerks[1:3, 0], jerks[3, 0] = 1.0, -1.0, 1.0  # rest to rest, 1 m/s² at most
    h.worker.plans.append(_answer(h, jerks))
    assert await h.loop.replan_once()
    flown = h.loop.flown
    assert flown is not None and isinstance(flown.source, SplineSource) and flown.stop_start_s is None
    p_end, v_end, a_end = flown.source.at(flown.verified_until_s + 30.0)
    assert v_end == (0.0, 0.0, 0.0) and a_end == (0.0, 0.0, 0.0)
    assert np.allclose(p_end, flown.source.at(flown.verified_until_s)[0])


async def test_a_plan_verified_too_briefly_to_stop_within_limits_is_not_flown() -> None:
    h = ReplanHarness(t0_s=10.0)
    old = spline_source(jerk_plan(_cruise_start(0.0), np.zeros((40, 3))))
    h.streamer.source = old
    p, v, _ = old.at(10.0)
    h.measured = VehicleState(t_s=10.0, p=np.array(p), v=np.array(v), a=np.zeros(3))
    h.worker.plans.append(_answer(h, np.zeros((30, 3)), verified_until_s=1.0))  # 20 m/s, verified for 1 s
    assert not await h.loop.replan_once()
    assert h.streamer.source is old and h.loop.flown is None
    assert h.events()[-1] == ("plan verified for only 1.0 s: too short to stop within limits; "
                              "keeping the last trajectory")


# -- the status ----------------------------------------------------------------------------------------------


def test_the_status_carries_the_plan_age_and_the_verified_end() -> None:
    events = EventLog(lambda: 0.0)
    reporter = StatusReporter(
        MISSION, clock=lambda: 30.0, control=FlightControl(events), view=SimpleNamespace(measured_state=lambda: None),
        sensors=SensorService(MISSION, events), jammers=SimpleNamespace(planner_estimates=lambda t_s: []),
        last_solve_ms=lambda: 2.0, plan_age_s=lambda: 3.456, verified_until_s=lambda: 61.234)  # type: ignore[arg-type]
    st = reporter.status()
    assert st.plan_age_s == 3.46 and st.verified_until_s == 61.23
    assert "(plan 3.5 s old)" in reporter.progress_line()
    doc = json.loads(encode_status(st.snapshot({}), vehicle="1", seq=0, sent_s=0.0))
    assert doc["plan_age_s"] == 3.46 and doc["verified_until_s"] == 61.23
    # Before the first plan the fields are absent: the status document is the one the ground always had.
    none = FlightStatus(phase=Phase.TRANSIT, mission="m", t_s=1.0, position_m=None, velocity_mps=None, sensors=(),
                        jammers=(), solve_ms=None)
    doc = json.loads(encode_status(none.snapshot({}), vehicle="1", seq=0, sent_s=0.0))
    assert "plan_age_s" not in doc and "verified_until_s" not in doc


def test_first_replan_lead_covers_the_budget_at_the_clock_rate() -> None:
    """Before any replan came back, the lead still covers a replan's budget at a sped-up clock.

    (At speed-up 10 the first replan in the air came back 61 ms of wall time after it was sent, 0.6 s of
    vehicle time, against a 0.25 s lead: late and discarded.)
    """
    from companion.runtime.replan_loop import REPLAN_LEAD_MAX_S, REPLAN_LEAD_S

    h = ReplanHarness()
    h.clock.rate = 10.0
    lead = h.loop.replan_lead_s()
    assert lead >= 1.5 * h.loop.budget_ms() / 1e3 * h.clock.rate - 1e-9
    assert REPLAN_LEAD_S < lead <= REPLAN_LEAD_MAX_S
    h.clock.rate = 1.0
    assert h.loop.replan_lead_s() >= REPLAN_LEAD_S
