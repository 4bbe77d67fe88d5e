"""What becomes of the attempts: a feasible plan compressed and polished, or the infeasible result.

- :func:`compress`: shorten a feasible plan's horizon towards minimum time (P0
  also minimises over N), by a few bisection trials, each kept only if it passes
  the exact check;
- :func:`polish`: Algorithm 4 to its tolerance from the plan kept (its QP warm from the plan's
  active rows, :func:`as_solution`);
- :func:`short_of`: a plan made without the SNs that have no corridor, checked
  against all the data still required (so it reports their shortfall);
- :func:`infeasible`: the result when no attempt passed the exact check.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from companion.planning.context import per_slot_jammers
from companion.planning.leg_profile import min_time_s
from companion.planning.pipeline.attempt import CheckedIterates
from companion.planning.pipeline.horizon import MIN_SLOTS, resample
from companion.planning.pipeline.run import PlanRun, trajectory_of
from companion.planning.qp.fallback import DenseWithSparseFallback
from companion.planning.qp.protocol import QpSolution, QpStatus
from companion.planning.reasons import BudgetExhausted, InfeasibleReason, NoPlanPassed, texts
from companion.planning.sca import ScaConfig, ScaOutcome, ScaProblem, linearize, run_sca, update_masks
from companion.planning.types import PlanResult, SolveStats, SolveStatus, Trajectory
from uavdc.errors import SolverFailed

__all__ = [
    "COMPRESS_MAX_ITERS",
    "COMPRESS_MIN_SURPLUS",
    "COMPRESS_TRIALS",
    "as_solution",
    "compress",
    "infeasible",
    "polish",
    "short_of",
]

# Horizon compression: only when the plan collects this much more than required; trials (enough for the
# bisection to close a bracket of 2**8 slots to one: with 3 the CFC plans, whose first horizon is Algorithm
# 2's generous dwell, stopped 4-5 slots above the shortest verified horizon, e.g. 38 s where 34 s passes).
COMPRESS_MIN_SURPLUS = 1.1
COMPRESS_TRIALS = 8
COMPRESS_MAX_ITERS = 5  # SCA iterations per trial (warm from the resampled solution)


def _lower_bound(run: PlanRun, tr: Trajectory) -> int:
    """Fewest slots of the plan: the trapezoidal minimum time along its path at the polytope's limits."""
    mission, ctx = run.mission, run.ctx
    length = float(np.sum(np.linalg.norm(np.diff(tr.p, axis=0), axis=1)))
    probe = ScaProblem.build(
        mission, ctx.channel, run.state, tr.n_slots, ctx.jammers_xyh, run.bits, config=run.options.config
    )
    v0 = float(np.linalg.norm(run.state.v))
    t_min = min_time_s(length, probe.v_h_lim, probe.a_h_lim, v0=min(v0, probe.v_h_lim))
    return max(MIN_SLOTS, math.ceil(t_min / mission.planner.slot_s) + 1)


def _first_guess(run: PlanRun, result: PlanResult, lower: int) -> int | None:
    """The first horizon tried; None when the plan collects too little more than required to gain slots.

    With data to collect, the non-transit slots shrink by the surplus of collected
    over required bits (the initial path's dwell assumes collection at r_th, where
    the rate near the SN is several times r_th).
    """
    bits = run.bits
    need = bits > 0
    if not np.any(need):
        return lower
    got = np.array([s.bits_collected for s in result.sensors])
    ratio = float(np.min(got[need] / bits[need]))
    if ratio < COMPRESS_MIN_SURPLUS:
        return None
    return lower + math.ceil((result.trajectory.n_slots - lower) * COMPRESS_MIN_SURPLUS / ratio)


