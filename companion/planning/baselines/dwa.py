"""Dynamic window approach (the paper's second baseline). Being written; raises until then."""

from __future__ import annotations

from numpy.typing import ArrayLike

from companion.errors import PlanningError
from companion.mission import Mission
from companion.planning.types import JammerEstimate, PlanResult, VehicleState


class DwaPlanner:
    def __init__(self, mission: Mission) -> None:
        self.mission = mission

    def replan(self, state: VehicleState, jammers: list[JammerEstimate], bits_remaining: ArrayLike) -> PlanResult:
        raise PlanningError("the dwa planner is not available yet")
