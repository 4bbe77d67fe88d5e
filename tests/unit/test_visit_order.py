"""The visit order: exact over subsets up to 8 sites (checked by brute force), costs that know the obstacles."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest

from companion.planning.context import context_for
from companion.planning.initial_path import build_initial_path
from companion.planning.ordering import (
    EXACT_MAX_SITES,
    best_order,
    exact_order,
    heuristic_order,
    order_cost,
    visit_order,
)
from companion.planning.types import VehicleState
from companion.planning.visit_costs import leg_length_m, visit_costs
from uavdc.mission import load_mission, parse_mission

ROOT = Path(__file__).resolve().parents[2]


def _random_costs(rng: np.random.Generator, n: int) -> np.ndarray:
    pts = rng.uniform(0, 500, size=(n + 2, 2))
    c = np.linalg.norm(pts[:, None] - pts[None], axis=2)
    return c + np.triu(rng.uniform(0, 80, size=c.shape), 1) + np.triu(rng.uniform(0, 80, size=c.shape), 1).T


@pytest.mark.parametrize("n", [1, 2, 3, 4, 5, 6])
def test_exact_order_matches_brute_force(n: int) -> None:
    rng = np.random.default_rng(n)
    for _ in range(20):
        c = _random_costs(rng, n)
        brute = min(order_cost(c, p) for p in itertools.permutations(range(n)))
        got = exact_order(c)
        assert sorted(got) == list(range(n))
        assert order_cost(c, got) == pytest.approx(brute, rel=1e-12)


def test_heuristic_is_never_better_than_exact_and_the_dispatch_switches_beyond_8() -> None:
    rng = np.random.default_rng(8)
    gaps = []
    for _ in range(10):
        c = _random_costs(rng, EXACT_MAX_SITES)
        exact, heur = order_cost(c, exact_order(c)), order_cost(c, heuristic_order(c))
        assert heur >= exact - 1e-9
        gaps.append(heur / exact - 1.0)
    assert max(gaps) < 0.5  # 2-opt is a fair heuristic, not a random order
    with pytest.raises(ValueError, match="up to 8"):
        exact_order(_random_costs(rng, EXACT_MAX_SITES + 1))
    assert sorted(best_order(_random_costs(rng, 10))) == list(range(10))


def test_leg_around_a_tower_is_longer_than_the_straight_line() -> None:
    m = load_mission(ROOT / "missions" / "paper-static-jamming.json")  # tower1 at (120, 5), r 25, too tall
    straight = 240.0
    around = leg_length_m([0.0, 5.0], [240.0, 5.0], m, 30.0)
    r = 25.0 + m.vehicle.safe_distance_m
    assert straight < around < straight + np.pi * r
    assert leg_length_m([0.0, 200.0], [240.0, 200.0], m, 30.0) == pytest.approx(240.0)


def test_order_follows_flight_time_not_straight_lines() -> None:
    """Four SNs on both sides of a wall of towers: the straight-line order crosses it three times."""
    raw = load_mission(ROOT / "missions" / "paper-no-jamming.json").model_dump(mode="json")
    wall = range(-260, 101, 40)
    tower = {"radius_m": 20.0, "height_m": 300.0}
    raw["obstacles"] = [{"id": f"w{i}", "center": [250.0, y], **tower} for i, y in enumerate(wall)]
    xy = [(225.0, -118.0), (298.0, -166.0), (202.0, -101.0), (276.0, -89.0)]
    radio = {"tx_power_mw": 500.0, "data_bits": 50000}
    raw["sensors"] = [{"id": f"sn{i}", "position": [x, y, 0.0], **radio} for i, (x, y) in enumerate(xy)]
    m = parse_mission(raw)
    sites = [np.asarray(p, dtype=float) for p in xy]
    c = visit_costs(m, m.start[:2], m.goal[:2], sites, 30.0)
    order = exact_order(c)
    assert order_cost(c, order) == pytest.approx(min(order_cost(c, p) for p in itertools.permutations(range(4))))
    straight = visit_order(m.start[:2], m.goal[:2], np.array(sites))
    assert order_cost(c, order) < 0.8 * order_cost(c, straight)
    ctx = context_for(m, None)
    init = build_initial_path(
        m, ctx.channel, VehicleState.at_rest(m.start), ctx.jammers_xyh, [s.data_bits for s in m.sensors]
    )
    assert init.order == order  # the initial path visits them in that order
