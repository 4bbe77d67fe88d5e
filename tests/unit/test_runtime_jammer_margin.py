"""The margin corridors keep from the jammer estimates: a fixed 1 σ or a chance constraint on the covariance."""

from __future__ import annotations

import json
from pathlib import Path
from statistics import NormalDist

import numpy as np
import pytest

from companion.runtime.jammers import PLAN_SIGMA, JammerService, margin_sigmas
from uavdc.mission import MissionValidationError, load_mission, parse_mission

MISSION = load_mission(Path(__file__).resolve().parents[2] / "missions" / "paper-dynamic-jamming.json")


def _with_confidence(p: float | None) -> dict:
    doc = json.loads(MISSION.model_dump_json())
    doc["planner"]["corridor_confidence"] = p
    return doc


def test_the_chance_margin_is_the_one_sided_normal_quantile() -> None:
    assert margin_sigmas(None) == PLAN_SIGMA == 1.0
    assert margin_sigmas(0.95) == pytest.approx(1.6449, abs=1e-4)
    assert margin_sigmas(0.8413) == pytest.approx(1.0, abs=1e-3)  # the fixed 1 σ is an 84 % chance
    # P(offset along a direction > margin) for a Gaussian of that σ is 1 - p
    rng = np.random.default_rng(0)
    draws = rng.standard_normal(200_000)
    assert float(np.mean(draws > margin_sigmas(0.9))) == pytest.approx(0.1, abs=0.003)


@pytest.mark.parametrize("p", [None, 0.95, 0.99])
def test_planner_estimates_are_inflated_by_the_missions_margin(p: float | None) -> None:
    mission = parse_mission(_with_confidence(p))
    service = JammerService(mission, view=None, clock=lambda: 0.0)  # type: ignore[arg-type]
    tracked = service.tracker.known_estimates(0.0)
    planned = service.planner_estimates(0.0)
    assert len(planned) == len(tracked) == len(mission.jammers)
    z = 1.0 if p is None else NormalDist().inv_cdf(p)
    for t, q in zip(tracked, planned, strict=True):
        assert q.radius_m == pytest.approx(t.radius_m * z / 3.0)  # the tracker's radius is 3 σ
        assert np.array_equal(q.position, t.position)


@pytest.mark.parametrize("p", [0.5, 1.0, 1.2])
def test_a_confidence_outside_its_range_is_named(p: float) -> None:
    with pytest.raises(MissionValidationError) as info:
        parse_mission(_with_confidence(p))
    assert any(e.startswith("planner.corridor_confidence:") for e in info.value.errors), info.value.errors
