"""The oracle plan: the true jammer trajectories slot by slot; a mission without ``sim`` is refused."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from bench.oracle import plan_transit_s
from companion.motion import jammers_xy
from companion.planning.context import oracle_context, per_slot_jammers
from companion.planning.planner import plan_mission
from uavdc.errors import UsageError
from uavdc.mission import load_mission, parse_mission

ROOT = Path(__file__).resolve().parents[2]


def test_oracle_puts_every_jammer_on_its_true_trajectory_slot_by_slot() -> None:
    m = load_mission(ROOT / "missions" / "paper-dynamic-jamming.json")
    ctx = oracle_context(m)
    jam = per_slot_jammers(ctx, np.zeros((30, 3)))
    for n in (0, 7, 29):
        assert np.allclose(jam[n, :, :2], jammers_xy(m, n * m.planner.slot_s))
    assert not np.allclose(jam[0], jam[29])  # they move


def test_oracle_plan_is_checked_against_the_moving_jammers() -> None:
    m = load_mission(ROOT / "missions" / "paper-dynamic-jamming.json")
    oracle = plan_mission(m, oracle=True)
    assert oracle.feasible, oracle.reasons
    transit = plan_transit_s(oracle, m)
    assert transit is not None and 0.0 < transit <= float(oracle.trajectory.t_s[-1])
    # The plan that assumes the jammers stay where they are at t = 0 is a different plan.
    frozen = plan_mission(m)
    n = min(frozen.trajectory.p.shape[0], oracle.trajectory.p.shape[0])
    assert frozen.trajectory.n_slots != oracle.trajectory.n_slots or not np.allclose(
        frozen.trajectory.p[:n], oracle.trajectory.p[:n]
    )


def test_oracle_without_a_sim_block_is_one_line_and_exit_2(tmp_path: Path) -> None:
    raw = load_mission(ROOT / "missions" / "paper-static-jamming.json").model_dump(mode="json")
    raw.pop("sim")
    with pytest.raises(UsageError, match="no sim block"):
        oracle_context(parse_mission(raw))
    path = tmp_path / "nosim.json"
    path.write_text(json.dumps(raw))
    done = subprocess.run([sys.executable, "-m", "companion", "plan", str(path), "--out", str(tmp_path / "p.json"),
                           "--oracle"], capture_output=True, text=True, timeout=120, check=False)
    assert done.returncode == 2
    assert len(done.stderr.strip().splitlines()) == 1 and "no sim block" in done.stderr
    assert not (tmp_path / "p.json").exists()
