"""Grid A* initial path (the paper's first baseline). Being written; raises until then."""

from __future__ import annotations

from typing import Any

from companion.errors import PlanningError
from companion.planning.types import InitialPath


def build_astar_initial_path(*args: Any, **kwargs: Any) -> InitialPath:
    raise PlanningError("the astar initializer is not available yet")
