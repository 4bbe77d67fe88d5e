"""One SCA attempt: its reference on a horizon, the subproblem, Algorithm 4, the exact check.

:func:`run_attempt` makes the :class:`~companion.planning.pipeline.policy.Attempt`
the policy asked for and reports a verdict on it:

1. :func:`reference_for`: the horizon N and the SCA's first reference p^r —
   the warm start (the previous plan shifted), its own solution with hovers
   where it fell short (rewarm), or the initial path stretched to N (cold); and
   the worst-case jammers along it. With a ``horizon_cap`` a longer plan is a
   bounded head and a tail (:mod:`~companion.planning.pipeline.guide`): the
   warm start's own tail, or the jerk-consistent guide of the rewarm's or the
   cold initial path's positions beyond the head;
2. :func:`problem_for`: the subproblem P1 (Section 3.2) on that reference;
3. :func:`solve`: Algorithm 4 with the pool's QP backend; a numerical failure is
   retried once with the CVXPY reference (:func:`~companion.planning.qp.fallback.reference_fallback`);
4. the exact check of every iterate Algorithm 4 offers (with the tail of a
   bounded head; its flight checks cover the head), and of the plan kept.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from companion.planning.check import CheckResult
from companion.planning.context import per_slot_jammers
from companion.planning.pipeline.guide import guide_trajectory, pin_slot, with_hovers
from companion.planning.pipeline.horizon import MIN_SLOTS, hover_for_shortfall, initial_horizon, resample, stretch
from companion.planning.pipeline.policy import Attempt, AttemptKind, Checked, Unsolved, Verdict
from companion.planning.pipeline.run import PlanRun, trajectory_of
from companion.planning.qp.fallback import reference_fallback
from companion.planning.qp.protocol import QpSolution, QpSolver
from companion.planning.reasons import InfeasibleKind, SubproblemFailed, texts
from companion.planning.sca import ScaOutcome, ScaProblem, effort, polytope_limits, run_sca, update_masks
from companion.planning.types import PlanResult, SensorOutcome, SolveStats, Trajectory
from uavdc.errors import SolverFailed

__all__ = [
    "AttemptResult",
    "CheckedIterates",
    "Memory",
    "Reference",
    "data_short",
    "problem_for",
    "reference_for",
    "run_attempt",
    "solve",
]

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

# A bounded head's tail is given hovers when head and tail would collect less than this much more
# than the data asked (the SCA's data rows ask for 3 % more; the exact check for the data itself).
REPAIR_MARGIN = 0.05
# Below this speed a state of a plan counts as a hover (a dwell the plan stops for).
HOVER_MPS = 0.5


@dataclass(frozen=True, slots=True)
class Memory:
    """What a later attempt takes from the last one that produced a plan (a rewarm continues from it)."""

    positions: FloatArray | None = None  # the whole trajectory's positions
    sensors: tuple[SensorOutcome, ...] = ()  # its exact check per SN
    trajectory: Trajectory | None = None  # the whole trajectory (a bounded rewarm continues from it)
    data_short: bool = False  # its check found an SN short of data (a cold retry sizes the dwell at r_th)
    kind: AttemptKind | None = None  # the last attempt's, solved or not


@dataclass(frozen=True, slots=True)
class Reference:
    """Where an attempt's SCA starts.

    ``head`` (pin, bits): the SCA optimises slots 0..pin only, ending in the state
    of ``tail`` at the pin, and must collect ``bits`` (what the tail beyond does
    not). ``tail`` is the whole-horizon trajectory whose slots beyond the pin are
    kept as they are.
    """

    n_slots: int  # the plan's horizon
    p_init: FloatArray  # reference of the optimised slots (a bounded head's only)
    kappa: BoolArray | None  # data slots (None: where the exact rate on p_init reaches r_th)
    jam_slots: FloatArray  # (N+1, J, 3) worst-case jammers along the whole reference
    head: tuple[int, FloatArray] | None = None
    tail: Trajectory | None = None

    @property
    def window(self) -> int | None:
        """The last slot the flight checks cover (the pin), None for the whole horizon."""
        return None if self.head is None else self.head[0]


@dataclass(frozen=True, slots=True)
class AttemptResult:
    """An attempt's verdict for the policy, and the checked plan (None when no backend solved it)."""

    verdict: Verdict
    result: PlanResult | None = None
    outcome: ScaOutcome | None = None  # Algorithm 4's run
    window: int | None = None  # the flight checks' last slot (a bounded head's pin)


