"""The inputs of one plan, grouped: what to plan, how, and with which tools."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from companion.planning.budget import Deadline
from companion.planning.context import PlanContext
from companion.planning.corridor import KeptCorridors
from companion.planning.qp.pool import SolverPool
from companion.planning.sca import ScaConfig
from companion.planning.types import InitialPath, Trajectory, VehicleState

__all__ = ["InitialPathBuilder", "PlanOptions", "PlanRequest", "PlanTools"]

FloatArray = NDArray[np.float64]
# Algorithms 2-3 (or a baseline's initial path): build_initial_path's signature.
InitialPathBuilder = Callable[..., InitialPath]


@dataclass(frozen=True, slots=True)
class PlanRequest:
    """What to plan: from ``state``, in ``context``, collecting ``bits_remaining`` (K,).

    ``warm`` is a previous trajectory already shifted to start at ``state`` (same
    slot grid); when it is long enough it is the SCA's first reference instead of
    the initial path (whose horizon and dwell slots are still used).
    """

    context: PlanContext
    state: VehicleState
    bits_remaining: FloatArray
    warm: Trajectory | None = None

    @classmethod
    def of(
        cls, context: PlanContext, state: VehicleState, bits_remaining: object, warm: Trajectory | None = None
    ) -> PlanRequest:
        """A request with ``bits_remaining`` as a flat float array."""
        bits = np.asarray(bits_remaining, dtype=float).reshape(-1)
        return cls(context=context, state=state, bits_remaining=bits, warm=warm)


@dataclass(frozen=True, slots=True)
class PlanOptions:
    """How to plan. The defaults are the offline plan's; the replanner sets the receding-horizon ones.

    ``max_iters``: SCA iterations per attempt (None: the mission's ``sca_max_iters``).
    ``retries``: attempts after the first (a warm start, its continuation and cold
    plans with a wider clearance or a longer horizon; see
    :class:`~companion.planning.pipeline.policy.RetryPolicy`).
    ``compress``: shorten a feasible plan's horizon towards minimum time
    (:func:`~companion.planning.pipeline.finish.compress`).
    ``early_accept``: every SCA run stops at its first iterate that passes the exact
    check instead of iterating to the tolerance (receding-horizon replans, which
    keep iterating from it); without it, a compressed plan is iterated to the
    tolerance once at its final horizon (``polish``).
    ``warm_retry_iters``: when the warm start fails the exact check, the second
    attempt runs that many iterations from its solution (with a hover added for
    any data it fell short of) before the cold plans.
    ``horizon_cap``: no SCA run optimises more than this many slots. A longer
    plan optimises its head (up to ``horizon_cap`` slots, ending in a pinned
    state of the rest) and keeps the rest as a tail: the shifted previous plan,
    or a guide made from the initial path (:mod:`~companion.planning.pipeline.guide`);
    the data rows ask for what the tail does not collect, the head is checked for
    flight and the whole plan for the data and the end.
    ``deadline``: the plan's time budget (:class:`~companion.planning.budget.Deadline`);
    when it has run out the planner stops and returns the best plan that passed
    the exact check, or an infeasible result that says so. ``budget_waits_for_plan``:
    the budget does not stop the planner before some iterate passed the exact
    check (nothing to keep flying otherwise: the first plan).
    ``skip_unservable``: an SN that still needs data but has no corridor now is left out
    and the plan judged on the others (feasible when they and the end hold; its
    Unservable corridor says why): in flight it is skipped for now and taken back
    when a corridor returns. Off, the plan for the others is re-checked against all
    the data and reported infeasible with the shortfall (``companion plan``).
    ``reference_fallback``: an SCA run whose embedded QP backends failed
    numerically is repeated with the CVXPY reference model
    (:func:`~companion.planning.qp.fallback.reference_fallback`); a
    receding-horizon replan goes on to its next attempt instead (the conic model
    costs about a replan's budget).
    """

    max_iters: int | None = None
    retries: int = 2
    compress: bool = True
    early_accept: bool = False
    warm_retry_iters: int = 0
    horizon_cap: int | None = None
    config: ScaConfig | None = None
    deadline: Deadline | None = None
    budget_waits_for_plan: bool = False
    skip_unservable: bool = False
    reference_fallback: bool = True


def _default_pool() -> SolverPool:
    return SolverPool()


@dataclass(frozen=True, slots=True)
class PlanTools:
    """What plans are made with: the QP backends (kept across plans), the initial path, the clock.

    ``builder`` None is the paper's CFC initial path; a replan that starts warm
    then needs only the corridors. Another builder (a baseline's) also gives the
    corridors, so it is always asked. ``corridors``: corridors kept across
    replans and re-verified rather than re-cut when they still hold (a warm
    replan's; :class:`~companion.planning.corridor.KeptCorridors`); None cuts
    them afresh every plan.
    """

    pool: SolverPool = field(default_factory=_default_pool)
    builder: InitialPathBuilder | None = None
    clock: Callable[[], float] = time.perf_counter
    corridors: KeptCorridors | None = None
