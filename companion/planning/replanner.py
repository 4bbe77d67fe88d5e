"""Receding-horizon replanning, Algorithm 5 (docs/paper-corrections.md, Algorithm 5: loop *while* ‖p - goal‖ > ζ;
calls Algorithm 4), bounded in time and in size.

A :class:`Replanner` is built once per mission and keeps its subproblem solvers
(:class:`~companion.planning.qp.pool.SolverPool`, backend ``DENSE_DAQP``: the
condensed QP, whose active set — shifted by the elapsed slots — starts the next
replan's solve). Each :meth:`Replanner.replan`:

1. cuts the corridors (Algorithm 1) against the jammer estimates inflated by
   ``radius_m`` — a corridor kept from an earlier replan is re-verified against
   them instead, while it holds (:class:`~companion.planning.corridor.KeptCorridors`);
   the initial path (Algorithms 2-3) is built only when the warm start fails;
2. warm-starts the SCA from the plan the vehicle is flying — the newest kept
   plan that starts before the request and passes within WARM_OFF_PLAN_S of
   flight of the requested state — shifted by the elapsed slots, and runs an SCA iteration
   (a few more from its own solution, with hovers where it fell short of data,
   when that fails the exact check); otherwise, or when those fail, plans cold
   from the initial path — also when an SN the last plan collected from needs
   nothing more (its dwell would be hovered for nothing);
3. optimises no more than ``horizon_slots`` slots (HORIZON_SLOTS): a longer plan
   is a head, pinned to the state of the rest, and a tail — the warm start's own,
   or the jerk-consistent guide of the initial path
   (:mod:`~companion.planning.pipeline.guide`). The result's ``verified_until_s``
   says how far the exact check verified it for flight (the head); the data and
   the end at the goal are checked on the whole plan;
4. exact-checks every SCA iterate and stops at the first that passes, or when
   the time budget (``budget_ms``) has run out: then the status is ``budget``
   and the result is the best verified plan, or infeasible with the reason
   ``budget exhausted`` (the caller keeps its trajectory). Before the first plan
   (nothing for the caller to keep flying) the budget does not stop the replan
   before an iterate has passed the check.

The first plan of a flight is :meth:`Replanner.plan_ahead`: the vehicle
hovers where the climb ended and nothing is being flown that a late plan would
have to join, so it is the offline plan of
:func:`~companion.planning.planner.plan_mission` (the whole horizon compressed
towards minimum time and polished, or the sweep of windows for a long dwell)
within a budget longer than a replan's. The replans start warm from it, and their bounded heads
keep its timing. A first plan made as a bounded head on the guide instead has
the guide's timing (the initial path's, its dwells sized by the rate), which
the later heads keep too (``python -m bench.oracle``: 79 s against 64 s of
transit on paper-static-jamming).

It never raises on infeasibility: the result has ``feasible=False`` and reasons.
Near the goal it returns a short trajectory that ends at rest at the goal.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import numpy as np
from numpy.typing import ArrayLike

from companion.planning.budget import DEFAULT_BUDGET_MS, Deadline
from companion.planning.channel import Channel
from companion.planning.context import context_for
from companion.planning.corridor import KeptCorridors
from companion.planning.pipeline.horizon import MIN_SLOTS
from companion.planning.pipeline.plan import plan_from_state
from companion.planning.pipeline.request import InitialPathBuilder, PlanOptions, PlanRequest, PlanTools
from companion.planning.pipeline.sweep import plan_in_windows, sweeps
from companion.planning.qp.pool import SolverPool
from companion.planning.qp.protocol import QpBackend
from companion.planning.reasons import PlannerFailed
from companion.planning.sca import ScaConfig
from companion.planning.types import JammerEstimate, PlanResult, SolveStats, Trajectory, VehicleState
from uavdc.errors import PlanningError
from uavdc.mission import Mission

__all__ = ["DEFAULT_ZETA_M", "HORIZON_SLOTS", "WARM_MAX_ITERS", "Replanner"]

DEFAULT_ZETA_M = 1.0  # ζ of Algorithm 5: "arrived" radius around the goal
WARM_MAX_ITERS = 1  # SCA iterations per warm replan (a cold plan uses planner.sca_max_iters)
WARM_RETRY_ITERS = 4  # more iterations from the warm solution when it fails the exact check
# Bounded horizon: no replan optimises more slots than this (a longer plan is a head and a tail).
HORIZON_SLOTS = 40
# Time budget of a replan when the caller gives none (the runtime passes its own).
# A kept plan is a warm start only if it passes within v_max times this of the requested state at
# its time: farther, the vehicle is not flying it. (Closer, a bounded head joins the state to it: a
# runtime that tracks poorly re-anchors its requests at the measured state, a lead ahead.)
WARM_OFF_PLAN_S = 4.0
KEPT_PLANS = 4  # feasible plans kept for warm starts (a request may start before the newest)
HEIGHT_MARGIN_M = 1.0  # the SCA's margin inside the height bounds (ScaConfig.height_margin_m)


class Replanner:
    """Algorithm 5 for one mission: ``replan(state, jammers, bits_remaining, budget_ms=...) -> PlanResult``."""

    def __init__(
        self,
        mission: Mission,
        *,
        channel: Channel | None = None,
        builder: InitialPathBuilder | None = None,
        backend: QpBackend = QpBackend.DENSE_DAQP,
        zeta_m: float = DEFAULT_ZETA_M,
        warm_max_iters: int = WARM_MAX_ITERS,
        horizon_slots: int | None = HORIZON_SLOTS,
        clock: Callable[[], float] = time.perf_counter,
        initializer: str = "cfc",
    ) -> None:
        """``horizon_slots`` None lifts the bound on the slots optimised (for comparisons only)."""
        self.mission = mission
        self.initializer = initializer  # label in the plan's stats: which initial path ``builder`` makes
        self.channel = channel or Channel.from_mission(mission)
        self.pool = SolverPool(backend)
        self.corridors = KeptCorridors()
        self.tools = PlanTools(pool=self.pool, builder=builder, clock=clock, corridors=self.corridors)
        # Receding-horizon plans keep HEIGHT_MARGIN_M inside [h_min, h_max] (the vehicle tracks them).
        self.config = ScaConfig(height_margin_m=HEIGHT_MARGIN_M)
        self.zeta_m = zeta_m
        self.warm_max_iters = warm_max_iters
        self.horizon_slots = horizon_slots
        self.clock = clock
        self._kept: list[PlanResult] = []  # feasible plans, oldest first
        self.replans = 0
        self.last_trace: tuple[str, ...] = ()  # attempts of the last replan (see plan_from_state's trace)

    @property
    def last(self) -> PlanResult | None:
        """The last feasible plan (None before the first)."""
        return self._kept[-1] if self._kept else None

    @last.setter
    def last(self, plan: PlanResult | None) -> None:
        """Set the last plan: None forgets every plan; a plan already kept drops the newer ones (an undo,
        e.g. of a plan that was never flown); another plan becomes the newest."""
        if plan is None:
            self._kept = []
            return
        for i, kept in enumerate(self._kept):
            if kept is plan:
                self._kept = self._kept[: i + 1]
                return
        self._kept = [*self._kept[-(KEPT_PLANS - 1) :], plan]

    def arrived(self, state: VehicleState) -> bool:
        """The loop condition of Algorithm 5 (corrected): done once ‖p - goal‖ <= ζ."""
        return bool(np.linalg.norm(np.asarray(state.p) - np.asarray(self.mission.goal)) <= self.zeta_m)

    def warm_start(self, state: VehicleState) -> Trajectory | None:
        """The plan the vehicle is flying shifted to ``state.t_s`` (whole slots elapsed), or None.

        The newest kept plan that starts no later than the request (half a slot of
        rounding) and passes within WARM_OFF_PLAN_S of flight at v_max of the state
        there; its first position is the state's (the SCA starts from the requested
        state). None when no kept plan qualifies or fewer than MIN_SLOTS of it are left.
        """
        off_plan_m = WARM_OFF_PLAN_S * self.mission.vehicle.v_max_mps
        for plan in reversed(self._kept):
            warm = _shifted(plan.trajectory, state, off_plan_m)
            if warm is not None:
                return warm
        return None

    def plan_ahead(
        self, state: VehicleState, jammers: list[JammerEstimate], bits_remaining: ArrayLike, *,
        budget_ms: float = math.inf,
    ) -> PlanResult:
        """The plan of the whole mission from ``state`` (at rest: a hover), kept like a replan.

        The offline plan (:func:`~companion.planning.planner.plan_mission`'s options with the
        replanner's height margin): attempts iterated to the tolerance, the horizon compressed
        towards minimum time and polished; a long dwell (more than SWEEP_ABOVE_SLOTS dwell
        slots) as a sweep of bounded windows. ``budget_ms`` stops it with its best verified
        plan (compression and polish are anytime). When it finds none, or the budget stopped
        it, the receding-horizon replan (a bounded head on the guide, which waits for a
        verified plan whatever the budget when nothing has been planned yet) is made too, and
        the result is the one that reaches the goal first. The replans that follow
        start warm from it and keep its timing. Never raises on infeasibility.
        """
        t0 = self.clock()
        bits = np.maximum(np.asarray(bits_remaining, dtype=float).reshape(-1), 0.0)
        ctx = context_for(self.mission, jammers, channel=self.channel, initializer=self.initializer)
        request = PlanRequest.of(ctx, state, bits)
        deadline = Deadline.after_ms(self.clock, budget_ms, start_s=t0)
        options = PlanOptions(config=self.config, reference_fallback=False, deadline=deadline, skip_unservable=True)
        trace: list[str] = ["ahead"]
        try:
            if sweeps(request, self.tools):
                trace.append("sweep")
                result = plan_in_windows(request, options, tools=self.tools)[0]
            else:
                result = plan_from_state(request, options, tools=self.tools, trace=trace)
        except (PlanningError, ValueError, ArithmeticError) as exc:
            trace.append("raised")
            result = self._failed(state, PlannerFailed("plan ahead", str(exc)), t0)
        if not result.feasible or result.stats.status == "budget":
            # No plan, or one the budget stopped before its horizon was compressed: the receding
            # horizon's plan (a bounded head on the guide, which waits for a verified plan when
            # nothing is planned yet) may be the faster mission.
            trace.append("bounded")
            bounded = self.replan(state, jammers, bits, budget_ms=max(deadline.remaining_ms(), 0.0))
            trace.extend(self.last_trace)
            if result.feasible and (not bounded.feasible or _ends_s(result) < _ends_s(bounded)):
                self.last = result
            else:
                result = bounded
        else:
            self.replans += 1
            self.last = result
        self.last_trace = tuple(trace)
        return result

    def forget_newest(self) -> None:
        """Drop the newest kept plan: the caller did not fly it (it came back too late to join the command)."""
        self._kept = self._kept[:-1]

    def replan(
        self,
        state: VehicleState,
        jammers: list[JammerEstimate],
        bits_remaining: ArrayLike,
        *,
        budget_ms: float = DEFAULT_BUDGET_MS,
    ) -> PlanResult:
        """One receding-horizon step from the requested ``state`` within ``budget_ms`` of wall time.

        Never raises on infeasibility. ``budget_ms`` (``math.inf``: none) is measured
        on the replanner's clock from the call; the planner looks at it between SCA
        iterations, attempts and compression trials, so it may overrun by one
        iteration (a QP solve of the bounded head).
        """
        t0 = self.clock()
        deadline = Deadline.after_ms(self.clock, budget_ms, start_s=t0)
        self.replans += 1
        bits = np.maximum(np.asarray(bits_remaining, dtype=float).reshape(-1), 0.0)
        ctx = context_for(self.mission, jammers, channel=self.channel, initializer=self.initializer)
        warm = self.warm_start(state)
        trace: list[str] = []
        if warm is not None and self._sensor_done(bits):
            # An SN the plan still collects from needs nothing more (collected, or skipped by the
            # caller): the plan's dwell for it would be hovered for nothing; plan anew from here.
            trace.append("sn-done")
            warm = None
        options = PlanOptions(
            max_iters=self.warm_max_iters if warm is not None else None,
            retries=2,
            warm_retry_iters=WARM_RETRY_ITERS,
            horizon_cap=self.horizon_slots,
            early_accept=True,
            compress=warm is None,
            deadline=deadline,
            budget_waits_for_plan=self.last is None,
            config=self.config,
            reference_fallback=False,
            skip_unservable=True,
        )
        try:
            result = plan_from_state(PlanRequest.of(ctx, state, bits, warm), options, tools=self.tools, trace=trace)
        except (PlanningError, ValueError, ArithmeticError) as exc:
            trace.append("raised")
            result = self._failed(state, PlannerFailed("replan", str(exc)), t0)
        self.last_trace = tuple(trace)
        if result.feasible:
            self.last = result
        return result

    def _sensor_done(self, bits: np.ndarray) -> bool:
        """Some SN the last plan was made to collect from is asked for nothing now."""
        last = self.last
        if last is None:
            return False
        return any(
            s.bits_required > 0 and s.sensor_index < bits.size and bits[s.sensor_index] <= 0.0 for s in last.sensors
        )

    def _failed(self, state: VehicleState, reason: PlannerFailed, t0: float) -> PlanResult:
        p = np.asarray(state.p, dtype=float)[None, :]
        traj = Trajectory(
            t_s=np.array([state.t_s]),
            p=p,
            v=np.asarray(state.v)[None, :],
            a=np.asarray(state.a)[None, :],
            j=np.zeros((0, 3)),
        )
        return PlanResult(
            trajectory=traj,
            feasible=False,
            why=(reason,),
            sensors=(),
            corridors=(),
            min_clearance_m=math.nan,
            stats=SolveStats(
                ms=(self.clock() - t0) * 1e3,
                iterations=0,
                status="failed",
                objective=math.nan,
                initializer=self.initializer,
            ),
            verified_until_s=float(state.t_s),
        )


def _ends_s(plan: PlanResult) -> float:
    return float(plan.trajectory.t_s[-1])


def _shifted(tr: Trajectory, state: VehicleState, off_plan_m: float) -> Trajectory | None:
    """``tr`` from the slot nearest ``state.t_s`` on, re-timed to start there at the state; None if unusable."""
    slot = tr.slot_s
    if slot <= 0.0:
        return None
    shift = round((state.t_s - float(tr.t_s[0])) / slot)
    if shift < 0 or tr.n_slots - shift < MIN_SLOTS:
        return None
    at = np.array([np.interp(state.t_s, tr.t_s, tr.p[:, i]) for i in range(3)])
    if float(np.linalg.norm(at - np.asarray(state.p, dtype=float))) > off_plan_m:
        return None
    p = tr.p[shift:].copy()
    p[0] = state.p  # the SCA starts from the requested state
    return Trajectory(
        t_s=tr.t_s[shift:] - tr.t_s[shift] + state.t_s, p=p, v=tr.v[shift:], a=tr.a[shift:], j=tr.j[shift:]
    )
