"""Stage-dependent cost functions of the dynamic window approach (paper Section 4, Appendix A not printed).

The paper only says that its DWA uses "different cost functions depending on the
stage of the task". The stages and costs here (all terms dimensionless, most in
[0, 1], lower is better; ``C`` candidates, ``H`` hold slots):

approach (an SN still needs data and the vehicle is outside its corridor) and
goal (no SN left to serve):
    J = w_track · mean_n ‖v_n − v_ref(p_n)‖ / v_max          (distance: speed profile)
      + w_heading · (1 − cos θ_H) / 2                        (heading at the end of the hold)
      + w_clear · max(0, 1 − c_min / c_ref) + w_smooth · ‖v_c − v_0‖ / (a_max δ)
    v_ref(p) points from p to the heading target (the SN's projection at flight
    height, or the goal; the tangent point of the first obstacle disc that blocks
    the line of sight, see :func:`heading_target`) with the magnitude
    min(v_max, sqrt(2 a_b d), d / τ) of the distance d to the *real* target: full
    speed far away, a braking profile at a_b = BRAKE_FRACTION·a_max, and a final
    linear approach with time constant τ so the vehicle stops at the target.
collect (inside the corridor of the SN being served):
    J = w_rate · (1 − mean r_eff / r_peak) + w_out · (share of slots with r < r_th)
      + w_still · ‖v_H‖ / v_max + w_clear · (...) + w_smooth · (...)
    r_eff is the expected rate (11) with every jammer at the worst point of its
    uncertainty disc (0 below r_th), over the hold slots and the rest point;
    r_peak is that rate at the SN's projection. The "outside" share covers the
    whole candidate (the braking tail too), so a fast entry brakes inside.

Clearance (all stages): c_min is the smallest eq.-(44) margin over the whole
candidate (slots and its B-spline, braking tail included); candidates with
c_min below CLEAR_EPS_M are rejected outright (hard), c_ref makes the soft
term prefer a few metres more. Speed and smoothness enter through the
speed-profile / stillness terms and the command change.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "BRAKE_FRACTION",
    "DwaWeights",
    "Stage",
    "collect_cost",
    "heading_target",
    "reference_speed",
    "travel_cost",
]

FloatArray = NDArray[np.float64]
Stage = Literal["approach", "collect", "goal"]

# Braking profile of the speed reference: a fraction of a_max (the jerk limit and the replan lag need the rest).
BRAKE_FRACTION = 0.5
# Time constant of the final approach (s): below d = v·τ the reference speed is d / τ.
FINAL_TAU_S = 1.5
# Heading target: tangent points are this far outside the obstacle's safe radius (m), and the
# sub-goal lies this many radii beyond the tangent point along the tangent.
TANGENT_MARGIN_M = 6.0
TANGENT_LOOKAHEAD = 0.5


@dataclass(frozen=True, slots=True)
class DwaWeights:
    """Weights of the stage costs (see the module docstring)."""

    track: float = 1.0
    heading: float = 0.3
    rate: float = 1.0
    outside: float = 3.0
    still: float = 0.3
    clear: float = 0.5
    smooth: float = 0.05
    clear_ref_m: float = 10.0


def reference_speed(d_m: FloatArray, v_max: float, a_max: float) -> FloatArray:
    """min(v_max, sqrt(2 a_b d), d / τ): the speed the vehicle should have at distance d from the target."""
    d = np.maximum(np.asarray(d_m, dtype=float), 0.0)
    a_b = BRAKE_FRACTION * a_max
    return np.asarray(np.minimum(np.minimum(v_max, np.sqrt(2.0 * a_b * d)), d / FINAL_TAU_S), dtype=float)


def heading_target(p_xy: FloatArray, target_xy: FloatArray, disc_xy: FloatArray, disc_r_m: FloatArray) -> FloatArray:
    """Where to head for: the target, or past the tangent point of the first disc blocking the line of sight.

    ``disc_*`` are the obstacles that block the flight plane (safe radius r_safe).
    A local rule (tangent bug without memory): the side is the one with the
    shorter way p -> tangent point -> target. Inside a disc's tangent circle the
    heading is along the circle on that side.
    """
    p = np.asarray(p_xy, dtype=float)
    t = np.asarray(target_xy, dtype=float)
    if disc_xy.shape[0] == 0:
        return t
    d = t - p
    length = float(np.hypot(d[0], d[1]))
    if length < 1e-9:
        return t
    u = d / length
    rel = disc_xy - p
    along = rel @ u
    perp = np.abs(rel[:, 0] * u[1] - rel[:, 1] * u[0])
    r_t = disc_r_m + TANGENT_MARGIN_M
    blocking = (perp < r_t) & (along > 0.0) & (along < length + r_t)
    # Discs the target itself lies in (an SN next to a tower) do not block: the target is reached from outside.
    inside_target = np.hypot(disc_xy[:, 0] - t[0], disc_xy[:, 1] - t[1]) < r_t
    blocking &= ~inside_target
    if not blocking.any():
        return t
    idx = np.flatnonzero(blocking)
    m = int(idx[np.argmin(along[idx])])
    c, r = disc_xy[m], float(r_t[m])
    to_c = c - p
    dc = float(np.hypot(to_c[0], to_c[1]))
    best: FloatArray | None = None
    best_len = math.inf
    for side in (1.0, -1.0):
        if dc > r:
            half = math.asin(r / dc)
            base = math.atan2(to_c[1], to_c[0]) + side * half
            tang_len = math.sqrt(dc * dc - r * r)
            tp = p + tang_len * np.array([math.cos(base), math.sin(base)])
            direction = np.array([math.cos(base), math.sin(base)])
        else:
            radial = -to_c / max(dc, 1e-9)
            direction = side * np.array([-radial[1], radial[0]])
            tp = p.copy()
            tang_len = 0.0
        way = tang_len + float(np.hypot(*(t - tp)))
        if way < best_len:
            best_len = way
            best = tp + TANGENT_LOOKAHEAD * r * direction
    assert best is not None
    return best


def _smooth_term(v_cmd: FloatArray, v0: FloatArray, a_max: float, slot_s: float) -> FloatArray:
    return np.asarray(np.linalg.norm(v_cmd - v0[None, :], axis=1) / (a_max * slot_s), dtype=float)


def _clear_term(c_min: FloatArray, ref_m: float) -> FloatArray:
    c = np.where(np.isfinite(c_min), c_min, ref_m)
    return np.asarray(np.maximum(0.0, 1.0 - c / ref_m), dtype=float)


def travel_cost(
    w: DwaWeights,
    *,
    p: FloatArray,
    v: FloatArray,
    hold: int,
    target: FloatArray,
    heading_xy: FloatArray,
    v_cmd: FloatArray,
    v0: FloatArray,
    c_min: FloatArray,
    v_max: float,
    a_max: float,
    slot_s: float,
) -> FloatArray:
    """Approach / goal cost (C,) of rollouts p, v (C, T+1, 3) whose first ``hold`` slots track v_cmd."""
    ph, vh = p[:, 1 : hold + 1], v[:, 1 : hold + 1]
    dist = np.linalg.norm(ph - target[None, None, :], axis=2)
    to_head = np.concatenate([heading_xy, [float(target[2])]])[None, None, :] - ph
    # Height is steered by the vertical command; the reference only judges the horizontal motion.
    to_head[..., 2] = 0.0
    n = np.maximum(np.linalg.norm(to_head, axis=2, keepdims=True), 1e-9)
    v_ref = to_head / n * reference_speed(dist, v_max, a_max)[..., None]
    track = np.mean(np.linalg.norm(vh[..., :2] - v_ref[..., :2], axis=2), axis=1) / v_max
    v_end = vh[:, -1, :2]
    speed = np.linalg.norm(v_end, axis=1)
    u_end = to_head[:, -1, :2] / n[:, -1]
    cos = np.where(speed > 1e-6, np.einsum("ij,ij->i", v_end, u_end) / np.maximum(speed, 1e-9), 1.0)
    heading = (1.0 - cos) / 2.0
    return np.asarray(
        w.track * track
        + w.heading * heading
        + w.clear * _clear_term(c_min, w.clear_ref_m)
        + w.smooth * _smooth_term(v_cmd, v0, a_max, slot_s),
        dtype=float,
    )


def collect_cost(
    w: DwaWeights,
    *,
    rate_hold: FloatArray,
    rate_all: FloatArray,
    r_th: float,
    r_peak: float,
    v: FloatArray,
    hold: int,
    v_cmd: FloatArray,
    v0: FloatArray,
    c_min: FloatArray,
    v_max: float,
    a_max: float,
    slot_s: float,
) -> FloatArray:
    """Collect cost (C,): ``rate_hold`` (C, H + 1) over the hold slots and rest point, ``rate_all`` (C, T)."""
    eff = np.where(rate_hold >= r_th, rate_hold, 0.0)
    rate = 1.0 - np.mean(eff, axis=1) / max(r_peak, r_th)
    outside = np.mean(rate_all < r_th, axis=1)
    still = np.linalg.norm(v[:, hold], axis=1) / v_max
    return np.asarray(
        w.rate * rate
        + w.outside * outside
        + w.still * still
        + w.clear * _clear_term(c_min, w.clear_ref_m)
        + w.smooth * _smooth_term(v_cmd, v0, a_max, slot_s),
        dtype=float,
    )