def _trial(run: PlanRun, result: PlanResult, best: PlanResult, n_try: int) -> tuple[PlanResult | None, int]:
    """One compression trial at ``n_try`` slots from ``best``: the plan if it passes the exact check, iterations."""
    mission, ctx = run.mission, run.ctx
    p_init = resample(best.trajectory.p, n_try)
    jam_slots = per_slot_jammers(ctx, p_init)
    problem = ScaProblem.build(mission, ctx.channel, run.state, n_try, jam_slots, run.bits, config=run.options.config)
    kappa, _, _ = update_masks(problem, p_init, None, None)
    checks = CheckedIterates(run, jam_slots)
    iters = min(run.max_iters, COMPRESS_MAX_ITERS)
    try:
        # A trial stops at its first feasible iterate: only its horizon is kept.
        out = run_sca(
            problem,
            p_init,
            kappa,
            run.solver(problem),
            max_iters=iters,
            tol=mission.planner.sca_tol,
            accept=checks,
            stop=run.out_of_time,
        )
    except SolverFailed:
        return None, 0
    traj, chk = checks.of(out.solution)
    if not chk.feasible:
        return None, out.iterations
    status: SolveStatus = "converged" if out.converged or out.accepted else "max_iters"
    kept = replace(
        result,
        trajectory=traj,
        sensors=chk.sensors,
        min_clearance_m=chk.min_clearance_m,
        stats=replace(result.stats, status=status, objective=out.solution.effort),
        verified_until_s=float(traj.t_s[chk.verified_slots]),
        notes=ctx.notes + texts(out.slacks),
    )
    return kept, out.iterations


def compress(run: PlanRun, result: PlanResult, *, guide_timed: bool = False) -> PlanResult:
    """Shorten the horizon of a feasible plan towards minimum time (P0 also minimises over N).

    The initial path's horizon is generous: its polyline is longer than the
    optimised path, and its dwell assumes collection at r_th (Q/(r_th δ) slots)
    where the rate near the SN is several times r_th. The lower bound is the
    trapezoidal minimum time along the optimised path (at the polytope's speed
    and acceleration); with data to collect, the first guess shrinks the
    non-transit slots by the surplus of collected over required bits. Each trial
    re-solves from the resampled solution and is kept only if it passes the
    exact check; bisection steps until the bracket is one slot wide (at most COMPRESS_TRIALS, and
    never past the plan's time budget: each trial is anytime, the best verified horizon is kept).

    ``guide_timed``: the plan's horizon is the guide's timing, not Algorithm 2's dwell at r_th (a
    swept plan, :mod:`~companion.planning.pipeline.sweep`): its dwell is already sized by the exact
    rate, so its data surplus says nothing of the slots to gain, and the first guess is halfway
    to the lower bound (one SN, 2 Mbit: the last window, the climb from the hover and the transit
    to the goal, flew 13 m/s of 25 at the guide's timing; compressed, the plan is 102 → 94 s).
    """
    tr = result.trajectory
    lower = _lower_bound(run, tr)
    guess = _first_guess(run, result, lower)
    if guess is None and guide_timed:
        guess = (lower + tr.n_slots) // 2
    if guess is None:
        return result
    need_data = bool(np.any(run.bits > 0))
    best, total = result, result.stats.iterations
    lo, hi = lower - 1, tr.n_slots  # infeasible below lo+1 is unknown; hi is feasible
    n_try = guess
    for _ in range(COMPRESS_TRIALS):
        if not lo < n_try < hi or run.out_of_time():
            break
        trial, iterations = _trial(run, result, best, n_try)
        total += iterations
        if trial is not None:
            best, hi = trial, n_try
        else:
            lo = n_try
        n_try = (lo + hi) // 2 if trial is not None or need_data else n_try + 1
    return replace(best, stats=replace(best.stats, ms=run.elapsed_ms(), iterations=total))


