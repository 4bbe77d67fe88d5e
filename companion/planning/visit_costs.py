"""The leg costs the visit order is chosen on: flight times that know obstacles, corridors and dwell stops.

A site is where the plan collects from an SN: the SN's own xy when its corridor
(Algorithm 1) contains it, else the corridor's point nearest it. A leg between
two sites (or from the start, or to the goal) is flown at the flight height
around the obstacles (:func:`leg_length_m`: the shortest way around each
cylinder it would cross), from rest to rest (a dwell stops at its hover; docs/paper-corrections.md, (57)
for the profile), so its cost is the minimum time of the corrected polyline's
length at v_max and a_max. The dwell times themselves do not depend on the
order and are left out. Straight-line distances, the order's former cost,
ignore all three.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from companion.planning.leg_profile import min_time_s
from companion.planning.obstacles import correct_path, segment_clear
from companion.planning.types import Corridor
from uavdc.mission import Mission

__all__ = ["LEG_STEP_M", "leg_length_m", "leg_time_s", "site_xy", "visit_costs"]

FloatArray = NDArray[np.float64]

# Points of a leg before Algorithm 3 corrects it (it moves points, so a leg needs a few).
LEG_STEP_M = 10.0


def site_xy(corridor: Corridor, sensor_xy: ArrayLike) -> FloatArray:
    """The SN's xy if ``corridor`` contains it, else the corridor's boundary point nearest it."""
    xy = np.asarray(sensor_xy, dtype=float)[:2]
    if bool(corridor.contains(xy)[0]):
        return xy.copy()
    poly = np.asarray(corridor.polygon, dtype=float)
    a, b = poly, np.roll(poly, -1, axis=0)
    d = b - a
    t = np.clip(np.einsum("ij,ij->i", xy[None, :] - a, d) / np.maximum(np.einsum("ij,ij->i", d, d), 1e-12), 0.0, 1.0)
    near = a + t[:, None] * d
    return np.asarray(near[int(np.argmin(np.linalg.norm(near - xy[None, :], axis=1)))], dtype=float)


def _around_disc_m(a: FloatArray, b: FloatArray, center: FloatArray, radius: float) -> float | None:
    """Length of the shortest path from a to b around the disc (tangent, arc, tangent); None if a or b is in it."""
    ra, rb = a - center, b - center
    da, db = float(np.linalg.norm(ra)), float(np.linalg.norm(rb))
    if da <= radius or db <= radius:
        return None
    angle = math.acos(max(-1.0, min(1.0, float(ra @ rb) / (da * db))))
    arc = angle - math.acos(radius / da) - math.acos(radius / db)
    if arc <= 0.0:  # the straight line does not touch the disc after all
        return float(np.linalg.norm(b - a))
    return math.sqrt(da * da - radius * radius) + math.sqrt(db * db - radius * radius) + radius * arc


def leg_length_m(a_xy: ArrayLike, b_xy: ArrayLike, mission: Mission, height_m: float) -> float:
    """Length of the leg from a to b at ``height_m`` around the obstacles it would cross (eq. 44).

    Each blocking cylinder (radius plus the safe distance) adds the detour of the
    shortest path around its disc; cylinders are taken one at a time (a leg that
    crosses several adds their detours), and a leg that starts or ends inside one
    is corrected by Algorithm 3 instead (:func:`~companion.planning.obstacles.correct_path`).
    """
    a = np.array([*np.asarray(a_xy, dtype=float)[:2], height_m])
    b = np.array([*np.asarray(b_xy, dtype=float)[:2], height_m])
    dist = float(np.linalg.norm(b - a))
    if dist < 1e-9:
        return 0.0
    safe = mission.vehicle.safe_distance_m
    length = dist
    for obs in mission.obstacles:
        if segment_clear(a, b, obs, safe):
            continue
        around = _around_disc_m(a[:2], b[:2], np.asarray(obs.center, dtype=float), obs.radius_m + safe)
        if around is None:
            n = max(math.ceil(dist / LEG_STEP_M), 2)
            pts = a[None, :] + np.linspace(0.0, 1.0, n + 1)[:, None] * (b - a)[None, :]
            path = correct_path(pts, mission)
            return float(np.sum(np.linalg.norm(np.diff(path, axis=0), axis=1)))
        length += around - dist
    return length


def leg_time_s(a_xy: ArrayLike, b_xy: ArrayLike, mission: Mission, height_m: float) -> float:
    """Minimum time from rest at a to rest at b at ``height_m`` along :func:`leg_length_m`."""
    veh = mission.vehicle
    return min_time_s(leg_length_m(a_xy, b_xy, mission, height_m), veh.v_max_mps, veh.a_max_mps2)


def visit_costs(
    mission: Mission, start_xy: ArrayLike, goal_xy: ArrayLike, sites: Sequence[ArrayLike], height_m: float
) -> FloatArray:
    """(n+2, n+2) leg times: sites 0..n-1, the start n, the goal n+1 (the layout of ``ordering``)."""
    pts = [np.asarray(s, dtype=float)[:2] for s in sites]
    pts += [np.asarray(start_xy, dtype=float)[:2], np.asarray(goal_xy, dtype=float)[:2]]
    m = len(pts)
    cost = np.zeros((m, m))
    for i in range(m):
        for j in range(i + 1, m):
            cost[i, j] = cost[j, i] = leg_time_s(pts[i], pts[j], mission, height_m)
    return cost
