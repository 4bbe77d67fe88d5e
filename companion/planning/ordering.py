"""Visit order of the served SNs (open path, fixed ends): exact up to EXACT_MAX_SITES, else a heuristic.

The path runs from the current position through every site to the goal; both ends
are fixed. On a cost matrix (any symmetric leg costs, e.g. the flight times of
:mod:`~companion.planning.visit_costs`, which know the obstacles, the corridors
and the stops of the dwells):

- :func:`exact_order`: dynamic programming over subsets (Held-Karp), O(2^n n²):
  the cheapest order, for up to EXACT_MAX_SITES sites (8: 256 subsets);
- :func:`heuristic_order`: nearest neighbour, then 2-opt segment reversals until
  none shortens the path, for more sites (its gap to the exact order is measured
  at 8 sites by ``bench.visit_order``).

:func:`visit_order` is the straight-line heuristic the baselines use.
Deterministic: ties are broken by the order the sites were given in.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "EXACT_MAX_SITES",
    "best_order",
    "exact_order",
    "heuristic_order",
    "order_cost",
    "path_length_m",
    "visit_order",
]

EXACT_MAX_SITES = 8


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

    :func:`heuristic_order` on the straight-line distances: nearest neighbour from
    the start, then 2-opt segment reversals of the open path start -> ... -> goal
    until no reversal shortens it.
    """
    sites = np.asarray(sites_xy, dtype=float).reshape(-1, 2)
    n = sites.shape[0]
    labels = list(range(n)) if ids is None else list(ids)
    if len(labels) != n:
        raise ValueError(f"{len(labels)} ids for {n} sites")
    if n <= 1:
        return tuple(labels)
    pts = np.vstack([sites, np.asarray(start_xy, dtype=float)[:2], np.asarray(goal_xy, dtype=float)[:2]])
    cost = np.hypot(pts[:, None, 0] - pts[None, :, 0], pts[:, None, 1] - pts[None, :, 1])
    return tuple(labels[i] for i in heuristic_order(cost))


def _check_costs(cost: ArrayLike) -> NDArray[np.float64]:
    c = np.asarray(cost, dtype=float)
    if c.ndim != 2 or c.shape[0] != c.shape[1] or c.shape[0] < 2:
        raise ValueError(f"a cost matrix of n sites + start + goal is (n+2, n+2), got {c.shape}")
    return c


def order_cost(cost: ArrayLike, order: Sequence[int]) -> float:
    """Cost of start -> sites[order...] -> goal; ``cost`` is (n+2, n+2): sites 0..n-1, start n, goal n+1."""
    c = _check_costs(cost)
    n = c.shape[0] - 2
    nodes = [n, *order, n + 1]
    return float(sum(c[nodes[i], nodes[i + 1]] for i in range(len(nodes) - 1)))


def exact_order(cost: ArrayLike) -> tuple[int, ...]:
    """The cheapest order of all n sites (Held-Karp over subsets); ``cost`` as in :func:`order_cost`.

    best[S][j]: the least cost from the start through the sites of S ending at j ∈ S.
    Raises ValueError beyond EXACT_MAX_SITES sites (2^n n² grows fast).
    """
    c = _check_costs(cost)
    n = c.shape[0] - 2
    if n > EXACT_MAX_SITES:
        raise ValueError(f"{n} sites: the exact order is for up to {EXACT_MAX_SITES} (use heuristic_order)")
    if n == 0:
        return ()
    start, goal = n, n + 1
    full = (1 << n) - 1
    best = np.full((1 << n, n), np.inf)
    prev = np.full((1 << n, n), -1, dtype=int)
    for j in range(n):
        best[1 << j, j] = c[start, j]
    for mask in range(1, full + 1):
        for j in range(n):
            here = best[mask, j]
            if not (mask >> j) & 1 or not math.isfinite(here):
                continue
            for k in range(n):
                if (mask >> k) & 1:
                    continue
                nxt = mask | (1 << k)
                val = here + c[j, k]
                if val < best[nxt, k] - 1e-12:
                    best[nxt, k] = val
                    prev[nxt, k] = j
    ends = best[full] + c[:n, goal]
    j = int(np.argmin(ends))
    order: list[int] = []
    mask = full
    while j >= 0:
        order.append(j)
        j, mask = int(prev[mask, j]), mask & ~(1 << j)
    return tuple(reversed(order))


def heuristic_order(cost: ArrayLike) -> tuple[int, ...]:
    """Nearest neighbour from the start, then 2-opt reversals while one lowers :func:`order_cost`."""
    c = _check_costs(cost)
    n = c.shape[0] - 2
    start, goal = n, n + 1
    left = list(range(n))
    route: list[int] = []
    here = start
    while left:
        pick = min(left, key=lambda i: (c[here, i], i))
        route.append(pick)
        left.remove(pick)
        here = pick

    def node(idx: int) -> int:
        return start if idx < 0 else (goal if idx >= n else route[idx])

    improved = True
    while improved:
        improved = False
        for i in range(n - 1):
            for j in range(i + 1, n):
                a, b, cc, d = node(i - 1), node(i), node(j), node(j + 1)
                if c[a, cc] + c[b, d] - c[a, b] - c[cc, d] < -1e-9:
                    route[i : j + 1] = route[i : j + 1][::-1]
                    improved = True
    return tuple(route)


def best_order(cost: ArrayLike) -> tuple[int, ...]:
    """:func:`exact_order` up to EXACT_MAX_SITES sites, :func:`heuristic_order` beyond."""
    n = _check_costs(cost).shape[0] - 2
    return exact_order(cost) if n <= EXACT_MAX_SITES else heuristic_order(cost)
