"""The oracle yardstick of closed-loop flights: ``python -m bench.oracle`` prints where the time goes.

The plan made with the true jammer trajectories is the yardstick.

``companion plan --oracle`` (:func:`~companion.planning.planner.plan_mission` with ``oracle=True``)
plans the mission from its start at rest knowing where every jammer will be at every slot. Its
*transit* (leaving the start to reaching the goal, with the record's 5 m tolerance,
:func:`plan_transit_s`) is what a flight's ``transit_s`` (docs/flight-record.md) is compared with:
a closed-loop planner that only sees bearings cannot beat it by more than the tracking's luck.
The oracle plans within the same flight envelope as the flights (the mission's limits cut to the
autopilot's defaults, :class:`~companion.runtime.envelope.FlightEnvelope`: PX4's MPC_XY_VEL_MAX of
12 m/s, 80 % of it planned, against the paper's 25 m/s), else it would be a faster vehicle.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from bench.seeding import seeded
from bench.stats import CellStats, MeanStd, mean_std
from companion.motion import mission_jammers_at
from companion.planning.planner import plan_mission
from companion.planning.replanner import Replanner
from companion.planning.types import JammerEstimate, PlanResult, VehicleState
from companion.review.metrics import GOAL_TOLERANCE_M
from companion.runtime.autopilot import Flavour
from companion.runtime.envelope import FlightEnvelope, autopilot_limits
from companion.runtime.replan_loop import AHEAD_BUDGET_MS
from uavdc.mission import Mission

__all__ = ["flown_mission", "oracle_markdown", "oracle_transits", "plan_transit_s", "stages"]

# A CFC flight's transit within this much of the oracle's counts as close to it (the bar).
ORACLE_BAR = 0.20


def plan_transit_s(plan: PlanResult, mission: Mission) -> float | None:
    """Leaving the start to reaching the goal along the plan (the record's rule: within 5 m, 3-D)."""
    tr = plan.trajectory
    near_goal = np.linalg.norm(tr.p - np.asarray(mission.goal, dtype=float)[None, :], axis=1) <= GOAL_TOLERANCE_M
    if not plan.feasible or not np.any(near_goal):
        return None
    arrival = int(np.argmax(near_goal))
    near_start = np.linalg.norm(tr.p[: arrival + 1] - np.asarray(mission.start, dtype=float)[None, :], axis=1)
    depart = int(np.flatnonzero(near_start <= GOAL_TOLERANCE_M)[-1]) if np.any(near_start <= GOAL_TOLERANCE_M) else 0
    return float(tr.t_s[arrival] - tr.t_s[depart])


def flown_mission(mission: Mission, flavour: Flavour = Flavour.PX4) -> Mission:
    """``mission`` with the limits a flight plans with: cut to ``flavour``'s default parameters."""
    return FlightEnvelope.of(mission, autopilot_limits(flavour, {})).apply(mission)


def oracle_transits(base: Mission, seeds: int, flavour: Flavour = Flavour.PX4) -> list[float | None]:
    """The oracle plan's transit for every benchmark seed of ``base`` (:func:`bench.seeding.seeded`)."""
    out: list[float | None] = []
    for seed in range(seeds):
        mission = flown_mission(seeded(base, seed), flavour)
        out.append(plan_transit_s(plan_mission(mission, oracle=True), mission))
    return out


def _gap(flown: MeanStd | None, oracle: MeanStd | None) -> str:
    if flown is None or oracle is None or oracle.mean <= 0:
        return "-"
    return f"{flown.mean / oracle.mean - 1.0:+.1%}"


def oracle_markdown(oracles: Mapping[str, Sequence[float | None]], cells: Mapping[tuple[str, str], CellStats],
                    planners: Sequence[str]) -> tuple[str, list[dict[str, Any]]]:
    """The table of flown transit against the oracle plan's, per environment and planner, and its rows."""
    head = ["mission", "oracle plan transit [s]", *(f"{p} transit [s] (gap)" for p in planners)]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    rows: list[dict[str, Any]] = []
    for mission, values in oracles.items():
        oracle = mean_std(values)
        cols = [mission, "-" if oracle is None else f"{oracle.mean:.1f} ± {oracle.std:.1f}"]
        row: dict[str, Any] = {"mission": mission, "oracle_transit_s": None if oracle is None else oracle.as_dict()}
        for p in planners:
            cell = cells.get((mission, p))
            flown = None if cell is None else cell.metrics.get("transit_s")
            cols.append("-" if flown is None else f"{flown.mean:.1f} ± {flown.std:.1f} ({_gap(flown, oracle)})")
            row[p] = None if flown is None else {**flown.as_dict(), "gap": _gap(flown, oracle)}
        lines.append("| " + " | ".join(cols) + " |")
        rows.append(row)
    return "\n".join(lines) + "\n", rows


def stages(mission: Mission) -> dict[str, float | None]:
    """Transit of the oracle plan, the whole-horizon plan (jammers at t = 0) and the two first in-flight plans.

    The first in-flight plan is what the companion plans from the hover after the climb
    (:meth:`~companion.planning.replanner.Replanner.plan_ahead`: the whole mission, compressed, within
    its first-plan budget); the bounded one is a receding-horizon replan from there (a 40-slot head
    pinned to the guide), the first plan before the plan ahead existed. Jammers exact at their t = 0
    positions.
    """
    flown = flown_mission(mission)
    bits = np.array([s.data_bits for s in flown.sensors], dtype=float)
    jams = [JammerEstimate(index=i, position=np.array(p, dtype=float), height_m=flown.jammers[i].height_m, radius_m=0.0)
            for i, p in enumerate(mission_jammers_at(flown, 0.0)) if p is not None]
    hover = VehicleState.at_rest(flown.start)
    ahead = Replanner(flown).plan_ahead(hover, jams, bits, budget_ms=AHEAD_BUDGET_MS)
    bounded = Replanner(flown).replan(hover, jams, bits, budget_ms=math.inf)
    return {
        "oracle": plan_transit_s(plan_mission(flown, oracle=True), flown),
        "whole_horizon": plan_transit_s(plan_mission(flown, sweep=False), flown),
        "first_in_flight": plan_transit_s(ahead, flown),
        "bounded_first": plan_transit_s(bounded, flown),
    }


def main(argv: Sequence[str] | None = None) -> int:
    from pathlib import Path

    from bench.claims import ENVIRONMENTS
    from uavdc.mission import load_mission

    root = Path(__file__).resolve().parent.parent
    print("| mission | oracle plan | whole-horizon plan, jammers at t = 0 | first in-flight plan (plan ahead) "
          "| a bounded first plan (40-slot head + guide) |")
    print("|---|---|---|---|---|")
    for name in ENVIRONMENTS.values():
        st = stages(load_mission(root / "missions" / f"{name}.json"))
        cols = ["-" if v is None else f"{v:.0f} s" for v in st.values()]
        print(f"| {name} | " + " | ".join(cols) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