def _hovers(tr: Trajectory) -> bool:
    """Some state of ``tr`` before its last MIN_SLOTS is at rest (below HOVER_MPS): it stops on the way."""
    inner = tr.v[1 : max(tr.v.shape[0] - MIN_SLOTS, 1)]
    return bool(inner.size) and bool(np.any(np.linalg.norm(inner, axis=1) < HOVER_MPS))


def _bounded(run: PlanRun, n_slots: int) -> bool:
    cap = run.options.horizon_cap
    return cap is not None and n_slots > cap + MIN_SLOTS


def _headed(
    run: PlanRun, tail: Trajectory, p_head: FloatArray, kappa: BoolArray | None, *, repair: bool = False
) -> Reference:
    """A bounded head on ``tail``: pinned at :func:`~companion.planning.pipeline.guide.pin_slot`, asked for the rest.

    ``p_head`` is the reference of the head's slots (at least up to the cap).
    ``repair``: when the head's reference and the tail together collect less than
    the data asked (the jammers moved), the tail gets the hovers it lacks first
    (:func:`~companion.planning.pipeline.guide.with_hovers`; its slots up to the
    pin and the two after stay as they are).
    """
    cap = run.options.horizon_cap
    assert cap is not None
    pin = pin_slot(tail, cap, polytope_limits(run.mission, run.options.config), run.mission, lowest=MIN_SLOTS)
    ref = np.vstack([p_head[: pin + 1], tail.p[pin + 1 :]])
    ref[0] = run.state.p
    jam_slots = per_slot_jammers(run.ctx, ref)
    rates = _rates(run, ref, jam_slots)
    if repair and np.any(run.bits > 0):
        got = np.sum(rates, axis=1) * run.mission.planner.slot_s
        if np.any(got + 1e-6 < run.bits * (1.0 + REPAIR_MARGIN) * (run.bits > 0)):
            grown = with_hovers(run.ctx, tail, run.bits * (1.0 + REPAIR_MARGIN), got, from_slot=pin + 3)
            if grown is not tail:
                run.trace.append(f"hover+{grown.n_slots - tail.n_slots}")
                tail = grown
                ref = np.vstack([p_head[: pin + 1], tail.p[pin + 1 :]])
                ref[0] = run.state.p
                jam_slots = per_slot_jammers(run.ctx, ref)
                rates = _rates(run, ref, jam_slots)
    # What the tail collects (slots pin+1..N) is not asked of the head.
    tail_bits = np.sum(rates[:, pin:], axis=1) * run.mission.planner.slot_s
    need = np.where(run.bits > 0.0, np.maximum(run.bits - tail_bits, 0.0), run.bits)
    return Reference(
        n_slots=tail.n_slots,
        p_init=ref[: pin + 1],
        kappa=None if kappa is None else kappa[:, : pin + 1],
        jam_slots=jam_slots,
        head=(pin, need),
        tail=tail,
    )


def _rates(run: PlanRun, ref: FloatArray, jam_slots: FloatArray) -> FloatArray:
    """(K, N): the exact rate (11) of every SN at slots 1..N of ``ref``, counted where it reaches r_th."""
    rate = run.ctx.channel.effective_rate_bps
    if ref.shape[0] < 2:
        return np.zeros((run.bits.size, 0))
    return np.array([rate(ref[1:], k, jam_slots[1:]) for k in range(run.bits.size)]).reshape(run.bits.size, -1)


def _guided(run: PlanRun, guide: FloatArray, kappa: BoolArray | None) -> Reference:
    """A bounded head on the jerk-consistent guide of ``guide`` (the vehicle's position first)."""
    g = guide.copy()
    g[0] = run.state.p
    tail = guide_trajectory(g, run.state.t_s, run.mission.planner.slot_s)
    if kappa is not None:
        kappa = np.concatenate([kappa, kappa[:, -1:]], axis=1)  # the guide's extra slot at rest
    return _headed(run, tail, tail.p, kappa)


