"""Vertical legs (take-off climb, descents) as jerk-model trajectories the setpoint spline reproduces.

A climb is a 1-D rest-to-rest move of ``dist`` metres: jerk +J / 0 / -J to the
cruise speed, cruise, and the mirror image to rest, with the jerk constant per
knot interval of ``dt_s`` (the recurrence (12)-(14)). Its states (s, v, a) at the
knots are therefore consistent, so the B-spline through them
(:meth:`~companion.planning.bspline.UniformBSpline.from_states`) is exactly this
profile and its acceleration never exceeds the peak. (A trapezoidal velocity
profile with the points as control points asked for twice its acceleration
right at the start, which the setpoint guard refuses for a_max below 2 m/s².)
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from companion.planning.bspline import UniformBSpline
from companion.planning.dynamics import rollout
from companion.planning.types import VehicleState

__all__ = ["CLIMB_A_MPS2", "CLIMB_DT_S", "CLIMB_V_MPS", "vertical_profile", "vertical_spline"]

FloatArray = NDArray[np.float64]

CLIMB_V_MPS = 3.0  # climb speed, at most v_max
CLIMB_A_MPS2 = 1.5  # peak vertical acceleration, at most a_max
CLIMB_DT_S = 0.25  # knot spacing of the climb spline
RAMP_KNOTS = 2  # knot intervals of each jerk ramp (0 -> peak acceleration)


def _jerks(a_pk: float, dt: float, ramp: int, hold: int, cruise: int) -> FloatArray:
    """Per-knot jerks of the rest-to-rest move (before scaling)."""
    j = a_pk / (ramp * dt)
    up = [j] * ramp + [0.0] * hold + [-j] * ramp
    return np.array(up + [0.0] * cruise + [-x for x in up] + [0.0, 0.0])


def vertical_profile(
    dist_m: float, v_max_mps: float, a_max_mps2: float, dt_s: float = CLIMB_DT_S
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """(s, v, a) at knots 0, dt, 2dt, ... of a rest-to-rest move over ``dist_m`` >= 0.

    |v| <= min(CLIMB_V_MPS, v_max) and |a| <= min(CLIMB_A_MPS2, a_max); ends at
    exactly ``dist_m`` at rest (the whole profile is scaled down onto it).
    """
    if not dist_m > 1e-6:
        z = np.zeros(2)
        return z, z.copy(), z.copy()
    v_top = min(CLIMB_V_MPS, v_max_mps)
    a_pk = min(CLIMB_A_MPS2, a_max_mps2)
    ramp = RAMP_KNOTS
    # Speed reached by the ramps alone is a_pk·ramp·dt; hold the peak for the rest of the way to v_top.
    if a_pk * ramp * dt_s > v_top:
        a_pk = v_top / (ramp * dt_s)
    hold = max(0, math.floor(v_top / (a_pk * dt_s)) - ramp)
    while True:
        # A short move does not reach the full speed: shorten the acceleration phase first.
        accel = _jerks(a_pk, dt_s, ramp, hold, 0)[: 2 * ramp + hold]
        d_acc = float(rollout(0.0, 0.0, 0.0, accel[:, None], dt_s)[0][-1, 0])
        if 2.0 * d_acc <= dist_m or hold == 0:
            break
        hold -= 1
    v_c = a_pk * dt_s * (ramp + hold)
    cruise = max(0, math.ceil((dist_m - 2.0 * d_acc) / (v_c * dt_s)))
    s, v, a = rollout(0.0, 0.0, 0.0, _jerks(a_pk, dt_s, ramp, hold, cruise)[:, None], dt_s)
    # The move covers at least dist_m (a short one even twice over, before the scale): scale onto it.
    k = dist_m / float(s[-1, 0])
    return s[:, 0] * k, v[:, 0] * k, a[:, 0] * k


def vertical_spline(
    start: VehicleState, h_to_m: float, v_max_mps: float, a_max_mps2: float, dt_s: float = CLIMB_DT_S
) -> UniformBSpline:
    """The climb (or descent) from ``start`` (at rest) to height ``h_to_m`` above its own position."""
    dh = float(h_to_m) - float(start.p[2])
    s, v, a = vertical_profile(abs(dh), v_max_mps, a_max_mps2, dt_s)
    sign = 1.0 if dh >= 0.0 else -1.0
    n = s.shape[0]
    p = np.column_stack([np.full(n, float(start.p[0])), np.full(n, float(start.p[1])), start.p[2] + sign * s])
    zero = np.zeros((n, 2))
    vel = np.column_stack([zero, sign * v])
    acc = np.column_stack([zero, sign * a])
    return UniformBSpline.from_states(p, vel, acc, start.t_s, dt_s, (start.p, np.zeros(3), np.zeros(3)))
