"""The planner a flight uses, chosen by ``mission.planner.initializer`` (docs/mission-format.md: cfc | astar | dwa).

``cfc`` is the paper's method (corridor initial path, Algorithm 2-3, then SCA);
``astar`` is the paper's first baseline (grid A* initial path, then the same
SCA); ``dwa`` is its second baseline (dynamic window approach, no SCA). All
three answer the same :class:`ReplannerLike` protocol, so they fly through the
same runtime, link and SITL.
"""

from __future__ import annotations

from typing import Protocol

from numpy.typing import ArrayLike

from companion.planning.types import JammerEstimate, PlanResult, VehicleState
from uavdc.errors import PlanningError
from uavdc.mission import Mission

__all__ = ["PLANNERS", "ReplannerLike", "make_replanner"]

PLANNERS = ("cfc", "astar", "dwa")


class ReplannerLike(Protocol):
    """One receding-horizon step from the measured state within ``budget_ms`` of wall time.

    Never raises on infeasibility. ``budget_ms`` (``math.inf``: none) is the time
    budget of the step; see :meth:`~companion.planning.replanner.Replanner.replan`.
    """

    def replan(
        self, state: VehicleState, jammers: list[JammerEstimate], bits_remaining: ArrayLike, *, budget_ms: float = ...
    ) -> PlanResult: ...

    def plan_ahead(
        self, state: VehicleState, jammers: list[JammerEstimate], bits_remaining: ArrayLike, *, budget_ms: float = ...
    ) -> PlanResult:
        """The first plan of a flight, from the hover ``state``; see
        :meth:`~companion.planning.replanner.Replanner.plan_ahead`."""
        ...


def make_replanner(mission: Mission, planner: str | None = None) -> ReplannerLike:
    """The replanner for ``planner`` (default: the mission's ``planner.initializer``)."""
    name = planner or mission.planner.initializer
    if name == "cfc":
        from companion.planning.replanner import Replanner

        return Replanner(mission)
    if name == "astar":
        from companion.planning.baselines.astar import build_astar_initial_path
        from companion.planning.replanner import Replanner

        return Replanner(mission, builder=build_astar_initial_path, initializer="astar")
    if name == "dwa":
        from companion.planning.baselines.dwa import DwaPlanner

        return DwaPlanner(mission)
    raise PlanningError(f"unknown planner '{name}' (one of {', '.join(PLANNERS)})")
