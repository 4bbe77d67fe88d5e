"""One plan from a vehicle state, as named steps: :func:`plan_from_state`.

1. context — the mission, channel and jammers in use (:func:`~companion.planning.context.context_for`,
   made by the caller); a start that cannot stop inside the heights has no plan
   (:func:`start_outside`);
2. corridors — Algorithm 1 for every SN (:func:`cut_corridors`); an SN that still
   needs data but has no corridor is left out of the plan, and its shortfall is
   reported at the end;
3. initial path — Algorithms 2-3 (built when an attempt needs it;
   :meth:`~companion.planning.pipeline.run.PlanRun.initial_path`);
4. horizon — N from the initial path or the warm start (:mod:`~companion.planning.pipeline.horizon`);
5. SCA attempts — Algorithm 4 on a reference (:mod:`~companion.planning.pipeline.attempt`;
   a bounded head and its tail: :mod:`~companion.planning.pipeline.guide`), as many
   as :class:`~companion.planning.pipeline.policy.RetryPolicy` asks for and the
   time budget allows (:class:`~companion.planning.budget.Deadline`);
6. exact check — of every attempt's whole trajectory (:mod:`~companion.planning.check`);
7. result — compressed and polished, or re-checked for all the data, or the
   infeasible result with its reasons (:mod:`~companion.planning.pipeline.finish`).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from companion.planning.check import HEIGHT_TOL_M
from companion.planning.corridor import find_corridors
from companion.planning.initial_path import flight_height_m
from companion.planning.pipeline.attempt import Memory, data_short, run_attempt
from companion.planning.pipeline.finish import compress, infeasible, polish, short_of
from companion.planning.pipeline.horizon import initial_horizon
from companion.planning.pipeline.policy import FinishStep, RetryPolicy, Unsolved
from companion.planning.pipeline.request import PlanOptions, PlanRequest, PlanTools
from companion.planning.pipeline.run import PlanRun
from companion.planning.reasons import HeightOutside, InfeasibleReason
from companion.planning.sca import ScaOutcome, polytope_limits, stopping_heights_m
from companion.planning.types import Corridor, PlanResult, Unservable

__all__ = ["cut_corridors", "first_horizon", "plan_from_state", "start_outside"]


def cut_corridors(run: PlanRun) -> tuple[Corridor | Unservable, ...]:
    """Step 2: Algorithm 1 for every SN, exactly as the initial path builds them.

    A warm start may not need the initial path (built only if its attempt fails),
    so its corridors are cut alone — or, with kept corridors (``PlanTools.corridors``),
    re-verified where they still hold; otherwise they come with the initial path
    (and are kept) — always with a baseline's builder, whose corridors are its own.
    """
    ctx = run.ctx
    kept = run.tools.corridors
    if run.warm is None or run.tools.builder is not None:
        corridors = run.plan_path().corridors
        if kept is not None and run.tools.builder is None:
            radius = ctx.jammer_radius_m if ctx.jammer_radius_m.size else None
            kept.keep(corridors, ctx.jammer_ids, ctx.jammers_xyh, radius)
        return corridors
    m = ctx.mission
    radius = ctx.jammer_radius_m if ctx.jammer_radius_m.size else None
    ids = [s.id for s in m.sensors]
    if kept is not None:
        return kept.find(
            ctx.channel,
            ctx.jammers_xyh,
            flight_height_m(m),
            box=m.box(),
            sensor_ids=ids,
            jammer_radius_m=radius,
            jammer_ids=list(ctx.jammer_ids),
        )
    return find_corridors(
        ctx.channel,
        ctx.jammers_xyh,
        flight_height_m(m),
        box=m.box(),
        sensor_ids=ids,
        jammer_radius_m=radius,
        jammer_ids=list(ctx.jammer_ids),
    )


def start_outside(run: PlanRun) -> HeightOutside | None:
    """Step 1b: a start whose vertical speed carries it out of [h_min, h_max] before the SCA's a_z can stop it.

    No plan of the jerk-input model keeps such a start inside the heights (26f),
    so there is none to search for (a runtime that re-anchors its request at the
    measured state, a lead ahead, can ask for one).
    """
    veh = run.mission.vehicle
    a_z = polytope_limits(run.mission, run.options.config)[3]
    low, high = stopping_heights_m(run.state, a_z, run.mission.planner.slot_s)
    if low < veh.h_min_m - HEIGHT_TOL_M or high > veh.h_max_m + HEIGHT_TOL_M:
        return HeightOutside(low, high, veh.h_min_m, veh.h_max_m)
    return None


def first_horizon(run: PlanRun) -> int:
    """Step 4: the warm start's horizon, or the initial path's (stretched for the inscribed polytope)."""
    if run.warm is not None:
        return run.warm.n_slots
    return initial_horizon(run.plan_path(), run.state, run.mission)


@dataclass(frozen=True, slots=True)
class _Attempts:
    """What the attempts came to: the feasible plan, or the last reasons and SCA run."""

    feasible: PlanResult | None
    reasons: tuple[InfeasibleReason, ...]
    outcome: ScaOutcome | None
    iterations: int
    window: int | None = None  # the feasible plan's flight-check window (a bounded head's pin)


def _attempts(run: PlanRun, policy: RetryPolicy) -> _Attempts:
    """Step 5-6: the SCA attempts the policy asks for, each exact-checked, while the budget lasts."""
    memory = Memory()
    reasons: tuple[InfeasibleReason, ...] = ()
    outcome: ScaOutcome | None = None
    iterations = 0
    first = True
    while (attempt := policy.next_attempt()) is not None:
        if not first and run.out_of_time():
            run.trace.append("budget")
            break
        first = False
        run.trace.append(attempt.kind.value)
        done = run_attempt(run, attempt, memory, iterations)
        policy.record(done.verdict)
        memory = replace(memory, kind=attempt.kind)
        if isinstance(done.verdict, Unsolved):
            reasons = (done.verdict.failure,)
            continue
        assert done.result is not None and done.outcome is not None
        outcome = done.outcome
        iterations = done.result.stats.iterations
        if done.verdict.feasible:
            return _Attempts(done.result, (), outcome, iterations, done.window)
        memory = Memory(
            positions=done.result.trajectory.p,
            sensors=done.result.sensors,
            trajectory=done.result.trajectory,
            data_short=data_short(done.result),
            kind=attempt.kind,
        )
        reasons = done.verdict.reasons + done.verdict.slacks
        run.trace.append("!" + "; ".join(str(r).split(":")[0][:30] for r in done.verdict.reasons[:2]))
    return _Attempts(None, reasons, outcome, iterations)


def _finish(run: PlanRun, policy: RetryPolicy, result: PlanResult, window: int | None) -> PlanResult:
    """Step 7 for a feasible plan: the finishing steps the policy names.

    A bounded head is not compressed: its horizon is the guide's, whose dwell
    is already sized by the exact rate (:mod:`~companion.planning.pipeline.guide`).
    """
    for step in policy.finish():
        if step is FinishStep.SHORT_OF:
            result = short_of(run, result, window)
        elif window is not None:
            continue
        elif step is FinishStep.COMPRESS:
            run.trace.append("compress")
            result = compress(run, result)
        else:
            run.trace.append("polish")
            result = polish(run, result)
    if run.budget_hit:
        # The budget ended a step: this is the best verified plan so far.
        result = replace(result, stats=replace(result.stats, status="budget"))
    return result


def plan_from_state(
    request: PlanRequest,
    options: PlanOptions | None = None,
    *,
    tools: PlanTools | None = None,
    trace: list[str] | None = None,
) -> PlanResult:
    """Plan from ``request.state`` (the steps of the module docstring). Never raises on infeasibility.

    Infeasibility is reported in the result (``feasible=False``, ``why``).
    ``trace``, when given, receives one word per attempt ("warm", "rewarm",
    "cold"), "head<N>" for a bounded head pinned at slot N, "fallback" when the
    CVXPY reference took over, "!<reason>" after a failed check, "budget" when
    the time budget ended the attempts, the outcome ("ok" or "infeasible") and
    the finishing steps ("compress", "polish") — for benchmarks.
    """
    run = PlanRun(request, options or PlanOptions(), tools or PlanTools(), trace if trace is not None else [])
    if (outside := start_outside(run)) is not None:
        run.trace.append("start-outside")
        return infeasible(run, (outside,), None, 0)
    run.set_corridors(cut_corridors(run))
    hopeless = run.hopeless()
    opts = run.options
    if hopeless:
        # No retry gives these SNs a corridor: plan for the others once, then report the shortfall (or, in
        # flight, judge the plan on the others alone: the runtime skips these SNs for now).
        run.leave_out(hopeless)
        if opts.skip_unservable:
            run.trace.append("skip-unservable")
            hopeless = []
    policy = RetryPolicy(
        n_slots=first_horizon(run),
        max_iters=run.max_iters,
        retries=opts.retries,
        warm=run.warm is not None,
        warm_retry_iters=opts.warm_retry_iters,
        compress=opts.compress,
        early_accept=opts.early_accept,
        hopeless=bool(hopeless),
    )
    done = _attempts(run, policy)
    run.trace.append("ok" if done.feasible is not None else "infeasible")
    if done.feasible is not None:
        return _finish(run, policy, done.feasible, done.window)
    return infeasible(run, done.reasons, done.outcome, done.iterations)