def polish(
    run: PlanRun, result: PlanResult, *, max_iters: int | None = None, prox: float | None = None
) -> PlanResult:
    """Algorithm 4 to its tolerance from a feasible plan; kept only if it passes the exact check too.

    It starts with the smallest proximal weight (``prox_min``): the reference is
    already a verified plan, so the trust region need not hold it back, and it
    still grows wherever the exact rate falls short of the model. (From the cold
    plan's weight the iterates crept: on the shipped missions the objective still
    fell by 0.3-1 % per iteration after 20, and ended 10-17 % above its value at
    convergence; from ``prox_min`` they converge in 2-19 iterations.) ``max_iters``: at most
    that many iterations (default: the plan's). ``prox``: the proximal weight to start from and the
    floor it may shrink to (default ``prox_min``).
    """
    mission, ctx = run.mission, run.ctx
    tr = result.trajectory
    jam_slots = per_slot_jammers(ctx, tr.p)
    config = run.options.config or ScaConfig()
    floor = config.prox_min if prox is None else prox
    config = replace(config, prox_data=floor, prox_min=floor)
    problem = ScaProblem.build(mission, ctx.channel, run.state, tr.n_slots, jam_slots, run.bits, config=config)
    kappa, lam_xy, lam_z = update_masks(problem, tr.p, None, None)
    solver = run.solver(problem)
    if isinstance(solver, DenseWithSparseFallback):
        lin = linearize(problem, tr.p, kappa, lam_xy, lam_z, config.prox_data)
        solver.seed_if_cold(problem, lin, as_solution(tr, problem))
    best = result
    iterations = result.stats.iterations
    try:
        iters = run.max_iters if max_iters is None else max_iters
        out = run_sca(
            problem, tr.p, kappa, solver, max_iters=iters, tol=mission.planner.sca_tol, stop=run.out_of_time
        )
    except SolverFailed:
        out = None
    if out is not None:
        iterations += out.iterations
        traj = trajectory_of(run.state.t_s, mission.planner.slot_s, out.solution)
        chk = run.check(traj, jam_slots)
        if chk.feasible:
            best = replace(
                result,
                trajectory=traj,
                sensors=chk.sensors,
                min_clearance_m=chk.min_clearance_m,
                stats=replace(
                    result.stats,
                    status="converged" if out.converged else "max_iters",
                    objective=out.solution.effort,
                    gap=0.0 if out.converged else out.gap,
                ),
                verified_until_s=float(traj.t_s[chk.verified_slots]),
                notes=ctx.notes + texts(out.slacks),
            )
    return replace(best, stats=replace(best.stats, ms=run.elapsed_ms(), iterations=iterations))


def as_solution(tr: Trajectory, problem: ScaProblem) -> QpSolution:
    """A verified plan as a solution of ``problem`` (same horizon, no slack): whose active rows start the polish."""
    k_sn = problem.bits_required.size
    return QpSolution(
        p=tr.p, v=tr.v, a=tr.a, j=tr.j, objective=float("nan"), effort=float("nan"),
        slack_obstacle=np.zeros(tr.n_slots + 1), slack_rate=np.zeros(k_sn), slack_data=np.zeros(k_sn),
        status=QpStatus.OPTIMAL,
    )


def short_of(run: PlanRun, result: PlanResult, window: int | None = None) -> PlanResult:
    """``result`` (feasible for the servable SNs) re-checked against all the data still required.

    ``window``: a bounded head's pin (the flight checks' last slot).
    """
    tr = result.trajectory
    chk = run.check(tr, per_slot_jammers(run.ctx, tr.p), run.required, window=window)
    return replace(
        result,
        feasible=chk.feasible,
        why=chk.reasons,
        sensors=chk.sensors,
        min_clearance_m=chk.min_clearance_m,
        stats=replace(result.stats, status="converged" if chk.feasible else "infeasible"),
        verified_until_s=float(tr.t_s[chk.verified_slots]),
    )


def infeasible(
    run: PlanRun, reasons: tuple[InfeasibleReason, ...], outcome: ScaOutcome | None, iterations: int
) -> PlanResult:
    """The result when no attempt passed the exact check: the last SCA iterate (or the state alone) and why.

    When the time budget ended the attempts, the first reason says so and the status is ``budget``.
    """
    ctx, state = run.ctx, run.state
    ms = run.elapsed_ms()
    if outcome is not None:
        sol = outcome.solution
        traj = trajectory_of(state.t_s, run.mission.planner.slot_s, sol)
        stats = SolveStats(
            ms=ms, iterations=iterations, status="infeasible", objective=sol.effort, initializer=ctx.initializer
        )
    else:
        p = np.asarray(state.p, dtype=float)[None, :]
        traj = Trajectory(t_s=np.array([state.t_s]), p=p, v=state.v[None, :], a=state.a[None, :], j=np.zeros((0, 3)))
        stats = SolveStats(
            ms=ms, iterations=iterations, status="failed", objective=float("nan"), initializer=ctx.initializer
        )
    chk = run.check(traj, ctx.jammers_xyh, run.required, from_state=False)
    why = reasons or (NoPlanPassed(),)
    if run.budget_hit:
        why = (BudgetExhausted(run.deadline.budget_ms, ms), *reasons)
        stats = replace(stats, status="budget")
    return PlanResult(
        trajectory=traj,
        feasible=False,
        why=why,
        sensors=chk.sensors,
        corridors=run.corridors,
        min_clearance_m=chk.min_clearance_m,
        stats=stats,
        verified_until_s=float(traj.t_s[chk.verified_slots]),
        notes=ctx.notes,
    )