def reference_for(run: PlanRun, attempt: Attempt, memory: Memory) -> Reference:
    """The horizon and first reference of ``attempt`` (see the module docstring)."""
    bits = run.bits
    n_slots = attempt.n_slots
    kappa: BoolArray | None = None
    warm = run.warm
    if attempt.kind is AttemptKind.WARM:
        assert warm is not None
        p_init = warm.p.copy()
        if (
            not np.any(bits > 0)
            and _hovers(warm)
            and (n_init := initial_horizon(run.initial_path(), run.state, run.mission)) < n_slots
        ):
            # All data collected: no reason to keep a dwell's horizon; fly to the goal. (Only a plan
            # that still hovers is worth the initial path, Algorithms 2-3, which costs more than the SCA.)
            if _bounded(run, n_init):
                guide, kappa = stretch(run.initial_path(), n_init)
                return _guided(run, guide, kappa)
            n_slots = n_init
            p_init = resample(warm.p, n_slots)
        elif _bounded(run, warm.n_slots):
            # Receding horizon: optimise the next slots only, the shifted plan beyond stays as it is.
            return _headed(run, warm, warm.p, None, repair=True)
    elif attempt.kind is AttemptKind.REWARM:
        assert memory.positions is not None
        if memory.trajectory is not None and _bounded(run, memory.trajectory.n_slots):
            # Continue from the warm attempt's plan (its horizon is the tail's: not resampled), with
            # hovers where it fell short.
            base = memory.trajectory
            got = np.array([s.bits_collected for s in memory.sensors]) if memory.sensors else np.zeros(bits.size)
            grown = with_hovers(run.ctx, base, bits * (1.0 + REPAIR_MARGIN), got, from_slot=1)
            return _headed(run, grown, grown.p, None)
        p_init = hover_for_shortfall(run.ctx, resample(memory.positions, n_slots), bits, memory.sensors)
        n_slots = p_init.shape[0] - 1
        if _bounded(run, n_slots):
            return _guided(run, p_init, None)
    else:
        # A receding-horizon plan's initial path has its dwell sized by the exact rate, unless a
        # cold plan on it already fell short of data; its horizon is its own (not a warm start's),
        # or the policy's when it grew that of an earlier cold attempt.
        capped = run.options.horizon_cap is not None
        sized_short = memory.data_short and memory.kind is AttemptKind.COLD
        init = run.guide_path() if capped and not sized_short else run.initial_path()
        n_init = initial_horizon(init, run.state, run.mission)
        n_slots = max(n_slots, n_init) if not capped or memory.kind is AttemptKind.COLD else n_init
        p_init, kappa = stretch(init, n_slots)
        if _bounded(run, n_slots):
            return _guided(run, p_init, kappa)
    jam_slots = per_slot_jammers(run.ctx, p_init)
    return Reference(n_slots=n_slots, p_init=p_init, kappa=kappa, jam_slots=jam_slots)


def problem_for(run: PlanRun, ref: Reference, clearance_scale: float) -> ScaProblem:
    """The subproblem on ``ref``: the whole horizon to the goal at rest, or a bounded head ending in the tail."""
    ctx, config = run.ctx, run.options.config
    if ref.head is None:
        return ScaProblem.build(
            ctx.mission,
            ctx.channel,
            run.state,
            ref.n_slots,
            ref.jam_slots,
            run.bits,
            config=config,
            clearance_scale=clearance_scale,
        )
    n_head, bits = ref.head
    tail = ref.tail
    assert tail is not None
    return ScaProblem.build(
        ctx.mission,
        ctx.channel,
        run.state,
        n_head,
        ref.jam_slots[: n_head + 1],
        bits,
        config=config,
        clearance_scale=clearance_scale,
        end=(tail.p[n_head], tail.v[n_head], tail.a[n_head]),
    )


class CheckedIterates:
    """The exact check as an SCA ``accept``: each iterate checked once (its trajectory with the tail).

    ``window`` is the flight checks' last slot (a bounded head's pin). An iterate
    that passes tells the run (:attr:`PlanRun.verified`: the budget may stop it now).
    """

    def __init__(
        self, run: PlanRun, jammers: FloatArray, tail: Trajectory | None = None, window: int | None = None
    ) -> None:
        self._run = run
        self._jammers = jammers
        self._tail = tail
        self._window = window
        self._seen: list[tuple[QpSolution, Trajectory, CheckResult]] = []

    def __call__(self, sol: QpSolution) -> bool:
        return self.of(sol)[1].feasible

    def of(self, sol: QpSolution) -> tuple[Trajectory, CheckResult]:
        """The trajectory of ``sol`` (with the tail) and its exact check."""
        for seen, traj, chk in self._seen:
            if seen is sol:
                return traj, chk
        run = self._run
        traj = trajectory_of(run.state.t_s, run.mission.planner.slot_s, sol, self._tail)
        chk = run.check(traj, self._jammers, window=self._window)
        if chk.feasible:
            run.verified = True
        # The last two checked (the one kept is usually among them; an older one is checked again).
        self._seen = [*self._seen[-1:], (sol, traj, chk)]
        return traj, chk


