"""Obstacle clearance (eq. 44) and the initial-path correction (Algorithm 3 in one pass).

Algorithm 3 as corrected in docs/paper-corrections.md, Algorithm 3 (the listing repeats every line).

An obstacle is a vertical cylinder; a point is safe (44) when it is horizontally at
least r_safe = radius + safe_distance from the axis, or at least height +
safe_distance high. The margin of a point is the larger of the two slacks
(negative = violation). Segments are tested exactly: the part of the segment
inside the inflated disc (a quadratic in the segment parameter) must lie above
the inflated top (linear in it).

The correction moves points sideways only, so towers too tall to overfly
(height + safe > h_max) are flown around just like short ones, and the
corridor height is kept. It does not thread a passage between two obstacles
narrower than the safe distance (between their inflated discs): such a gap is
closed by a bridge for the correction (:func:`_bridged`), so the initial path
goes around the pair. The gap is legal, but the plan would have to pass it at
speed within less than the safe distance, and the SCA's half-planes (52) at the
slots do not hold a B-spline to it between them (one SN behind a row of
cylinders 4 m apart: the first window failed by 9 m, docs/planning-at-scale.md).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uavdc.mission import Mission, Obstacle

__all__ = [
    "correct_path",
    "min_clearance_m",
    "point_margins_m",
    "segment_clear",
    "segment_clearance_m",
    "segments_clear",
]

FloatArray = NDArray[np.float64]

# Extra lateral margin when a point is pushed clear, so round-off never leaves it on the boundary.
PUSH_MARGIN_M = 0.5
# Forward/backward sweeps of the correction before giving up on a path.
MAX_ROUNDS = 8


def _obstacle_arrays(mission: Mission) -> tuple[FloatArray, FloatArray, FloatArray]:
    """(M, 2) centres, (M,) inflated radii r_safe, (M,) inflated tops h + safe_distance."""
    sd = mission.vehicle.safe_distance_m
    obs = mission.obstacles
    centres = np.array([o.center for o in obs], dtype=float).reshape(-1, 2)
    r_safe = np.array([o.radius_m + sd for o in obs], dtype=float)
    tops = np.array([o.height_m + sd for o in obs], dtype=float)
    return centres, r_safe, tops


def _bridged(
    obs: tuple[FloatArray, FloatArray, FloatArray], max_gap_m: float, keep_clear: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """``obs`` with a bridge over every gap narrower than ``max_gap_m`` between two inflated discs.

    A bridge is a disc centred in the gap on the line between the two axes, as wide as the
    smaller disc plus the gap and as high as the lower of the two: every path between the pair
    crosses that line, and all of it is covered; and a path through the gap has points inside the
    bridge, which the correction pushes out as it pushes them out of one obstacle (a thin bridge
    leaves only the segment blocked, and no single sideways push clears it past the pair). A
    bridge over one of the ``keep_clear`` points (xy; the path's fixed ends) is left out.
    """
    centres, r_safe, tops = obs
    d = np.hypot(centres[:, None, 0] - centres[None, :, 0], centres[:, None, 1] - centres[None, :, 1])
    gap = d - r_safe[:, None] - r_safe[None, :]
    i, j = np.nonzero(np.triu((gap > 0.0) & (gap < max_gap_m), k=1))
    if i.size == 0:
        return obs
    g = gap[i, j]
    u = (centres[j] - centres[i]) / d[i, j][:, None]
    mid = centres[i] + (r_safe[i] + 0.5 * g)[:, None] * u
    rad = 0.5 * g + np.minimum(r_safe[i], r_safe[j])
    near = np.hypot(mid[:, None, 0] - keep_clear[None, :, 0], mid[:, None, 1] - keep_clear[None, :, 1])
    keep = ~np.any(near <= rad[:, None], axis=1)
    return (
        np.vstack([centres, mid[keep]]),
        np.concatenate([r_safe, rad[keep]]),
        np.concatenate([tops, np.minimum(tops[i], tops[j])[keep]]),
    )


def point_margins_m(points: ArrayLike, mission: Mission) -> FloatArray:
    """(N, M) eq.-(44) margins: max(horizontal distance - r_safe, h - (height + safe))."""
    pts = np.atleast_2d(np.asarray(points, dtype=float))
    centres, r_safe, tops = _obstacle_arrays(mission)
    dxy = np.hypot(pts[:, None, 0] - centres[None, :, 0], pts[:, None, 1] - centres[None, :, 1])
    return np.asarray(np.maximum(dxy - r_safe[None, :], pts[:, None, 2] - tops[None, :]), dtype=float)


def min_clearance_m(points: ArrayLike, mission: Mission) -> float:
    """Smallest eq.-(44) margin over the points and obstacles (negative = violation; inf if none)."""
    if not mission.obstacles:
        return math.inf
    return float(point_margins_m(points, mission).min())


def segment_clearance_m(points: ArrayLike, mission: Mission, step_m: float = 0.5) -> float:
    """:func:`min_clearance_m` over the polyline sampled every ``step_m`` along each segment."""
    pts = np.atleast_2d(np.asarray(points, dtype=float))
    if not mission.obstacles or pts.shape[0] == 0:
        return math.inf
    if pts.shape[0] == 1:
        return min_clearance_m(pts, mission)
    seg = np.diff(pts, axis=0)
    n_sub = np.maximum(np.ceil(np.linalg.norm(seg, axis=1) / step_m).astype(int), 1)
    dense = [pts[:1]]
    for i in range(seg.shape[0]):
        t = np.arange(1, n_sub[i] + 1, dtype=float)[:, None] / n_sub[i]
        dense.append(pts[i] + t * seg[i])
    return min_clearance_m(np.vstack(dense), mission)


def segment_clear(a: ArrayLike, b: ArrayLike, obstacle: Obstacle, safe_distance_m: float) -> bool:
    """Exact eq.-(44) test of every point of the segment a -> b (3-D) against one obstacle."""
    pa = np.asarray(a, dtype=float)
    pb = np.asarray(b, dtype=float)
    return _segment_clear(
        pa, pb, obstacle.center, obstacle.radius_m + safe_distance_m, obstacle.height_m + safe_distance_m
    )


def _segment_clear(
    pa: FloatArray, pb: FloatArray, centre: tuple[float, float] | FloatArray, r_safe: float, top: float
) -> bool:
    # Parameter interval where the horizontal distance is below r_safe: |f + t d|^2 < r^2.
    fx, fy = pa[0] - centre[0], pa[1] - centre[1]
    dx, dy = pb[0] - pa[0], pb[1] - pa[1]
    qa = dx * dx + dy * dy
    qb = 2.0 * (fx * dx + fy * dy)
    qc = fx * fx + fy * fy - r_safe * r_safe
    if qa < 1e-18:
        if qc >= 0.0:
            return True
        t_in, t_out = 0.0, 1.0
    else:
        disc = qb * qb - 4.0 * qa * qc
        if disc <= 0.0:
            return True
        root = math.sqrt(disc)
        t_in = max((-qb - root) / (2.0 * qa), 0.0)
        t_out = min((-qb + root) / (2.0 * qa), 1.0)
        if t_in >= t_out:
            return True
    # Inside the disc for t in (t_in, t_out): safe only if the height there is >= top throughout.
    h_in = pa[2] + t_in * (pb[2] - pa[2])
    h_out = pa[2] + t_out * (pb[2] - pa[2])
    return min(h_in, h_out) >= top


def _blocked(p0: ArrayLike, p1: ArrayLike, obs: tuple[FloatArray, FloatArray, FloatArray]) -> NDArray[np.bool_]:
    """(S, M) exact eq.-(44) violation of segments p0[s] -> p1[s] (S, 3) against every obstacle."""
    a = np.atleast_2d(np.asarray(p0, dtype=float))
    b = np.atleast_2d(np.asarray(p1, dtype=float))
    a, b = np.broadcast_arrays(a, b)
    centres, r_safe, tops = obs
    f = a[:, None, :2] - centres[None, :, :]  # (S, M, 2)
    d = (b - a)[:, :2]  # (S, 2)
    qa = np.einsum("ij,ij->i", d, d)[:, None]
    qb = 2.0 * np.einsum("imk,ik->im", f, d)
    qc = np.einsum("imk,imk->im", f, f) - (r_safe * r_safe)[None, :]
    point_like = qa < 1e-18
    disc = qb * qb - 4.0 * qa * qc
    root = np.sqrt(np.maximum(disc, 0.0))
    safe_qa = np.where(point_like, 1.0, qa)
    t_in = np.where(point_like, 0.0, np.maximum((-qb - root) / (2.0 * safe_qa), 0.0))
    t_out = np.where(point_like, 1.0, np.minimum((-qb + root) / (2.0 * safe_qa), 1.0))
    crosses = np.where(point_like, qc < 0.0, (disc > 0.0) & (t_in < t_out))
    dh = (b - a)[:, 2:3]
    h_low = np.minimum(a[:, 2:3] + t_in * dh, a[:, 2:3] + t_out * dh)
    return np.asarray(crosses & (h_low < tops[None, :]), dtype=bool)


def _blocking(pa: FloatArray, pb: FloatArray, obs: tuple[FloatArray, FloatArray, FloatArray]) -> int:
    """Index of the first obstacle the segment violates, or -1."""
    centres, r_safe, tops = obs
    for m in range(centres.shape[0]):
        if not _segment_clear(pa, pb, centres[m], float(r_safe[m]), float(tops[m])):
            return m
    return -1


def segments_clear(points: ArrayLike, mission: Mission) -> bool:
    """Whether every segment of the polyline (and every point) satisfies eq. (44) exactly."""
    pts = np.atleast_2d(np.asarray(points, dtype=float))
    if not mission.obstacles:
        return True
    obs = _obstacle_arrays(mission)
    if pts.shape[0] == 1:
        return not bool(_blocked(pts, pts, obs).any())
    return not bool(_blocked(pts[:-1], pts[1:], obs).any())


def _push(
    anchor: FloatArray,
    p: FloatArray,
    other: FloatArray,
    tangent: FloatArray,
    m: int,
    obs: tuple[FloatArray, FloatArray, FloatArray],
    step_m: float,
    max_shift_m: float,
) -> FloatArray:
    """Move p perpendicular to the path, away from obstacle m, until the segment anchor -> p clears.

    The perpendicular is that of the *original* path's local direction ``tangent``
    (Algorithm 3 uses the current segment, which spirals outwards when several
    consecutive points are inside one obstacle; the original direction keeps the
    pushed points on a consistent side and hugging the obstacle).
    Algorithm 3's step loop with step ``step_m``, tried on the side away from the
    obstacle centre and on the other side; the smallest shift wins. A shift that also
    clears the segment to the other neighbour is preferred (fewer sweeps); failing
    that, one that clears the anchor segment alone.
    """
    centres = obs[0]
    a = tangent[:2] if math.hypot(tangent[0], tangent[1]) > 1e-9 else p[:2] - anchor[:2]
    length = math.hypot(a[0], a[1])
    c = centres[m]
    if length < 1e-9:
        # No segment direction (repeated point): push radially out of the obstacle.
        rad = p[:2] - c
        nr = math.hypot(rad[0], rad[1])
        sides = [rad / nr if nr > 1e-9 else np.array([0.0, 1.0])]
    else:
        normal = np.array([-a[1], a[0]]) / length
        side = (c[0] - p[0]) * normal[0] + (c[1] - p[1]) * normal[1]
        first = -normal if side >= 0.0 else normal
        sides = [first, -first]
    n_steps = max(math.ceil(max_shift_m / step_m), 1)
    shifts = step_m * np.arange(1, n_steps + 1, dtype=float) + PUSH_MARGIN_M
    best = _first_clear(anchor, p, None, sides, shifts, obs)
    if best is None:
        return p
    q_a, s_a = best
    # Prefer a shift that also clears the segment to the other neighbour, unless that
    # costs much more (the neighbour may itself be inside an obstacle, about to move).
    both = _first_clear(anchor, p, other, sides, shifts[shifts <= 2.0 * s_a + 5.0], obs)
    return both[0] if both is not None else q_a


# Candidate shifts tested per vectorised batch in _first_clear.
_BATCH = 32


def _first_clear(
    anchor: FloatArray,
    p: FloatArray,
    other: FloatArray | None,
    sides: list[FloatArray],
    shifts: FloatArray,
    obs: tuple[FloatArray, FloatArray, FloatArray],
) -> tuple[FloatArray, float] | None:
    """Smallest shift (over both sides) of p that clears anchor -> p (and p -> other); batched."""
    for lo in range(0, shifts.shape[0], _BATCH):
        chunk = shifts[lo : lo + _BATCH]
        cands = []
        for direction in sides:
            q = np.repeat(p[None, :], chunk.shape[0], axis=0)
            q[:, :2] += chunk[:, None] * direction[None, :]
            cands.append(q)
        q_all = np.concatenate(cands)
        ok = ~_blocked(anchor, q_all, obs).any(axis=1)
        if other is not None and ok.any():
            ok &= ~_blocked(q_all, other, obs).any(axis=1)
        if ok.any():
            shift_all = np.concatenate([chunk] * len(sides))
            idx = np.flatnonzero(ok)
            i = int(idx[np.argmin(shift_all[idx])])
            return np.asarray(q_all[i], dtype=float), float(shift_all[i])
    return None


def correct_path(points: ArrayLike, mission: Mission, step_m: float = 1.0) -> FloatArray:
    """Algorithm 3 (one pass per sweep): push path points sideways until every segment clears.

    Forward sweep: for each segment (i-1, i) that violates (44), move point i sideways
    (perpendicular to the original path's local direction, see :func:`_push`) by steps
    of ``step_m`` until the segment clears. Backward sweep: the same for
    segments (i, i+1), moving point i, so the segment into the fixed goal is fixed
    too. Sweeps repeat (at most MAX_ROUNDS) until nothing moves. The first point (the
    current state) and the last point (the goal) never move. Heights are unchanged.
    Gaps narrower than the safe distance are bridged (the module docstring) unless the
    path cannot be cleared around them.
    """
    pts = np.array(points, dtype=float, copy=True)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"points must be (N, 3), got {pts.shape}")
    if not mission.obstacles or pts.shape[0] < 3:
        return pts
    exact = _obstacle_arrays(mission)
    ends = pts[[0, -1], :2]
    bridged = _bridged(exact, mission.vehicle.safe_distance_m, ends)
    if bridged is not exact:
        out = _corrected(pts, bridged, step_m)
        if not _blocked(out[:-1], out[1:], exact).any():
            return out
        # No way round the bridged pairs (or none this correction finds): thread the gaps after all.
    return _corrected(pts, exact, step_m)


def _corrected(points: FloatArray, obs: tuple[FloatArray, FloatArray, FloatArray], step_m: float) -> FloatArray:
    """:func:`correct_path` against the obstacles ``obs`` (centres, inflated radii, inflated tops)."""
    pts = points.copy()
    max_shift = 4.0 * float(obs[1].max()) + 50.0
    last = pts.shape[0] - 1
    tangent = np.zeros_like(pts)
    tangent[1:-1] = pts[2:] - pts[:-2]
    original = pts.copy()
    for _ in range(MAX_ROUNDS):
        blocked: NDArray[np.bool_] = np.asarray(_blocked(pts[:-1], pts[1:], obs).any(axis=1))  # per segment
        if not blocked.any():
            break
        # Forward: segment (i-1, i) moves point i. Only segments flagged now or touching a moved point.
        touched = np.zeros(pts.shape[0], dtype=bool)
        for i in range(1, last):
            if not (blocked[i - 1] or touched[i - 1]):
                continue
            m = _blocking(pts[i - 1], pts[i], obs)
            if m >= 0:
                pts[i] = _push(pts[i - 1], pts[i], pts[i + 1], tangent[i], m, obs, step_m, max_shift)
                touched[i] = True
        blocked = np.asarray(_blocked(pts[:-1], pts[1:], obs).any(axis=1))
        # Backward: segment (i, i+1) moves point i, so the segment into the fixed goal is handled.
        touched[:] = False
        for i in range(last - 1, 0, -1):
            if not (blocked[i] or touched[i + 1]):
                continue
            m = _blocking(pts[i + 1], pts[i], obs)
            if m >= 0:
                pts[i] = _push(pts[i + 1], pts[i], pts[i - 1], tangent[i], m, obs, step_m, max_shift)
                touched[i] = True
    if not _blocked(pts[:-1], pts[1:], obs).any():
        pts = _smooth(pts, original, tangent, obs)
    return pts


# Sweeps of the smoothing after the correction, and the fractions tried per move.
SMOOTH_SWEEPS = 8
SMOOTH_STEPS = (0.5, 0.25)


def _smooth(
    pts: FloatArray, original: FloatArray, tangent: FloatArray, obs: tuple[FloatArray, FloatArray, FloatArray]
) -> FloatArray:
    """Pull moved points (and their neighbours) sideways towards the midpoint of their neighbours.

    The step search overshoots where a segment starts next to an obstacle (it must
    swing wide to clear it); moving a point part of the way to its neighbours'
    midpoint is accepted only when both of its segments stay clear, so the path
    stays valid while the detour shortens. Red-black order: odd and even points
    alternate, so each vectorised half-sweep moves points whose neighbours are fixed.
    Heights are kept.
    """
    last = pts.shape[0] - 1
    moved = np.flatnonzero(np.any(pts != original, axis=1))
    if moved.size == 0:
        return pts
    sel = np.unique(np.clip(np.concatenate([moved - 1, moved, moved + 1]), 1, last - 1))
    for _ in range(SMOOTH_SWEEPS):
        for parity in (0, 1):
            idx = sel[sel % 2 == parity]
            if idx.size == 0:
                continue
            pending = np.ones(idx.size, dtype=bool)
            for w in SMOOTH_STEPS:
                i = idx[pending]
                if i.size == 0:
                    break
                step = 0.5 * (pts[i - 1] + pts[i + 1]) - pts[i]
                # Sideways only (normal to the original path): the slot timing along it stays.
                t = tangent[i, :2]
                tn = np.maximum(np.einsum("ij,ij->i", t, t), 1e-18)
                step[:, :2] -= (np.einsum("ij,ij->i", step[:, :2], t) / tn)[:, None] * t
                q = pts[i] + w * step
                q[:, 2] = pts[i, 2]
                ok = ~_blocked(pts[i - 1], q, obs).any(axis=1) & ~_blocked(q, pts[i + 1], obs).any(axis=1)
                pts[i[ok]] = q[ok]
                pending[np.flatnonzero(pending)[ok]] = False
    return pts
