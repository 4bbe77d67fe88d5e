"""Regenerate ``tests/data/golden/plan_objectives.json`` (``python scripts/gen_golden_plans.py``).

For a deliberate change to the planning method only: the file holds, per shipped mission and
initializer, what the whole-horizon ``companion plan`` gives (``sweep=False``); the commit that
regenerates it says why the plans changed.
"""

from __future__ import annotations

import json
from pathlib import Path

from companion.planning.planner import plan_mission
from uavdc.mission import load_mission

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "tests" / "data" / "golden" / "plan_objectives.json"


def main() -> None:
    golden = {}
    for path in sorted((ROOT / "missions").glob("*.json")):
        mission = load_mission(path)
        for initializer in ("cfc", "astar"):
            result = plan_mission(mission, initializer=initializer, sweep=False)
            golden[f"{path.stem}/{initializer}"] = {
                "objective": result.stats.objective,
                "feasible": result.feasible,
                "iterations": result.stats.iterations,
                "n_slots": int(result.trajectory.t_s.shape[0]),
            }
    OUT.write_text(json.dumps(golden, indent=1) + "\n")


if __name__ == "__main__":
    main()