def solve(
    run: PlanRun, problem: ScaProblem, ref: Reference, kappa: BoolArray, attempt: Attempt, checks: CheckedIterates
) -> tuple[ScaOutcome, tuple[str, ...]] | SubproblemFailed:
    """Algorithm 4 on ``problem`` from ``ref``: the outcome and its notes, or why no backend solved it.

    Every iterate is exact-checked when the attempt stops at the first that
    passes, or when the plan has a time budget (then the best one is kept).
    """
    accept = checks if attempt.accept_first or run.deadline.bounded else None
    tol = run.mission.planner.sca_tol
    solver = run.solver(problem)

    def sca(with_solver: QpSolver) -> ScaOutcome:
        return run_sca(
            problem,
            ref.p_init,
            kappa,
            with_solver,
            max_iters=attempt.max_iters,
            tol=tol,
            accept=accept,
            stop_at_first=attempt.accept_first,
            stop=run.out_of_time,
        )

    try:
        return sca(solver), ()
    except SolverFailed as exc:
        backend = run.tools.pool.backend
        fallback = reference_fallback(backend, problem, solver) if run.options.reference_fallback else None
        if fallback is None:
            return SubproblemFailed(problem.n_slots, str(exc))
        # The embedded solver can fail numerically where the conic reference does not.
        run.trace.append("fallback")
        note = f"QP backend {backend.value} failed ({exc}); solved with the reference model"
        try:
            out = sca(fallback)
        except SolverFailed as exc2:
            return SubproblemFailed(problem.n_slots, str(exc2))
        return out, (note,)


def run_attempt(run: PlanRun, attempt: Attempt, memory: Memory, iterations: int) -> AttemptResult:
    """Make ``attempt``; ``iterations`` are the SCA iterations of the plan's earlier attempts."""
    ref = reference_for(run, attempt, memory)
    if ref.head is not None:
        run.trace.append(f"head{ref.head[0]}")
    problem = problem_for(run, ref, attempt.clearance_scale)
    kappa = ref.kappa
    if kappa is None:
        # Warm start: the data slots are where the shifted plan already collects.
        kappa, _, _ = update_masks(problem, ref.p_init, None, None)
    checks = CheckedIterates(run, ref.jam_slots, ref.tail if ref.head is not None else None, ref.window)
    solved = solve(run, problem, ref, kappa, attempt, checks)
    if isinstance(solved, SubproblemFailed):
        return AttemptResult(verdict=Unsolved(ref.n_slots, solved), window=ref.window)
    outcome, notes = solved
    # The best iterate that passed the exact check, else the last one (which did not).
    kept = outcome.best if outcome.best is not None else outcome.solution
    traj, chk = checks.of(kept)
    stats = SolveStats(
        ms=run.elapsed_ms(),
        iterations=iterations + outcome.iterations,
        status="converged" if outcome.converged or outcome.accepted else "max_iters",
        objective=effort(problem.weights, traj.v, traj.a, traj.j),
        initializer=run.ctx.initializer,
        gap=0.0 if outcome.converged else outcome.gap,
    )
    slacks = outcome.slacks if kept is outcome.solution else ()
    result = PlanResult(
        trajectory=traj,
        feasible=chk.feasible,
        why=chk.reasons,
        sensors=chk.sensors,
        corridors=run.corridors,
        min_clearance_m=chk.min_clearance_m,
        stats=stats,
        verified_until_s=float(traj.t_s[chk.verified_slots]),
        notes=run.ctx.notes + notes + texts(slacks),
    )
    verdict = Checked(ref.n_slots, chk.reasons, slacks)
    return AttemptResult(verdict=verdict, result=result, outcome=outcome, window=ref.window)


def data_short(result: PlanResult) -> bool:
    """The plan's exact check found an SN short of data."""
    return any(r.kind is InfeasibleKind.DATA_SHORT for r in result.why)
