"""A long plan as a sweep of bounded windows: :func:`plan_in_windows`.

The SCA subproblem P1 (Section 3.2) has a slot per δ of the horizon, and a
long dwell is mostly slots of hovering: 20 Mbit at 35 kbit/s is about 600 slots
of the same state. Solving P1 on all of them costs time that grows faster than
the horizon (the condensed QP is dense in the jerks) and buys nothing: while the
vehicle hovers, the plan has nothing to optimise. So a long offline plan is
made the way the receding horizon flies it (:mod:`~companion.planning.pipeline.guide`):

1. the first window is a cold plan bounded to ``cap`` slots: a head optimised
   from the start and pinned to the guide (the initial path of Algorithms 2-3
   with every dwell sized by the exact rate: approach, hover at the best point,
   leave);
2. from the head's pinned end, the plan beyond is the next window's warm start
   (the head's data rows ask for what the rest does not collect);
3. where the rest begins with the vehicle at rest at one point (a hover), those
   slots are taken as they are: they satisfy the dynamics (12)-(14) with zero
   jerk, and the exact check at the end verifies them with the rest;
4. the last window reaches the goal at rest with the SCA on its whole horizon; when the plan
   will not be polished whole (5.), that window is compressed (its horizon is the guide's
   timing) and polished like a whole-horizon plan;
5. a swept plan of at most SWEEP_POLISH_SLOTS slots, with no more than SWEEP_POLISH_HOVER_SLOTS
   hover slots taken as they were, is then iterated whole for SWEEP_POLISH_ITERS iterations
   (:func:`~companion.planning.pipeline.finish.polish`), which frees the pins the windows were
   held to (multi-sensor: the effort falls by 32 %, to a fixed point of Algorithm 4).

So the number of SCA subproblems grows with the manoeuvres and no window has more
than ``cap`` slots, whatever the data volume (nor has the polish, of a short plan
only, more than SWEEP_POLISH_SLOTS). The whole trajectory then passes
the same exact check as any plan (:func:`~companion.planning.check.check_trajectory`:
the flight from its start, the data of every SN by the exact rate (11), the end).
What the sweep gives up is the horizon compression of the whole-horizon plan
(:func:`~companion.planning.pipeline.finish.compress`): its timing is the guide's.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray

from companion.planning.context import per_slot_jammers
from companion.planning.pipeline.finish import compress, polish
from companion.planning.pipeline.horizon import MIN_SLOTS
from companion.planning.pipeline.plan import plan_from_state
from companion.planning.pipeline.request import PlanOptions, PlanRequest, PlanTools
from companion.planning.pipeline.run import PlanRun
from companion.planning.sca import effort
from companion.planning.types import PlanResult, SolveStats, SolveStatus, Trajectory, VehicleState

__all__ = [
    "SWEEP_ABOVE_SLOTS",
    "SWEEP_CAP_SLOTS",
    "SWEEP_POLISH_HOVER_SLOTS",
    "SWEEP_POLISH_ITERS",
    "SWEEP_POLISH_PROX",
    "SWEEP_POLISH_SLOTS",
    "Sweep",
    "dwell_slots",
    "plan_in_windows",
    "slice_trajectory",
    "still_run",
    "sweeps",
]

FloatArray = NDArray[np.float64]

# Slots of one window's head (the in-flight replans' bound, companion.planning.replanner.HORIZON_SLOTS).
SWEEP_CAP_SLOTS = 40
# Plans whose whole-horizon SCA would have more dwell slots than this are swept. The whole-horizon
# problem has the initial path's horizon, whose dwell Algorithm 2 sizes at r_th (Q / (r_th δ)
# slots), and its cost and its plan's length grow with it (bench.data_volume, one SN next to a
# static jammer: 1 Mbit planned 127 s long in 0.75 s, 2 Mbit 429 s long in 7 s, against bounds of
# 54 s and 81 s); the sweep's guide sizes the dwell by the exact rate. Below it, the whole-horizon
# plan with its horizon compression is the faster mission (paper-static-jamming: 34 s against 55 s).
SWEEP_ABOVE_SLOTS = 3 * SWEEP_CAP_SLOTS
# A swept plan of at most this many slots is polished whole at the end (the condensed QP's cost grows
# with the cube of the slots: multi-sensor's 142 slots take about 0.1 s; the long dwells keep their windows).
SWEEP_POLISH_SLOTS = 200
# ... and which took no more hover slots as they were than this (a long hover stays out of the SCA).
SWEEP_POLISH_HOVER_SLOTS = 20
# ... in at most this many SCA iterations, from this proximal weight and down to it (below
# ``ScaConfig.prox_min``: the windows' plan is verified, so the trust region need not hold it back;
# from prox_min the iterates crept, multi-sensor 102 iterations to converge; from 1e-6 it converges in
# 17, and the four swept shipped plans end within 0.5 % of the CVXPY reference, bench.convergence).
SWEEP_POLISH_ITERS = 20
SWEEP_POLISH_PROX = 1e-6
# A state is at rest below these (m/s, m/s², m): a hover's slots are copies of one state.
REST_TOL = 1e-6


@dataclass(frozen=True, slots=True)
class Sweep:
    """How a swept plan was made: windows solved by the SCA, hover slots taken as they were."""

    windows: int
    hover_slots: int
    trace: tuple[str, ...]


def slice_trajectory(traj: Trajectory, first: int, last: int) -> Trajectory:
    """Slots ``first``..``last`` of ``traj`` (states inclusive; jerks between them)."""
    return Trajectory(
        t_s=traj.t_s[first : last + 1],
        p=traj.p[first : last + 1],
        v=traj.v[first : last + 1],
        a=traj.a[first : last + 1],
        j=traj.j[first:last],
    )


def still_run(traj: Trajectory) -> int:
    """How many slots from the first the trajectory stays at its first state at rest (0 if it is moving)."""
    p0 = traj.p[0]
    moving = (
        (np.linalg.norm(traj.v, axis=1) > REST_TOL)
        | (np.linalg.norm(traj.a, axis=1) > REST_TOL)
        | (np.linalg.norm(traj.p - p0, axis=1) > REST_TOL)
    )
    first_moving = int(np.argmax(moving)) if np.any(moving) else traj.p.shape[0]
    return max(first_moving - 1, 0)


def _joined(parts: list[Trajectory], t0_s: float, slot_s: float) -> Trajectory:
    """The parts (each starting at the state the previous one ends in) as one trajectory from ``t0_s``."""
    p = np.vstack([parts[0].p, *(q.p[1:] for q in parts[1:])])
    v = np.vstack([parts[0].v, *(q.v[1:] for q in parts[1:])])
    a = np.vstack([parts[0].a, *(q.a[1:] for q in parts[1:])])
    j = np.vstack([q.j for q in parts]) if parts else np.zeros((0, 3))
    return Trajectory(t_s=t0_s + slot_s * np.arange(p.shape[0], dtype=float), p=p, v=v, a=a, j=j)


def _collected(run: PlanRun, part: Trajectory) -> FloatArray:
    """(K,) bits the part's slots 1.. collect, by the exact rate (11) where it reaches r_th."""
    if part.p.shape[0] < 2:
        return np.zeros(run.bits.size)
    jam = per_slot_jammers(run.ctx, part.p)[1:]
    rate = run.ctx.channel.effective_rate_bps
    return np.array([float(np.sum(rate(part.p[1:], k, jam))) * part.slot_s for k in range(run.bits.size)])


