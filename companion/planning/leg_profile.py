"""The speed profile of a straight leg (eqs. 55-57): accelerate at a_max, cruise at v_max, decelerate.

Algorithm 2 lays its legs out with it (:mod:`~companion.planning.initial_path`),
the guide of a receding horizon sizes its approaches and climbs with it
(:mod:`~companion.planning.pipeline.guide`), and the visit order costs legs by
its minimum time (:mod:`~companion.planning.visit_costs`).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["leg_positions", "min_time_s"]

FloatArray = NDArray[np.float64]


def _profile(dist_m: float, v0: float, v1: float, v_max: float, a_max: float) -> tuple[float, float, float, float]:
    """Trapezoid/triangle along dist_m from speed v0 to v1: (v0, v1, peak, total time)."""
    v0 = min(max(v0, 0.0), v_max, math.sqrt(v1 * v1 + 2.0 * a_max * dist_m))
    v1 = min(max(v1, 0.0), v_max, math.sqrt(v0 * v0 + 2.0 * a_max * dist_m))
    peak = min(v_max, math.sqrt(a_max * dist_m + 0.5 * (v0 * v0 + v1 * v1)))
    peak = max(peak, v0, v1)
    d1 = (peak * peak - v0 * v0) / (2.0 * a_max)
    d3 = (peak * peak - v1 * v1) / (2.0 * a_max)
    cruise = max(dist_m - d1 - d3, 0.0)  # docs/paper-corrections.md, (57): triangular when short, never negative
    t = (peak - v0) / a_max + (peak - v1) / a_max + (cruise / peak if peak > 0.0 else 0.0)
    return v0, v1, peak, t


def min_time_s(dist_m: float, v_max: float, a_max: float, v0: float = 0.0, v1: float = 0.0) -> float:
    """Minimum time of a straight leg of dist_m between speeds v0 and v1 (eqs. 55-56, continuous)."""
    return _profile(dist_m, v0, v1, v_max, a_max)[3]


def _arc(tau: FloatArray, dist_m: float, v0: float, v1: float, peak: float, a_max: float) -> FloatArray:
    """Distance travelled at times tau on the accelerate-cruise-decelerate profile (57)."""
    t1 = (peak - v0) / a_max
    d1 = v0 * t1 + 0.5 * a_max * t1 * t1
    t3 = (peak - v1) / a_max
    d3 = v1 * t3 + 0.5 * a_max * t3 * t3
    cruise = max(dist_m - d1 - d3, 0.0)
    tc = cruise / peak if peak > 0.0 else 0.0
    acc = v0 * tau + 0.5 * a_max * tau * tau
    cru = d1 + peak * (tau - t1)
    td = tau - t1 - tc
    dec = d1 + cruise + peak * td - 0.5 * a_max * td * td
    s = np.where(tau < t1, acc, np.where(tau < t1 + tc, cru, dec))
    return np.asarray(np.clip(s, 0.0, dist_m), dtype=float)


def leg_positions(
    p_from: ArrayLike, p_to: ArrayLike, slot_s: float, v_max: float, a_max: float, v0: float = 0.0, v1: float = 0.0
) -> FloatArray:
    """Slot positions (n, 3) of a full-speed leg, excluding p_from and ending exactly at p_to (eq. 57).

    The continuous profile takes T; it is sampled at n = ceil(T/δ) slots spread over
    the whole leg (the slot grid stretches it slightly, which only lowers speed and
    acceleration). Positions are along the unit direction of the leg (docs/paper-corrections.md, (57)).
    """
    a = np.asarray(p_from, dtype=float)
    b = np.asarray(p_to, dtype=float)
    d = b - a
    dist = float(np.linalg.norm(d))
    if dist < 1e-9:
        return np.zeros((0, 3))
    v0c, v1c, peak, t = _profile(dist, v0, v1, v_max, a_max)
    n = max(math.ceil(t / slot_s - 1e-9), 1)
    tau = np.arange(1, n + 1, dtype=float) * (t / n)
    s = _arc(tau, dist, v0c, v1c, peak, a_max)
    s[-1] = dist
    return np.asarray(a + (s / dist)[:, None] * d[None, :], dtype=float)
