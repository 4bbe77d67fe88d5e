"""Receding-horizon replanning: request a plan, adopt it, hand the setpoint stream over to it without a jump.

Algorithm 5 (docs/paper-corrections.md, Algorithm 5): while ‖p − goal‖ > ζ, replan at
``planner.replan_hz`` from the current state and the data still missing.

* **Start state.** A replan starts a lead ahead (so the new spline is ready before it
  starts; the lead grows with the measured latency) from the state of the *reference*
  being flown then — the verified trajectory under any blend still running
  (:func:`~companion.runtime.sources.reference_at`). When the vehicle has really diverged
  from it (more than ``REANCHOR_ERROR_M``: a gust, a GPS glitch, a guard stop it overshot)
  the replan starts from the measured state instead. Either way the start lies within
  v_max and a_max, which the exact check demands of every slot.
* **Handover.** At the switch — the plan's start, or now for a plan that arrived after its
  start — the command continues in position, velocity and acceleration: a plan that does
  not start exactly in the commanded state (late, re-anchored, or replacing a running
  blend) is blended in (:class:`~companion.runtime.sources.BlendSource`, a quintic offset
  within a margin of a_max and of the jerk limit). Only a plan that cannot be blended
  within those limits is discarded.
* **Verified horizon.** Each adopted plan is flown only up to ``verified_until_s`` (what
  the exact check verified): if it does not end at rest inside that part it is flown as a
  :class:`~companion.runtime.sources.StopSource` that brakes to rest along the planned path
  before the verified part ends, so without a new plan the vehicle holds at a verified state.
* **First plan.** The vehicle hovers where the climb ended and nothing is flown yet, so the
  first plan is the whole mission
  (:meth:`~companion.runtime.planner_worker.PlannerWorker.plan_ahead`, compressed towards
  minimum time) within a budget of its own, longer than a replan's (:meth:`ReplanLoop.first_budget_ms`), started
  twice that ahead; the replans start warm from it and keep its timing. A climb flown as a setpoint
  spline (:meth:`ReplanLoop.expect_climb`) ends at rest exactly where and when its spline says: the
  first plan is then asked during the climb, to start at its end (:meth:`ReplanLoop.climb_ahead`), so
  the vehicle does not hover for it and the plan has the time the climb leaves. When an SN that the
  flown plan left out (no corridor then) is taken back, the next plan is the whole mission again, from
  the reference a first plan's lead ahead, so the flight does not keep a timing made without it.
* **Pacing.** A replan's budget is half a replan period of wall time at the vehicle clock's measured rate (at
  most DEFAULT_BUDGET_MS): a sped-up simulation leaves the planner K times less. When replans run out of it
  without a verified plan (a machine that cannot keep the clock), the budget is doubled, up to
  DEFAULT_BUDGET_MS, and the lead follows the longer latency: the loop replans less often rather than not at
  all. After BUDGET_CALM_REPLANS replans in a row that converged within it, the budget is halved again. Each
  change is an event; the planner log has every replan's budget and lead.
* **Plan age.** The loop knows when it last adopted a plan; no adopted replan for
  :attr:`ReplanLoop.stall_after_s` while replanning is allowed is an event, and so is the
  first adoption after it.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import math
from dataclasses import dataclass

import numpy as np

from companion.planning.bspline import UniformBSpline
from companion.planning.budget import DEFAULT_BUDGET_MS
from companion.planning.reasons import BudgetExhausted
from companion.planning.types import PlanResult, Trajectory, VehicleState
from companion.runtime.clock import VehicleClock
from companion.runtime.control import FlightControl
from companion.runtime.guard import HEIGHT_TOLERANCE_M
from companion.runtime.jammers import JammerService
from companion.runtime.phases import Phase
from companion.runtime.planner_log import PlannerLog, ReplanPacing
from companion.runtime.planner_worker import PlannerWorker, ReplanFailure
from companion.runtime.sensors import SensorService
from companion.runtime.setpoints import SetpointStreamer
from companion.runtime.sources import (
    BlendLimits,
    BlendSource,
    HandoverSource,
    SetpointSource,
    SplineSource,
    StopSource,
    Unblendable,
    active_offset,
    blend_duration_s,
    height_range_m,
    offsets_between,
    reference_at,
    stop_duration_s,
)
from companion.runtime.telemetry_view import TelemetryView
from uavdc.mission import Mission

__all__ = [
    "AHEAD_CLIMB_SHARE",
    "REANCHOR_ERROR_M",
    "REPLAN_LEAD_MAX_S",
    "REPLAN_LEAD_S",
    "STALL_AFTER_S",
    "ClimbAhead",
    "FlownPlan",
    "ReplanLoop",
    "verified_until_s",
]

# Replans start from the commanded state this far ahead (vehicle s), so the new spline is ready before
# it starts; the lead grows with the measured replan latency (a slow machine or a sped-up SITL).
REPLAN_LEAD_S = 0.25
REPLAN_LEAD_MAX_S = 3.0
BUDGET_PERIOD_SHARE = 0.5  # of a replan period (wall time): the planner's budget per replan
BUDGET_CALM_REPLANS = 10  # replans converged in a row within a raised budget before it is halved again
LEAD_LATENCY_FACTOR = 1.5  # the lead: this times the recent worst latency
# A replan's latency over its budget (the iteration that runs past it, the transfer): a raised budget stays short
# enough that its lead fits in REPLAN_LEAD_MAX_S.
BUDGET_OVERRUN = 1.25
SOLVE_MS_KEPT = 1000  # recent replan solve times kept for status (the planner log has them all)
# Beyond this distance between the vehicle and the reference it flies, the replan starts from the measured state.
REANCHOR_ERROR_M = 4.0
# No adopted replan for this long (vehicle s; at least three replan periods) while replanning is allowed: an event.
STALL_AFTER_S = 3.0
# A measured state is moved forward by its age at its velocity up to this age (vehicle s); an older stamp is not
# trusted (the vehicle clock resynchronises on a jump of 5 s x the speed-up).
MEASURED_AGE_MAX_S = 5.0
WATCH_PERIOD_S = 0.1  # vehicle s between checks of the plan's age and of its verified horizon
SETTLE_POLL_S = 0.05  # vehicle s between looks at an unsettled clock (companion.runtime.clock) before replanning
SETTLE_WAIT_MAX_S, SETTLE_WAIT_STEP_S = 0.5, 0.005  # wall s: how long a finished replan waits for it, and how often
# The first plan (the whole mission, without a replan's budget) has AHEAD_BUDGET_MS of wall time, no more than
# AHEAD_LEAD_MAX_S / AHEAD_LEAD_FACTOR of vehicle time at a sped-up clock; it starts AHEAD_LEAD_FACTOR times its
# budget ahead, from a state this slow (the hover after the climb).
AHEAD_BUDGET_MS = 1000.0
AHEAD_LEAD_FACTOR = 2.0
AHEAD_LEAD_MAX_S = 3.0
AHEAD_AT_REST_MPS = 1.0  # as the climb counts as done (Sequencer._climbed)
# A first plan asked during a setpoint climb is asked once this share of the climb is flown at the earliest
# (the jammer estimate improves with every bearing the climb brings), with at least the hover's budget.
AHEAD_CLIMB_SHARE = 0.5
AHEAD_TRIES = 2  # a first plan that came back too late to join the hold is asked for once more
AHEAD_RETURNS = 3  # an SN taken back asks the whole mission again (from the moving reference), this often at most
# A plan's last state counts as at rest below these (m/s, m/s²): its spline then ends in a verified hold.
AT_REST = (1e-3, 1e-3)


def verified_until_s(res: PlanResult) -> float:
    """Vehicle time up to which the exact check verified ``res`` (the planner's bounded head), never beyond
    the trajectory's end; a non-finite value counts as the trajectory's start (nothing verified)."""
    end = float(res.trajectory.t_s[-1])
    field = float(res.verified_until_s)
    return min(field, end) if math.isfinite(field) else float(res.trajectory.t_s[0])


@dataclass(frozen=True, slots=True)
class FlownPlan:
    """An adopted plan as it is flown: adopted at ``adopted_s``, verified to ``verified_until_s``, braking from
    ``stop_start_s`` (None: it ends at rest inside its verified part and holds its own end)."""

    plan_id: int
    adopted_s: float
    start_s: float
    verified_until_s: float
    stop_start_s: float | None
    source: SetpointSource


@dataclass(frozen=True, slots=True)
class ClimbAhead:
    """When the first plan of a setpoint climb is asked (``ask_s``), where it starts (the climb's end position,
    at rest, at ``start_s``; vehicle s) and its budget (wall ms)."""

    ask_s: float
    start_s: float
    budget_ms: float


@dataclass(frozen=True, slots=True)
class _Refused:
    """Why a feasible plan is not flown (said in an event)."""

    reason: str


class ReplanLoop:
    """Replans while the control machine allows it (:attr:`FlightControl.may_replan`), and on request."""

    def __init__(self, mission: Mission, *, clock: VehicleClock, control: FlightControl, view: TelemetryView,
                 sensors: SensorService, jammers: JammerService, worker: PlannerWorker,
                 streamer: SetpointStreamer, planner_log: PlannerLog) -> None:
        self._mission = mission
        self._clock = clock
        self._control = control
        self._events = control.events  # the flight's record
        self._view = view
        self._sensors = sensors
        self._jammers = jammers
        self._worker = worker
        self._streamer = streamer
        self._log = planner_log
        self._now = asyncio.Event()
        self._latency_wall_s: list[float] = []
        self._ahead_asked = 0  # times the first plan was asked for (again when the first was not flown)
        self._unflown = False  # the last feasible plan was not adopted: the planner must not warm-start from it
        self._climb: UniformBSpline | None = None  # the setpoint climb being flown, until its first plan is asked
        self._ahead_again = False  # an SN the flown plan left out is back: the next plan is the whole mission
        self._returns = 0  # SNs taken back so far (each asks the whole mission again, AHEAD_RETURNS at most)
        self._asked_bits: np.ndarray | None = None  # the data the last request asked of each SN
        veh = mission.vehicle
        self.limits = BlendLimits.of(veh.a_max_mps2, mission.planner.slot_s, veh.safe_distance_m)
        self.stall_after_s = max(STALL_AFTER_S, 3.0 / mission.planner.replan_hz)
        self.last_plan: PlanResult | None = None
        self.flown: FlownPlan | None = None
        self.plan_id = 0
        self.replans = 0
        self.replans_failed = 0
        self.solve_ms: collections.deque[float] = collections.deque(maxlen=SOLVE_MS_KEPT)
        self._allowed_since: float | None = None  # vehicle s since replanning is allowed (None: not now)
        self._stalled_since: float | None = None  # the stall event was emitted: adoptions counted from here
        self._stop_announced: int | None = None  # plan_id whose verified stop was announced
        self._budget_boost = 1.0  # the budget's multiple of its share of the period (raised when it runs out)
        self._calm = 0  # replans in a row converged within the raised budget

    @property
    def last_solve_ms(self) -> float | None:
        return self.solve_ms[-1] if self.solve_ms else None

    def plan_age_s(self) -> float | None:
        """Vehicle seconds since the last adopted replan (None before the first)."""
        return None if self.flown is None else self._clock.now() - self.flown.adopted_s

    @property
    def verified_until_s(self) -> float | None:
        """Where the flown plan's verified part ends (vehicle s; None before the first plan)."""
        return None if self.flown is None else self.flown.verified_until_s

    async def retarget(self, mission: Mission) -> None:
        """Plan ``mission`` from now on (the same mission within lower limits: the vehicle flies slower than
        its envelope allowed), at once. The planner starts cold for it; the plans flown until then stay."""
        failed = await self._worker.retarget(mission)
        # A worker that died on the request has a successor with the new mission: it is in force either way.
        self._mission = mission
        if failed is not None:
            self._events.emit("planner", f"{failed.reason}; the new limits apply from the next worker")
        # The planner has no plan to start warm from: the next plan is the whole mission with the first plan's
        # lead and budget (as when an SN is back), not a bounded replan that would wait for a cold plan.
        self._ahead_again = True
        self.request_now()

    def request_now(self) -> None:
        """Replan at once rather than at the next period (the situation changed)."""
        self._now.set()

    def on_guard(self, reason: str) -> None:
        """The setpoint guard refused a setpoint (the streamer holds meanwhile): say so and replan."""
        self._events.emit("guard", f"setpoint refused ({reason}); holding")
        self.request_now()

    async def run(self) -> None:
        """The replan loop, with the watch of the plan's age and verified horizon beside it."""
        async with asyncio.TaskGroup() as tasks:
            tasks.create_task(self._watch(), name="replan-watch")
            await self._replan_forever()

    async def _replan_forever(self) -> None:
        period = 1.0 / self._mission.planner.replan_hz
        while True:
            # Cleared before the replan: a request made while it runs (a new set of SNs to serve) is served next.
            self._now.clear()
            wait_s = period
            try:
                if not self._clock.settled:
                    # After a freeze the clock is judging whether the vehicle paused with us: a start taken now
                    # would be an extrapolated time, and the divergence measured against it a false one.
                    wait_s = SETTLE_POLL_S
                elif self._control.may_replan:
                    await self.replan_once()
                elif (due := self.climb_ahead_due()) is not None:
                    if due.ask_s <= self._clock.now():
                        await self.climb_ahead(due)
                    else:
                        wait_s = min(period, due.ask_s - self._clock.now())
            except Exception as exc:  # planner trouble never ends the flight
                self.replans_failed += 1
                self._events.emit("replan", f"error {type(exc).__name__}: {exc}")
            with contextlib.suppress(TimeoutError):  # asyncio.timeout: wait_for may swallow a cancel (3.11)
                async with asyncio.timeout(self._clock.wall_s(wait_s)):
                    await self._now.wait()

    async def _watch(self) -> None:
        while True:
            await asyncio.sleep(self._clock.wall_s(WATCH_PERIOD_S))
            self.check(self._clock.now())

    def check(self, now: float) -> None:
        """The plan's age (a stall event) and its verified horizon (an event when the verified stop begins)."""
        if not self._control.may_replan:
            self._allowed_since = None  # a hold, a landing: nobody expects replans now
        else:
            if self._allowed_since is None:
                self._allowed_since = now
            since = self._allowed_since if self.flown is None else max(self._allowed_since, self.flown.adopted_s)
            if self._stalled_since is None and now - since > self.stall_after_s:
                self._stalled_since = since
                flown = self.flown
                where = "" if flown is None else f"; trajectory verified until t={flown.verified_until_s:.1f} s"
                self._events.emit("replan", f"no replan adopted for {now - since:.1f} s{where}")
        flown = self.flown
        if (flown is not None and flown.stop_start_s is not None and now >= flown.stop_start_s
                and self._stop_announced != flown.plan_id and self._flies(flown, now)):
            self._stop_announced = flown.plan_id
            self._events.emit("replan", f"verified horizon ends at t={flown.verified_until_s:.1f} s: "
                                        "stopping along the planned path")

    def _flies(self, flown: FlownPlan, t: float) -> bool:
        src = self._streamer.source
        return self._streamer.enabled and src is not None and reference_at(src, t) is flown.source

    async def warm_up(self) -> None:
        """Plan once from the take-off point, before take-off: the worker process starts, imports and builds
        its solver structures now, so the first real replan after take-off is a warm one."""
        st = self._view.measured_state()
        if st is None:
            return
        hover = VehicleState.at_rest([float(st.p[0]), float(st.p[1]), self._mission.takeoff_h_m], t_s=st.t_s)
        outcome = await self._worker.replan(hover, self._jammers.planner_estimates(st.t_s),
                                            self._sensors.planner_bits(), remember=False)
        ms = outcome.wall_ms if isinstance(outcome, ReplanFailure) else outcome.result.stats.ms
        self._events.emit("replan", f"planner warmed up ({ms:.0f} ms)")

    def budget_ms(self) -> float:
        """The planner's time budget per replan (wall ms): at most DEFAULT_BUDGET_MS and half a replan period
        at the vehicle clock's measured rate, so a sped-up or lagging simulation leaves the planner its share;
        times the boost that replans which ran out of it earned (see the module docstring, "Pacing")."""
        rate = self._clock.rate
        share_ms = BUDGET_PERIOD_SHARE * 1e3 / (self._mission.planner.replan_hz * rate)
        if self._budget_boost == 1.0:
            return min(DEFAULT_BUDGET_MS, share_ms)
        lead_fits_ms = 1e3 * REPLAN_LEAD_MAX_S / (LEAD_LATENCY_FACTOR * BUDGET_OVERRUN * rate)
        return min(DEFAULT_BUDGET_MS, max(share_ms, lead_fits_ms), share_ms * self._budget_boost)

    def _pace(self, res: PlanResult, budget_ms: float) -> None:
        """Raise the budget after a replan that ran out of it with nothing verified; lower it after calm ones."""
        if any(isinstance(w, BudgetExhausted) for w in res.why):
            self._calm = 0
            raised = self._budget_boost * 2.0
            before, self._budget_boost = self.budget_ms(), raised
            if self.budget_ms() > before:
                self._events.emit("replan", f"replans run out of their {budget_ms:.0f} ms budget with no verified "
                                            f"plan: budget raised to {self.budget_ms():.0f} ms of wall time (this "
                                            f"machine does not keep a {self._clock.rate:.1f}x clock), replanning "
                                            "less often")
            else:
                self._budget_boost = raised / 2.0  # at its ceiling already
            return
        if self._budget_boost == 1.0:
            return
        self._calm = self._calm + 1 if res.feasible and res.stats.status in ("converged", "trivial") else 0
        if self._calm >= BUDGET_CALM_REPLANS:
            self._calm = 0
            self._budget_boost = max(1.0, self._budget_boost / 2.0)
            self._events.emit("replan", f"{BUDGET_CALM_REPLANS} replans converged within their budget: budget "
                                        f"lowered to {self.budget_ms():.0f} ms")

    def replan_lead_s(self) -> float:
        """How far ahead (vehicle s) a replan starts: 1.5x the recent worst latency, at least REPLAN_LEAD_S.

        Before any replan has come back, the latency is taken to be the replan's budget: at a sped-up
        clock a fixed lead would be shorter than the first replan (speed-up 10: 61 ms of wall time is
        0.6 s of vehicle time, against a 0.25 s lead), which would come back late and be discarded.
        """
        recent = self._latency_wall_s[-10:] or [self.budget_ms() / 1e3]
        return min(REPLAN_LEAD_MAX_S, max(REPLAN_LEAD_S, LEAD_LATENCY_FACTOR * max(recent) * self._clock.rate))

    def first_budget_ms(self) -> float:
        """The first plan's time budget (wall ms): AHEAD_BUDGET_MS, and at the clock's rate no more than
        AHEAD_LEAD_MAX_S of vehicle time over AHEAD_LEAD_FACTOR."""
        return min(AHEAD_BUDGET_MS, 1e3 * AHEAD_LEAD_MAX_S / (AHEAD_LEAD_FACTOR * self._clock.rate))

    def expect_climb(self, climb: UniformBSpline | None) -> None:
        """The take-off climb flown now as this setpoint spline (None: no longer): its first plan is asked
        during it (:meth:`climb_ahead`)."""
        self._climb = climb
        self.request_now()

    def climb_timing(self, climb_t0_s: float, climb_end_s: float) -> ClimbAhead:
        """When to ask the first plan of a climb from ``climb_t0_s`` to ``climb_end_s`` (vehicle s), and its budget.

        Asked no earlier than AHEAD_CLIMB_SHARE into the climb; the budget is what the rest of it leaves at
        AHEAD_LEAD_FACTOR (as a hover's lead: a budget-stopped plan overruns by an iteration), never less
        than the hover's own (:meth:`first_budget_ms`), at most AHEAD_BUDGET_MS. The plan starts at the
        climb's end, or as much later as that hover budget needs when the climb is too short for it.
        """
        rate = self._clock.rate
        span_s = (1.0 - AHEAD_CLIMB_SHARE) * max(climb_end_s - climb_t0_s, 0.0)
        budget = min(AHEAD_BUDGET_MS, max(self.first_budget_ms(), 1e3 * span_s / (AHEAD_LEAD_FACTOR * rate)))
        lead = max(self.replan_lead_s(), AHEAD_LEAD_FACTOR * budget / 1e3 * rate)
        start = max(climb_end_s, climb_end_s - span_s + lead)
        return ClimbAhead(ask_s=start - lead, start_s=start, budget_ms=budget)

    def climb_ahead_due(self) -> ClimbAhead | None:
        """The climb's first plan while it may still be asked: a climb in our hands, nothing flown yet."""
        climb = self._climb
        if climb is None or self.flown is not None or self._ahead_asked >= AHEAD_TRIES:
            return None
        if self._control.phase is not Phase.TAKEOFF or not self._control.in_control:
            return None
        return self.climb_timing(climb.t0_s, climb.t_end_s)

    async def climb_ahead(self, due: ClimbAhead) -> bool:
        """The first plan, the whole mission from the climb's end at rest (``due``); True when adopted.

        Asked once per climb: when it finds nothing, or comes back too late to join the climb's end, the
        hover after the climb asks again (:meth:`replan_once`)."""
        climb = self._climb
        assert climb is not None
        self._climb = None
        p, _, _ = climb.evaluate(climb.t_end_s)
        start = self._within_limits(VehicleState.at_rest(list(p), t_s=due.start_s))
        return await self._plan(start, ahead=True, budget_ms=due.budget_ms)

    def first_lead_s(self) -> float:
        """How far ahead (vehicle s) the first plan starts: AHEAD_LEAD_FACTOR times its budget at the clock's
        rate, at least :meth:`replan_lead_s`."""
        return max(self.replan_lead_s(), AHEAD_LEAD_FACTOR * self.first_budget_ms() / 1e3 * self._clock.rate)

    def _holding(self) -> bool:
        """The command now (else the measured state) is at rest: below AHEAD_AT_REST_MPS."""
        src, now = self._streamer.source, self._clock.now()
        if src is not None:
            v = np.asarray(reference_at(src, now).at(now)[1], dtype=float)
        else:
            meas = self._view.measured_state()
            if meas is None:
                return False
            v = np.asarray(meas.v, dtype=float)
        return float(np.linalg.norm(v)) <= AHEAD_AT_REST_MPS

    def _start(self, lead: float) -> VehicleState | None:
        """The reference's state ``lead`` ahead, or the measured position when the vehicle diverged from it."""
        measured = self._measured()
        if measured is None:
            return None
        meas, age = measured
        now = self._clock.now()
        t = now + lead
        src = self._streamer.source
        if src is None:
            return self._within_limits(VehicleState(t_s=t, p=meas.p + meas.v * (age + lead), v=meas.v, a=np.zeros(3)))
        # Divergence is judged now against the reference (not the blended command: a re-anchor's blend must
        # not trigger the next one), then the reference's state is taken at the lead.
        here = meas.p + meas.v * age
        err = float(np.linalg.norm(np.asarray(reference_at(src, now).at(now)[0]) - here))
        if err <= REANCHOR_ERROR_M:
            p, v, a = reference_at(src, t).at(t)
            return self._within_limits(VehicleState(t_s=t, p=np.array(p), v=np.array(v), a=np.array(a)))
        # The vehicle is elsewhere: plan from where it will be, with the velocity and acceleration commanded then, so
        # the blend from the command closes a gap in position only (monotone, never overshooting). The measured
        # velocity instead would leave a velocity offset, which a blend within the margins absorbs only slowly,
        # flying the command far off both plans meanwhile.
        _, v, a = src.at(t)
        self._events.emit("replan", f"tracking error {err:.1f} m: replanning from the measured position")
        return self._within_limits(VehicleState(t_s=t, p=here + meas.v * lead, v=np.array(v), a=np.array(a)))

    def _measured(self) -> tuple[VehicleState, float] | None:
        """The measured state and its age (vehicle s) by its own time_boot_ms: on a busy link the latest
        LOCAL_POSITION_NED can be seconds old, and at 20 m/s that alone looks like a divergence of tens of m."""
        meas = self._view.measured_state()
        if meas is None:
            return None
        stamp = getattr(self._view.latest("LOCAL_POSITION_NED"), "time_boot_ms", None)
        age = meas.t_s - stamp / 1000.0 if isinstance(stamp, int) else 0.0
        # A negative or huge age is a clock that has not caught up or an autopilot reboot, not a measurement.
        return meas, age if 0.0 <= age <= MEASURED_AGE_MAX_S else 0.0

    def _within_limits(self, st: VehicleState) -> VehicleState:
        """``st`` with |v| <= v_max, |a| <= a_max and h in [h_min, h_max] (26f): the exact check verifies the start
        slot too, and the planner cannot move it, so a start outside would make every replan infeasible (a command
        within the guard's height tolerance under h_min, a vehicle that sank during a fall-back). The blend
        absorbs the difference from the command."""
        veh = self._mission.vehicle
        p = np.array(st.p, dtype=float)
        p[2] = min(max(float(p[2]), veh.h_min_m), veh.h_max_m)
        return VehicleState(t_s=st.t_s, p=p, v=_capped(st.v, veh.v_max_mps), a=_capped(st.a, veh.a_max_mps2))

    async def replan_once(self) -> bool:
        """One receding-horizon step; True when a new valid trajectory was adopted."""
        # The first plan, from the hover the climb ended in: the whole mission (see the module docstring).
        ahead = (self.flown is None and self._ahead_asked < AHEAD_TRIES and self._holding()) or self._ahead_again
        self._ahead_again = False
        # An SN the last request asked data of is asked nothing now (collected, or skipped): the planner plans
        # anew (Replanner.replan, "sn-done"), a cold plan many times slower than a warm replan. At a speed-up
        # the warm replans' lead and budget did not cover it (late and discarded, or out of budget with
        # nothing verified): it gets the first plan's.
        cold = not ahead and self._sn_dropped(self._sensors.planner_bits())
        lead = self.first_lead_s() if ahead or cold else self.replan_lead_s()
        if self.flown is not None:
            # Never from before the flown plan's start (the first plan starts ahead): no warm start there.
            lead = max(lead, self.flown.start_s - self._clock.now())
        start = self._start(lead)
        if start is None:
            return False
        budget_ms = self.first_budget_ms() if ahead or cold else self.budget_ms()
        return await self._plan(start, ahead=ahead, budget_ms=budget_ms, cold=cold)

    def _sn_dropped(self, requested: np.ndarray) -> bool:
        """Some SN the last request asked data of is asked nothing now."""
        asked = self._asked_bits
        now = np.asarray(requested, dtype=float).reshape(-1)
        return asked is not None and asked.shape == now.shape and bool(np.any((asked > 0.0) & (now <= 0.0)))

    async def _plan(self, start: VehicleState, *, ahead: bool, budget_ms: float, cold: bool = False) -> bool:
        """Ask the planner from ``start`` (the first plan: the whole mission, ``ahead``; a plan anew after an
        SN is done: ``cold``), record and adopt it."""
        jammers = self._jammers.planner_estimates(start.t_s)
        tracked = self._jammers.tracked_now()
        loop = asyncio.get_running_loop()
        t_sent = loop.time()
        lead_s, rate = start.t_s - self._clock.now(), self._clock.rate
        requested = self._sensors.planner_bits()
        self._asked_bits = np.asarray(requested, dtype=float).reshape(-1).copy()
        forget, self._unflown = self._unflown, False
        if ahead:
            self._ahead_asked += 1
            outcome = await self._worker.plan_ahead(start, jammers, requested, budget_ms=budget_ms,
                                                    forget_newest=forget)
        else:
            outcome = await self._worker.replan(start, jammers, requested, budget_ms=budget_ms, forget_newest=forget)
            if not cold:
                # Only the warm replans' latency sets their lead (a cold plan's would set it for ten replans).
                self._latency_wall_s = [*self._latency_wall_s[-19:], loop.time() - t_sent]
        self.replans += 1
        await self._until_settled()
        if isinstance(outcome, ReplanFailure):
            self.replans_failed += 1
            self._events.emit("replan", f"failed: {outcome.reason}; keeping the last trajectory")
            pacing = ReplanPacing(budget_ms, lead_s, rate, 1e3 * (loop.time() - t_sent))
            self._log.record(start, None, jammers, outcome, tracked=tracked,
                             bits_remaining=self._sensors.bits_remaining(), bits_requested=requested, ahead=ahead,
                             pacing=pacing)
            return False
        res = outcome.result
        self.solve_ms.append(res.stats.ms)
        if not ahead and not cold:
            self._pace(res, budget_ms)
        if self._sensors.note_corridors(res.corridors):
            self.request_now()  # the set of SNs to serve changed: plan again at once
            if np.any((np.asarray(requested) <= 0.0) & (np.asarray(self._sensors.planner_bits()) > 0.0)):
                # An SN is back: the plan flown was made without it (a bounded replan would keep that plan's
                # timing, the guide's), so the next plan is the whole mission again, compressed.
                self._ahead_again = self._returns < AHEAD_RETURNS
                self._returns += 1
        adopted = False
        if not res.feasible:
            self.replans_failed += 1
            self._events.emit("replan", "infeasible: " + "; ".join(res.reasons[:3])
                              + "; keeping the last trajectory")
        else:
            adopted = self._adopt(res, start)
            self._unflown = not adopted
        # Request to adoption decision (wall): what the lead has to cover, solve and transfer included.
        pacing = ReplanPacing(budget_ms, lead_s, rate, 1e3 * (loop.time() - t_sent))
        self._log.record(start, res, jammers, outcome, tracked=tracked, bits_remaining=self._sensors.bits_remaining(),
                         bits_requested=requested, adopted=adopted, ahead=ahead, pacing=pacing)
        return adopted

    async def _until_settled(self) -> None:
        """Wait (SETTLE_WAIT_MAX_S of wall at most) while the clock judges a freeze: a plan handed over at an
        extrapolated time would switch in the vehicle's future, and the clock would step back before it."""
        for _ in range(math.ceil(SETTLE_WAIT_MAX_S / SETTLE_WAIT_STEP_S)):
            if self._clock.settled:
                return
            await asyncio.sleep(SETTLE_WAIT_STEP_S)

    def _adopt(self, res: PlanResult, start: VehicleState) -> bool:
        """Hand the setpoint stream over to ``res`` (blended when it does not start in the commanded state)."""
        if not self._control.in_control:  # the vehicle left our mode while this plan was computed
            return False
        now = self._clock.now()
        tr = res.trajectory
        spline = UniformBSpline.from_states(tr.p, tr.v, tr.a, float(tr.t_s[0]), tr.slot_s, (start.p, start.v, start.a))
        plan = SplineSource(spline, plan_id=self.plan_id + 1)
        verified = verified_until_s(res)
        flown = self._verified(plan, tr, verified)
        if isinstance(flown, _Refused):
            self._events.emit("replan", f"{flown.reason}; keeping the last trajectory")
            return False
        stop_start = flown.start_s if isinstance(flown, StopSource) else None
        late_s = now - start.t_s
        switch = max(start.t_s, now)
        blend_s = 0.0
        if self._streamer.enabled:
            handed = self._handover(flown, switch, now, stop_start)
            if isinstance(handed, _Refused):
                late = f"late by {late_s:.2f} s; " if late_s > 0.0 else ""
                self._events.emit("replan", f"{late}{handed.reason}; discarded")
                return False
            source, blend_s = handed
            self._streamer.set_source(source)
        self.plan_id += 1
        self.last_plan = res
        self.flown = FlownPlan(self.plan_id, now, start.t_s, verified, stop_start, flown)
        if late_s > 0.0 and blend_s > 0.0:
            self._events.emit("replan", f"late by {late_s:.2f} s; blended in over {blend_s:.1f} s")
        if self._stalled_since is not None:
            self._events.emit("replan", f"replanning resumed: a plan adopted after {now - self._stalled_since:.1f} s "
                                        "without one")
            self._stalled_since = None
        return True

    def _verified(self, plan: SplineSource, tr: Trajectory, verified_s: float) -> SetpointSource | _Refused:
        """``plan`` as it may be flown: itself when it ends at rest inside its verified part, else braking to
        rest along its path so the stop ends within the verified part."""
        end_s = float(tr.t_s[-1])
        at_rest = (float(np.max(np.abs(tr.v[-1]))) <= AT_REST[0] and float(np.max(np.abs(tr.a[-1]))) <= AT_REST[1])
        if at_rest and verified_s >= end_s - 1e-9:
            return plan
        veh = self._mission.vehicle
        # The stop runs on the last T_b/2 of the verified part; the fastest it may start from bounds T_b. Between
        # knots the speed exceeds the knot speeds by at most a_max·δ/2.
        window = 0.5 * stop_duration_s(veh.v_max_mps + veh.a_max_mps2 * tr.slot_s, self.limits)
        near = (tr.t_s >= verified_s - window - tr.slot_s) & (tr.t_s <= verified_s + 1e-9)
        knots = np.linalg.norm(tr.v[near], axis=1) if bool(np.any(near)) else np.zeros(1)
        speed = float(np.max(knots)) + veh.a_max_mps2 * tr.slot_s / 2.0
        duration = stop_duration_s(speed, self.limits)
        stop_start = verified_s - duration / 2.0
        if stop_start < float(tr.t_s[0]):
            return _Refused(f"plan verified for only {verified_s - float(tr.t_s[0]):.1f} s: too short to stop "
                            "within limits")
        return StopSource(plan, stop_start, duration)

    def _handover(self, flown: SetpointSource, switch: float, now: float,
                  stop_start: float | None) -> tuple[SetpointSource, float] | _Refused:  # fmt: skip
        """The streamer's next source: ``flown`` from ``switch`` on, blended from the command being replaced;
        and the blend's duration (0: seamless without one)."""
        old = self._streamer.source
        if old is None:
            return flown, 0.0
        running = active_offset(old, switch)
        nxt: SetpointSource
        if running is not None and blend_duration_s(*offsets_between(reference_at(old, switch), flown, switch),
                                                    self.limits) == 0.0:  # fmt: skip
            # The plan starts in the reference's state under a blend still running (the replans during a
            # re-anchor): the blend goes on as it was, now over the new plan.
            nxt, duration = BlendSource(flown, running), running.end_s - switch
        else:
            found = blend_duration_s(*offsets_between(old, flown, switch), self.limits)
            if isinstance(found, Unblendable):
                return _Refused(f"{found.reason}: cannot be blended within limits")
            duration = found
            if duration > 0.0 and running is not None:
                # A different plan while a blend runs: one quintic from the whole offset, never shorter than the
                # rest of the running one.
                duration = max(duration, running.end_s - switch)
            nxt = BlendSource.between(old, flown, switch, duration) if duration > 0.0 else flown
        if duration > 0.0 and stop_start is not None and switch + duration > stop_start:
            return _Refused(f"a blend of {duration:.1f} s would run into the verified stop")
        if duration > 0.0 and not old.near_ground_ok:
            # Both plans keep (26f), their blend need not (an offset downwards over a plan descending to h_min); a
            # take-off or landing leg being replaced is below h_min by design. Out of
            # the band the guard would stop the command there; the command being flown stays instead.
            veh = self._mission.vehicle
            low, high = height_range_m(nxt, switch, switch + duration)
            if low < veh.h_min_m - HEIGHT_TOLERANCE_M or high > veh.h_max_m + HEIGHT_TOLERANCE_M:
                worst = low if low < veh.h_min_m else high
                return _Refused(f"a blend of {duration:.1f} s would take the command to {worst:.1f} m, out of the "
                                f"height band [{veh.h_min_m:g}, {veh.h_max_m:g}] m")
        return HandoverSource.between(old, nxt, switch, now), duration


def _capped(x: np.ndarray, limit: float) -> np.ndarray:
    n = float(np.linalg.norm(x))
    return np.array(x, dtype=float) if n <= limit else np.asarray(x, dtype=float) * (limit / n)
