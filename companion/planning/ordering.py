"""Visit order of the served SNs: nearest neighbour, then 2-opt (open path, fixed ends).

The path runs from the current position through every site to the goal; both ends
are fixed. Deterministic: ties are broken by the order the sites were given in.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike

__all__ = ["path_length_m", "visit_order"]


def _dist(a: Sequence[float], b: Sequence[float]) -> float:
    return math.hypot(a[0] - b[0], a[1] - b[1])


def path_length_m(start_xy: ArrayLike, goal_xy: ArrayLike, sites_xy: ArrayLike, order: Sequence[int]) -> float:
    """Horizontal length of start -> sites[order...] -> goal (order indexes ``sites_xy`` rows)."""
    pts = [tuple(np.asarray(start_xy, dtype=float)[:2])]
    sites = np.asarray(sites_xy, dtype=float).reshape(-1, 2)
    pts += [tuple(sites[i]) for i in order]
    pts.append(tuple(np.asarray(goal_xy, dtype=float)[:2]))
    return sum(_dist(pts[i], pts[i + 1]) for i in range(len(pts) - 1))


def visit_order(
    start_xy: ArrayLike, goal_xy: ArrayLike, sites_xy: ArrayLike, ids: Sequence[int] | None = None
) -> tuple[int, ...]:
    """Order in which to visit the sites (N, 2): ``ids`` (default 0..N-1) permuted.

    Nearest-neighbour construction from the start, then 2-opt segment reversals of
    the open path start -> ... -> goal until no reversal shortens it.
    """
    sites = np.asarray(sites_xy, dtype=float).reshape(-1, 2)
    n = sites.shape[0]
    labels = list(range(n)) if ids is None else list(ids)
    if len(labels) != n:
        raise ValueError(f"{len(labels)} ids for {n} sites")
    if n <= 1:
        return tuple(labels)
    start = tuple(np.asarray(start_xy, dtype=float)[:2])
    goal = tuple(np.asarray(goal_xy, dtype=float)[:2])
    pts = [tuple(p) for p in sites]

    # Nearest neighbour.
    left = list(range(n))
    route: list[int] = []
    here = start
    while left:
        best = min(left, key=lambda i: (_dist(here, pts[i]), i))
        route.append(best)
        left.remove(best)
        here = pts[best]

    # 2-opt on the open path [start, route..., goal]: reverse route[i..j].
    def node(idx: int) -> tuple[float, ...]:
        if idx < 0:
            return start
        if idx >= n:
            return goal
        return pts[route[idx]]

    improved = True
    while improved:
        improved = False
        for i in range(n - 1):
            for j in range(i + 1, n):
                a, b = node(i - 1), node(i)
                c, d = node(j), node(j + 1)
                delta = _dist(a, c) + _dist(b, d) - _dist(a, b) - _dist(c, d)
                if delta < -1e-9:
                    route[i : j + 1] = route[i : j + 1][::-1]
                    improved = True
    return tuple(labels[i] for i in route)