def _state_at(traj: Trajectory, n: int) -> VehicleState:
    return VehicleState(p=traj.p[n].copy(), v=traj.v[n].copy(), a=traj.a[n].copy(), t_s=float(traj.t_s[n]))


@dataclass(slots=True)
class _Progress:
    """What the sweep has so far: the parts of the trajectory and how they were made."""

    parts: list[Trajectory] = field(default_factory=list)
    steps: list[str] = field(default_factory=list)
    windows: int = 0
    hover_slots: int = 0
    iterations: int = 0
    converged: bool = True
    gap: float = 0.0  # the largest remaining gap of a window that stopped at max_iters
    first: PlanResult | None = None  # the first window's plan (its corridors and notes)

    def sweep(self) -> Sweep:
        return Sweep(self.windows, self.hover_slots, tuple(self.steps))


def sweeps(request: PlanRequest, tools: PlanTools) -> bool:
    """A plan of ``request`` is made as a sweep: the CFC initial path, more than SWEEP_ABOVE_SLOTS dwell slots."""
    return tools.builder is None and dwell_slots(request) > SWEEP_ABOVE_SLOTS


def dwell_slots(request: PlanRequest) -> int:
    """The dwell slots of the whole-horizon plan: Σ_k ceil(Q_k / (r_th δ)), as Algorithm 2 sizes them."""
    ctx = request.context
    per_slot = ctx.channel.min_rate_bps * ctx.mission.planner.slot_s
    bits = np.maximum(np.asarray(request.bits_remaining, dtype=float), 0.0)
    return int(np.sum(np.ceil(bits / per_slot)))


