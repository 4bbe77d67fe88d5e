"""The state one plan's steps share: the request, the data asked of the plan, corridors, initial path."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from companion.planning.budget import Deadline
from companion.planning.check import CheckResult, check_trajectory
from companion.planning.context import PlanContext
from companion.planning.initial_path import build_initial_path
from companion.planning.pipeline.guide import dwell_request, hover_height_m, trim_dwell
from companion.planning.pipeline.horizon import MIN_SLOTS
from companion.planning.pipeline.request import PlanOptions, PlanRequest, PlanTools
from companion.planning.qp.protocol import QpSolution, QpSolver
from companion.planning.sca import ScaProblem
from companion.planning.types import Corridor, InitialPath, Trajectory, Unservable, VehicleState
from uavdc.mission import Mission

__all__ = ["PlanRun", "trajectory_of"]

FloatArray = NDArray[np.float64]


def trajectory_of(t0_s: float, slot_s: float, sol: QpSolution, tail: Trajectory | None = None) -> Trajectory:
    """The trajectory of a subproblem solution, followed by the fixed tail of a receding head."""
    if tail is None:
        p, v, a, j = sol.p, sol.v, sol.a, sol.j
    else:
        h = sol.j.shape[0]
        p = np.vstack([sol.p, tail.p[h + 1 :]])
        v = np.vstack([sol.v, tail.v[h + 1 :]])
        a = np.vstack([sol.a, tail.a[h + 1 :]])
        j = np.vstack([sol.j, tail.j[h:]])
    return Trajectory(t_s=t0_s + slot_s * np.arange(p.shape[0], dtype=float), p=p, v=v, a=a, j=j)


class PlanRun:
    """One plan in the making: its inputs and what the steps found so far.

    ``bits`` is the data asked of the plan: ``required`` (the request's) with the
    SNs that have no corridor set to 0 (:meth:`leave_out`), which no retry could
    serve. ``warm`` is the request's warm start if it is long enough to use. The
    initial path is built on first use: a warm replan that succeeds needs only
    the corridors. ``deadline`` is the plan's time budget; :meth:`out_of_time`
    is what the steps ask between iterations, attempts and trials.
    """

    def __init__(self, request: PlanRequest, options: PlanOptions, tools: PlanTools, trace: list[str]) -> None:
        self.request = request
        self.options = options
        self.tools = tools
        self.trace = trace
        self.t_start = tools.clock()
        warm = request.warm
        self.warm: Trajectory | None = warm if warm is not None and warm.n_slots >= MIN_SLOTS else None
        self.required: FloatArray = request.bits_remaining
        self.bits: FloatArray = request.bits_remaining
        self.corridors: tuple[Corridor | Unservable, ...] = ()
        self.unservable: dict[int, str] = {}
        self._initial: InitialPath | None = None
        self._guide: InitialPath | None = None
        self.deadline: Deadline = options.deadline or Deadline(tools.clock)
        self.verified = False  # some iterate of this plan passed the exact check
        self.budget_hit = False  # the deadline stopped a step of this plan

    @property
    def ctx(self) -> PlanContext:
        return self.request.context

    @property
    def mission(self) -> Mission:
        return self.request.context.mission

    @property
    def state(self) -> VehicleState:
        return self.request.state

    @property
    def max_iters(self) -> int:
        return self.options.max_iters or self.mission.planner.sca_max_iters

    def elapsed_ms(self) -> float:
        return (self.tools.clock() - self.t_start) * 1e3

    def out_of_time(self) -> bool:
        """The budget has run out (and, with ``budget_waits_for_plan``, some iterate passed the exact check)."""
        if not self.deadline.expired():
            return False
        if self.options.budget_waits_for_plan and not self.verified:
            return False
        self.budget_hit = True
        return True

    def initial_path(self) -> InitialPath:
        """Algorithms 2-3 from the state for the data asked now (built once)."""
        if self._initial is None:
            self._initial = self._build(self.bits)
        return self._initial

    def guide_path(self) -> InitialPath:
        """The initial path with its dwell sized by the exact rate along it (receding-horizon plans; built once).

        See :func:`~companion.planning.pipeline.guide.trim_dwell`: approach, hover at
        the corridor's best point, leave, sized by the exact rate; Algorithm 2 is
        asked for that much data (:func:`~companion.planning.pipeline.guide.dwell_request`).
        """
        if self._guide is None:
            hover_h = hover_height_m(self.mission, self.options.config)
            ask = dwell_request(self.ctx, self.bits, hover_h)
            init = self.initial_path() if ask is None else self._build(ask)
            self._guide = trim_dwell(self.ctx, init, self.bits, hover_h)
        return self._guide

    def plan_path(self) -> InitialPath:
        """The path a cold plan starts from: :meth:`guide_path` for a receding horizon, else :meth:`initial_path`."""
        return self.guide_path() if self.options.horizon_cap is not None else self.initial_path()

    def _build(self, bits: FloatArray) -> InitialPath:
        ctx = self.ctx
        build = self.tools.builder or build_initial_path
        radius = ctx.jammer_radius_m if ctx.jammer_radius_m.size else None
        return build(
            ctx.mission,
            ctx.channel,
            self.state,
            ctx.jammers_xyh,
            bits,
            jammer_radius_m=radius,
            jammer_ids=list(ctx.jammer_ids),
        )

    def set_corridors(self, corridors: tuple[Corridor | Unservable, ...]) -> None:
        self.corridors = corridors
        self.unservable = {c.sensor_index: c.reason for c in corridors if isinstance(c, Unservable)}

    def hopeless(self) -> list[int]:
        """SNs that still need data but have no corridor: every plan for them is infeasible."""
        return [k for k in self.unservable if k < self.bits.size and self.bits[k] > 0.0]

    def leave_out(self, sensors: list[int]) -> None:
        """Plan for the other SNs only (their shortfall is reported at the end)."""
        self.bits = self.bits.copy()
        self.bits[sensors] = 0.0

    def solver(self, problem: ScaProblem) -> QpSolver:
        """The pool's QP backend for ``problem`` (its kept active set aligned to the plan's start)."""
        return self.tools.pool.get(problem, t_s=self.state.t_s)

    def check(
        self,
        traj: Trajectory,
        jammers: FloatArray,
        bits: FloatArray | None = None,
        *,
        from_state: bool = True,
        window: int | None = None,
    ) -> CheckResult:
        """The exact check of ``traj`` for ``bits`` (default: the data asked of the plan).

        ``window``: the optimised head's last slot of a receding-horizon plan (the
        flight checks stop there; see :func:`~companion.planning.check.check_trajectory`).
        """
        ctx = self.ctx
        return check_trajectory(
            ctx.mission,
            ctx.channel,
            traj,
            jammers,
            self.bits if bits is None else bits,
            start=self.state if from_state else None,
            unservable=self.unservable,
            window=window,
        )
