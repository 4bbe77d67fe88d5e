"""The shipped missions' offline plans are the plans of the reference main (objective to 1e-5 relative).

``tests/data/golden/plan_objectives.json`` holds, per shipped mission and initializer, the objective,
feasibility and SCA iteration count of the whole-horizon ``companion plan`` (first: before the planning
pipeline was restructured; regenerated since when the polish began at the smallest proximal weight).
A refactor must reproduce them; a deliberate change to the method regenerates the file
(``scripts/gen_golden_plans.py``) and says why in its commit.

The whole-horizon pipeline is held to them (``sweep=False``): ``companion plan`` sweeps a long plan in
bounded windows instead (multi-sensor.json and three-sensors-long-dwell.json are long enough), and
that path has its own tests (``test_plan_sweep.py``).

The tolerance is what survives another CPU: the file was made on an Intel Xeon (AVX-512 kernels in
numpy's OpenBLAS), and on an AMD EPYC (AVX2 only) the same code, packages and iteration counts give
objectives up to 6e-7 apart (paper-data-1m/cfc); 1e-9 held on one machine only. A change to the method
moves them by far more, and the iteration counts are held exactly.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from companion.planning.planner import plan_mission
from uavdc.mission import load_mission

ROOT = Path(__file__).resolve().parents[2]
GOLDEN = json.loads((ROOT / "tests" / "data" / "golden" / "plan_objectives.json").read_text())


@pytest.mark.parametrize("key", sorted(GOLDEN))
def test_plan_objective_matches_reference(key: str) -> None:
    stem, initializer = key.split("/")
    want = GOLDEN[key]
    result = plan_mission(load_mission(ROOT / "missions" / f"{stem}.json"), initializer=initializer, sweep=False)
    assert result.feasible == want["feasible"]
    assert result.stats.iterations == want["iterations"]
    assert result.stats.objective == pytest.approx(want["objective"], rel=1e-5)
