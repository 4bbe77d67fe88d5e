"""Robust triangulation of an emitter from a few bearings taken along the vehicle's path.

Used to start a track for a jammer without a mission prior. Every pair of
bearings whose directions differ enough proposes the intersection of its two
lines; the proposal consistent with most bearings wins (a deterministic,
exhaustive RANSAC: the buffer is small), and a weighted least-squares fit over
its inliers gives the position and covariance: the maximum-likelihood fit of a
static emitter, Gauss-Newton on Σ_k (wrap(θ_k - atan2(p - o_k)) / σ_k)² with o_k
the vehicle, and its inverse Fisher information. Along the weakest direction of that information
no single bearing may carry more than ``max_share`` of it: a lone steep bearing that
"confirms" a range is an outlier agreeing by chance.

The fit's covariance is only honest when the fit is: a fix placed too close
under-states its own range error. A fix is therefore accepted only when its
largest 1-sigma is small *relative to its range* (``max_rel_sigma``), which a
spurious close intersection of nearly parallel bearings fails. The jammer may
move while the bearings are taken: the inlier test allows for ``speed_max_mps``,
and the covariance is inflated by (speed_max · span / 2)² for a span of bearings.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from companion.estimation.bearing import direction

__all__ = ["Fix", "NoFix", "triangulate"]

FloatArray = NDArray[np.float64]
_GN_ITERATIONS = 10


@dataclass(frozen=True, slots=True)
class Fix:
    """A triangulated position (2,) with covariance (2, 2), from ``inliers`` of the bearings."""

    position: FloatArray
    cov: FloatArray
    inliers: int


@dataclass(frozen=True, slots=True)
class NoFix:
    """Triangulation not possible yet, and why (too few bearings, poor geometry, ...)."""

    reason: str


def triangulate(
    origins_xy: FloatArray,
    bearings_rad: FloatArray,
    sigmas_rad: FloatArray,
    times_s: FloatArray,
    *,
    speed_max_mps: float,
    min_angle_deg: float,
    min_inliers: int,
    min_inlier_fraction: float,
    max_sigma_m: float,
    max_range_m: float,
    max_rel_sigma: float = 0.2,
    max_share: float = 0.25,
    gate_sigma: float = 3.0,
) -> Fix | NoFix:
    """Triangulate from bearings (k,) seen from ``origins_xy`` (k, 2); the fix is for ``max(times_s)``."""
    n = int(bearings_rad.shape[0])
    if n < max(2, min_inliers):
        return NoFix(f"{n} bearings, need {max(2, min_inliers)}")
    u = direction(bearings_rad)  # (n, 2)
    normals = np.stack([-u[:, 1], u[:, 0]], axis=1)
    t_ref = float(np.max(times_s))
    # How far the jammer may have moved since bearing k: half the top speed, as a typical
    # rather than worst case (a worst-case tolerance lets random bearings agree).
    motion_m = 0.5 * speed_max_mps * (t_ref - times_s)

    ii, jj = np.triu_indices(n, k=1)
    cross = u[ii, 0] * u[jj, 1] - u[ii, 1] * u[jj, 0]
    good = np.abs(cross) >= math.sin(math.radians(min_angle_deg))
    if not np.any(good):
        return NoFix(f"bearings differ by less than {min_angle_deg:g} deg")
    ii, jj, cross = ii[good], jj[good], cross[good]
    d = origins_xy[jj] - origins_xy[ii]
    s_i = (d[:, 0] * u[jj, 1] - d[:, 1] * u[jj, 0]) / cross
    s_j = (d[:, 0] * u[ii, 1] - d[:, 1] * u[ii, 0]) / cross
    ahead = (s_i > 0) & (s_j > 0) & (s_i < max_range_m) & (s_j < max_range_m)
    if not np.any(ahead):
        return NoFix("no two bearings intersect ahead of the vehicle")
    cand = origins_xy[ii[ahead]] + s_i[ahead, None] * u[ii[ahead]]  # (c, 2)

    # Inlier test of every candidate against every bearing: (c, n).
    rel = cand[:, None, :] - origins_xy[None, :, :]
    along = np.einsum("cnk,nk->cn", rel, u)
    perp = np.abs(np.einsum("cnk,nk->cn", rel, normals))
    tol = gate_sigma * sigmas_rad[None, :] * np.maximum(along, 1.0) + motion_m[None, :]
    inlier = (along > 0) & (perp <= tol)
    counts = inlier.sum(axis=1)
    best = int(np.argmax(counts))
    mask = inlier[best]
    n_in = int(counts[best])
    if n_in < min_inliers or n_in < min_inlier_fraction * n:
        return NoFix(f"only {n_in} of {n} bearings agree")

    # Maximum likelihood over the inliers: Gauss-Newton on the wrapped angular residuals.
    # (The linear "pseudo-measurement" least squares is biased towards short ranges.)
    p = cand[best].copy()
    o_in, b_in, s_in = origins_xy[mask], bearings_rad[mask], sigmas_rad[mask]
    info = np.eye(2)
    for _ in range(_GN_ITERATIONS):
        d = p[None, :] - o_in
        r2 = np.maximum(np.einsum("nk,nk->n", d, d), 1.0)
        jac = np.stack([-d[:, 1] / r2, d[:, 0] / r2], axis=1) / s_in[:, None]
        res = (np.mod(b_in - np.arctan2(d[:, 1], d[:, 0]) + np.pi, 2.0 * np.pi) - np.pi) / s_in
        info = jac.T @ jac
        if np.linalg.cond(info) > 1e12:
            return NoFix("bearing lines are (nearly) parallel")
        step = np.linalg.solve(info, jac.T @ res)
        # Never jump by more than half the current range: Gauss-Newton can overshoot along the bearing.
        limit = 0.5 * math.sqrt(float(np.min(r2)))
        norm = float(np.hypot(*step))
        if norm > limit:
            step *= limit / norm
        p = p + step
        if norm < 1e-3:
            break
    cov = np.linalg.inv(info)
    cov = 0.5 * (cov + cov.T)
    # The weakest direction (along the range) must be informed by many bearings, not by one
    # that crosses the others steeply: that one is an outlier agreeing by chance.
    _, vecs = np.linalg.eigh(info)
    share = (jac @ vecs[:, 0]) ** 2
    if float(np.max(share)) > max_share * float(np.sum(share)):
        return NoFix("the range rests on a single bearing")
    ranges = np.hypot(*(p[None, :] - origins_xy[mask]).T)
    if not np.all(np.isfinite(p)) or float(np.min(ranges)) > max_range_m:
        return NoFix("fix beyond the maximum range")
    sigma_fit = math.sqrt(max(float(np.max(np.linalg.eigvalsh(cov))), 0.0))
    if not sigma_fit <= max_rel_sigma * float(np.min(ranges)):
        return NoFix(f"fix too uncertain for its range ({sigma_fit:.0f} m at {float(np.min(ranges)):.0f} m)")
    span_s = float(np.max(times_s[mask]) - np.min(times_s[mask]))
    cov = cov + (0.5 * speed_max_mps * span_s) ** 2 * np.eye(2)
    sigma_max = math.sqrt(float(np.max(np.linalg.eigvalsh(cov))))
    if not sigma_max <= max_sigma_m:
        return NoFix(f"fix too uncertain ({sigma_max:.0f} m 1-sigma > {max_sigma_m:g} m)")
    return Fix(position=p, cov=cov, inliers=n_in)