def plan_in_windows(
    request: PlanRequest,
    options: PlanOptions,
    *,
    tools: PlanTools,
    cap: int = SWEEP_CAP_SLOTS,
) -> tuple[PlanResult, Sweep]:
    """The plan from ``request.state`` as a sweep of windows of at most ``cap`` slots (the module docstring).

    ``options`` are those of every window (its ``horizon_cap`` is ``cap``; no
    compression: a window's horizon is the guide's). Never raises on
    infeasibility: a window that finds no plan ends the sweep with its reasons.
    """
    opts = replace(options, horizon_cap=cap, compress=False)
    run = PlanRun(request, opts, tools, [])
    t_start = tools.clock()
    slot = run.mission.planner.slot_s
    state, bits, warm = request.state, run.bits.copy(), request.warm
    done = _Progress()
    failed: PlanResult | None = None
    while True:
        if warm is not None and (still := still_run(warm)) >= MIN_SLOTS and warm.n_slots - still > MIN_SLOTS:
            # A hover: its slots are copies of one state at rest; nothing to optimise.
            done.parts.append(slice_trajectory(warm, 0, still))
            bits = np.maximum(bits - _collected(run, done.parts[-1]), 0.0)
            done.hover_slots += still
            done.steps.append(f"hover{still}")
            state, warm = _state_at(warm, still), slice_trajectory(warm, still, warm.n_slots)
            continue
        window_trace: list[str] = []
        result = plan_from_state(PlanRequest.of(run.ctx, state, bits, warm), opts, tools=tools, trace=window_trace)
        done.windows += 1
        done.steps.extend(window_trace)
        done.iterations += result.stats.iterations
        done.converged &= result.stats.status in ("converged", "trivial")
        if result.stats.gap == result.stats.gap:  # not NaN
            done.gap = max(done.gap, result.stats.gap)
        done.first = done.first or result
        traj = result.trajectory
        pin = min(round((result.verified_until_s - float(traj.t_s[0])) / slot), traj.n_slots)
        if not result.feasible or pin >= traj.n_slots:
            total = sum(q.n_slots for q in done.parts) + traj.n_slots
            if result.feasible and not _polished_whole(total, done.hover_slots):
                # The last window reaches the goal at rest on its whole horizon, but at the guide's
                # timing: compressed and polished here, since the whole plan will not be.
                traj = _finished_end(run, opts, state, bits, result).trajectory
            done.parts.append(traj)
            failed = None if result.feasible else result
            break
        done.parts.append(slice_trajectory(traj, 0, pin))
        bits = np.maximum(bits - _collected(run, done.parts[-1]), 0.0)
        state, warm = _state_at(traj, pin), slice_trajectory(traj, pin, traj.n_slots)
    result = _result(run, done, failed, t_start)
    if result.feasible and _polished_whole(result.trajectory.n_slots, done.hover_slots) and not run.out_of_time():
        # Short enough to iterate whole, and no long hover that the sweep kept out of the SCA: free the pins
        # the windows were held to (Algorithm 4 to its tolerance from the swept plan, kept only if it passes
        # the exact check). Not compressed: its trials cost more than the cold plan's budget
        # (docs/planning-at-scale.md).
        polished = polish(run, result, max_iters=SWEEP_POLISH_ITERS, prox=SWEEP_POLISH_PROX)
        if polished.trajectory is not result.trajectory:
            done.steps.append("polish")
            result = replace(polished, notes=result.notes)
    return result, done.sweep()


def _polished_whole(n_slots: int, hover_slots: int) -> bool:
    """A swept plan this long, with this many hover slots taken as they were, is polished whole."""
    return n_slots <= SWEEP_POLISH_SLOTS and hover_slots <= SWEEP_POLISH_HOVER_SLOTS


def _finished_end(
    run: PlanRun, opts: PlanOptions, state: VehicleState, bits: FloatArray, result: PlanResult
) -> PlanResult:
    """The last window's plan (from ``state``, for ``bits``, to the goal at rest) compressed and polished."""
    end = PlanRun(PlanRequest.of(run.ctx, state, bits), opts, run.tools, [])
    end.set_corridors(result.corridors)
    end.leave_out(end.hopeless())
    if end.out_of_time():
        return result
    compressed = compress(end, result, guide_timed=True)
    return polish(end, compressed, max_iters=SWEEP_POLISH_ITERS, prox=SWEEP_POLISH_PROX)


def _result(run: PlanRun, done: _Progress, failed: PlanResult | None, t_start: float) -> PlanResult:
    """The swept trajectory with its exact check (with the failing window's reasons first)."""
    traj = _joined(done.parts, float(run.state.t_s), run.mission.planner.slot_s)
    if done.first is not None:
        run.set_corridors(done.first.corridors)  # the SNs Algorithm 1 found unservable keep their reasons
    chk = run.check(traj, per_slot_jammers(run.ctx, traj.p))
    feasible = failed is None and chk.feasible
    why = (
        ()
        if feasible
        else (() if failed is None else failed.why)
        + tuple(r for r in chk.reasons if failed is None or r not in failed.why)
    )
    status: SolveStatus = "infeasible"
    if feasible:
        status = "converged" if done.converged else "max_iters"
    weights = np.asarray(run.mission.planner.weights, dtype=float)
    stats = SolveStats(
        ms=(run.tools.clock() - t_start) * 1e3,
        iterations=done.iterations,
        status=status,
        objective=effort(weights, traj.v, traj.a, traj.j),
        initializer=run.ctx.initializer,
        gap=0.0 if done.converged else done.gap,
    )
    first_notes = () if done.first is None else done.first.notes
    swept = (
        f"planned in {done.windows} windows of at most {run.options.horizon_cap} slots"
        f" and {done.hover_slots} hover slots taken as they were"
    )
    return PlanResult(
        trajectory=traj,
        feasible=feasible,
        why=why,
        sensors=chk.sensors,
        corridors=() if done.first is None else done.first.corridors,
        min_clearance_m=chk.min_clearance_m,
        stats=stats,
        verified_until_s=float(traj.t_s[chk.verified_slots]),
        notes=(*dict.fromkeys(run.ctx.notes + first_notes), swept),
    )
