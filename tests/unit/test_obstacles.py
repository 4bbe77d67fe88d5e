"""Obstacle clearance (eq. 44) and the path correction (Algorithm 3)."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from companion.planning.obstacles import (
    correct_path,
    min_clearance_m,
    point_margins_m,
    segment_clear,
    segment_clearance_m,
    segments_clear,
)
from uavdc.mission import Mission, load_mission, parse_mission

ROOT = Path(__file__).resolve().parents[2]
MISSIONS = sorted((ROOT / "missions").glob("*.json"))


def _with_obstacles(obstacles: list[dict[str, Any]], **vehicle: float) -> Mission:
    raw = json.loads((ROOT / "missions" / "paper-no-jamming.json").read_text())
    raw["obstacles"] = obstacles
    raw["vehicle"].update(vehicle)
    return parse_mission(raw)


def _straight(m: Mission, n: int) -> np.ndarray:
    s, g = np.array(m.start), np.array(m.goal)
    return s + np.linspace(0.0, 1.0, n + 1)[:, None] * (g - s)


def test_point_margin_is_eq44() -> None:
    m = _with_obstacles([{"id": "o", "center": [100.0, 0.0], "radius_m": 20.0, "height_m": 50.0}])
    sd = m.vehicle.safe_distance_m
    pts = np.array([[100.0, 45.0, 30.0], [100.0, 10.0, 30.0], [100.0, 10.0, 75.0], [100.0, 0.0, 61.0]])
    margins = point_margins_m(pts, m)[:, 0]
    assert margins == pytest.approx([45.0 - 20.0 - sd, max(10.0 - 30.0, 30.0 - 60.0), 75.0 - 60.0, 1.0])
    for p, mg in zip(pts, margins, strict=True):
        assert m.is_safe(p, m.obstacles[0]) == (mg >= 0.0)
    assert min_clearance_m(pts, m) == pytest.approx(min(margins))
    assert min_clearance_m(pts, _with_obstacles([])) == math.inf


def test_exact_segment_test_agrees_with_dense_sampling() -> None:
    m = load_mission(ROOT / "missions" / "multi-sensor.json")
    rng = np.random.default_rng(5)
    sd = m.vehicle.safe_distance_m
    disagreements = 0
    blocked = 0
    for _ in range(400):
        ob = m.obstacles[int(rng.integers(len(m.obstacles)))]
        c = np.array([*ob.center, 0.0])
        a = c + np.array([*rng.uniform(-80.0, 80.0, 2), rng.uniform(0.0, 120.0)])
        b = a + np.array([*rng.uniform(-120.0, 120.0, 2), rng.uniform(-60.0, 60.0)])
        exact = segment_clear(a, b, ob, sd)
        t = np.linspace(0.0, 1.0, 4001)[:, None]
        q = a + t * (b - a)
        horiz = np.hypot(q[:, 0] - ob.center[0], q[:, 1] - ob.center[1]) >= ob.radius_m + sd
        dense = bool(np.all(horiz | (q[:, 2] >= ob.height_m + sd)))
        blocked += not exact
        # Dense sampling can miss a sliver the exact test sees, never the other way round.
        if exact and not dense:
            disagreements += 10
        elif dense and not exact:
            disagreements += 1
    assert blocked > 80
    assert disagreements <= 3


@pytest.mark.parametrize("path", MISSIONS, ids=lambda p: p.stem)
def test_correction_clears_every_segment_on_every_mission(path: Path) -> None:
    m = load_mission(path)
    rng = np.random.default_rng(11)
    for n in (10, 25, 60):
        raw = _straight(m, n)
        # A wiggle so that points also land in obstacles sideways of the straight line.
        wiggly = raw.copy()
        wiggly[1:-1, :2] += rng.normal(0.0, 25.0, (n - 1, 2))
        for pts in (raw, wiggly):
            out = correct_path(pts, m, step_m=1.0)
            assert out.shape == pts.shape
            assert np.array_equal(out[0], pts[0]) and np.array_equal(out[-1], pts[-1])
            assert np.array_equal(out[:, 2], pts[:, 2])  # sideways only
            assert segments_clear(out, m)
            assert segment_clearance_m(out, m, step_m=0.25) >= -1e-9
            assert min_clearance_m(out, m) >= 0.0


def test_tower_too_tall_to_overfly_is_flown_around() -> None:
    m = _with_obstacles([{"id": "tower", "center": [250.0, 0.0], "radius_m": 30.0, "height_m": 400.0}], h_max_m=200.0)
    pts = _straight(m, 30)
    assert not segments_clear(pts, m)
    out = correct_path(pts, m)
    assert segments_clear(out, m)
    assert float(np.max(np.abs(out[:, 1]))) >= 40.0 - 1e-6  # went round: r + safe distance


def test_neighbouring_and_overlapping_obstacles() -> None:
    m = _with_obstacles(
        [
            {"id": "a", "center": [200.0, 5.0], "radius_m": 25.0, "height_m": 100.0},
            {"id": "b", "center": [235.0, -10.0], "radius_m": 25.0, "height_m": 120.0},
            {"id": "c", "center": [300.0, 40.0], "radius_m": 20.0, "height_m": 80.0},
            {"id": "d", "center": [300.0, -40.0], "radius_m": 20.0, "height_m": 80.0},
        ]
    )
    for n in (12, 40, 100):
        out = correct_path(_straight(m, n), m, step_m=0.5)
        assert segments_clear(out, m)
        assert segment_clearance_m(out, m, step_m=0.2) >= -1e-9


def test_points_above_an_obstacle_are_left_alone() -> None:
    m = _with_obstacles([{"id": "low", "center": [250.0, 0.0], "radius_m": 20.0, "height_m": 15.0}])
    pts = _straight(m, 20)  # at 30 m, above 15 + 10
    assert segments_clear(pts, m)
    assert np.array_equal(correct_path(pts, m), pts)


def test_correct_path_rejects_bad_shapes() -> None:
    m = load_mission(ROOT / "missions" / "paper-static-jamming.json")
    with pytest.raises(ValueError):
        correct_path(np.zeros((5, 2)), m)


@pytest.mark.parametrize(("gap_m", "threads"), [(4.0, False), (16.0, True)])
def test_a_gap_narrower_than_the_safe_distance_is_flown_around(gap_m: float, threads: bool) -> None:
    # Two towers too tall to overfly either side of the route; the gap between their inflated discs
    # (radius 20 + safe distance 10) is gap_m wide. The straight line through it is legal either way.
    y = 30.0 + 0.5 * gap_m
    towers = [
        {"id": f"t{i}", "center": [250.0, side * y], "radius_m": 20.0, "height_m": 400.0}
        for i, side in enumerate((1.0, -1.0))
    ]
    m = _with_obstacles(towers, h_max_m=200.0)
    assert m.vehicle.safe_distance_m == 10.0
    pts = _straight(m, 40)
    assert segments_clear(pts, m)
    out = correct_path(pts, m)
    assert segments_clear(out, m)
    if threads:
        assert np.array_equal(out, pts)
    else:
        # Round the pair: where the path passes the towers it is outside both inflated discs' span.
        near = np.abs(out[:, 0] - 250.0) < 10.0
        assert near.any() and float(np.min(np.abs(out[near, 1]))) >= y + 30.0 - 1e-6
