"""The offline global plan of ``companion plan`` (docs/cli.md): :func:`plan_mission`.

From ``mission.start`` at rest with the jammers at t0 (the truth from
``mission.sim`` when present, else ``prior``; a jammer with neither is absent,
with a note), through the planning pipeline of
:func:`~companion.planning.pipeline.plan.plan_from_state` with its offline
options (attempts iterated to the tolerance, the horizon compressed towards
minimum time, then polished), or — for a long plan — as a sweep of bounded
windows (:mod:`~companion.planning.pipeline.sweep`). The plan file is
:func:`~companion.planning.plan_file.plan_to_json`.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from companion.planning.context import context_for, oracle_context
from companion.planning.pipeline.plan import plan_from_state
from companion.planning.pipeline.request import InitialPathBuilder, PlanOptions, PlanRequest, PlanTools
from companion.planning.pipeline.sweep import plan_in_windows, sweeps
from companion.planning.qp.pool import SolverPool
from companion.planning.qp.protocol import QpBackend
from companion.planning.types import JammerEstimate, PlanResult, VehicleState
from uavdc.errors import PlanningError
from uavdc.mission import Mission

__all__ = ["plan_mission"]


def plan_mission(
    mission: Mission,
    *,
    initializer: str = "cfc",
    t0_s: float = 0.0,
    jammers: list[JammerEstimate] | None = None,
    backend: QpBackend | str = QpBackend.DENSE_DAQP,
    builder: InitialPathBuilder | None = None,
    compress: bool = True,
    sweep: bool | None = None,
    pool: SolverPool | None = None,
    oracle: bool = False,
    clock: Callable[[], float] = time.perf_counter,
) -> PlanResult:
    """The offline global plan from ``mission.start`` at rest.

    Jammers: ``jammers`` if given, else their positions at ``t0_s`` (truth from
    ``mission.sim``, else ``prior``; unknown ones are absent, with a note).
    ``initializer`` is "cfc" (the corridors' initial path, Algorithms 2-3) or
    "astar" (the grid A* baseline). ``backend`` names the QP backend
    (:class:`~companion.planning.qp.protocol.QpBackend`; PlanningError for another
    name). ``compress`` shortens the initial path's generous horizon towards
    minimum time (:func:`~companion.planning.pipeline.finish.compress`); without
    it N is the initial path's. ``sweep``: plan in bounded windows
    (:func:`~companion.planning.pipeline.sweep.plan_in_windows`); None does so when
    the whole-horizon problem would have more than SWEEP_ABOVE_SLOTS dwell slots (a long dwell) and the initial path
    is the CFC one. ``pool``: the QP backends to plan with (default: a new pool of
    ``backend``). ``oracle``: plan with the simulator's true jammer trajectories
    (:func:`~companion.planning.context.oracle_context`; UsageError without a ``sim``
    block), the whole horizon from t0 (the yardstick of closed-loop flights). Infeasibility is reported in the result
    (``feasible=False``, ``reasons``).
    """
    if initializer == "astar" and builder is None:
        from companion.planning.baselines.astar import build_astar_initial_path

        builder = build_astar_initial_path
    elif initializer != "cfc":
        raise PlanningError(f"initializer '{initializer}' is not a global planner (use cfc or astar)")
    pool = pool or SolverPool(QpBackend.parse(backend))
    if oracle:
        ctx = oracle_context(mission, t0_s=t0_s, initializer=initializer)
        sweep = False  # every plan of the whole horizon starts at t0: the slots' times are the path's
    else:
        ctx = context_for(mission, jammers, t0_s=t0_s, initializer=initializer)
    bits = np.array([s.data_bits for s in mission.sensors], dtype=float)
    request = PlanRequest.of(ctx, VehicleState.at_rest(mission.start, t_s=t0_s), bits)
    tools = PlanTools(pool=pool, builder=builder, clock=clock)
    if sweep is None:
        sweep = sweeps(request, tools)
    if sweep:
        return plan_in_windows(request, PlanOptions(), tools=tools)[0]
    return plan_from_state(request, PlanOptions(compress=compress), tools=tools)
