"""Grid A* initial path: the paper's first baseline (Section 4, SCA initialised by A*).

Section 4 adapts the A*-initialised SCA of its reference [6]: the path is split
into legs (start -> SN, SN -> goal; here one leg per SN still needing data, in
the visit order of :mod:`companion.planning.ordering`, then one to the goal),
each found by A*, and the A* points are interpolated in time so that the data
requirement can be met. The corridors (Algorithm 1) are built exactly as for
the CFC initial path, so the SCA gets the same data constraints; only the
initial path differs.

* Grid: 8-connected, on the horizontal plane at the planned height, over the
  mission box (plus the current position). The cell is a few metres, from the
  mission's scale: the box area over MAX_CELLS, at least MIN_CELL_M.
* Blocked cells: obstacles too tall to overfly at that height (height + safe
  distance above it, eq. 44), inflated to the *planning* radius
  sqrt(r_safe² + (v_max δ / 2)²) + PLAN_MARGIN_M plus half a cell diagonal.
  Any chord of at most v_max δ between two points outside the planning radius
  stays outside r_safe (the squared distance along a chord is at least the
  end points' minus L²/4), so the slot chords of the timed path clear (44).
* A* with the octile heuristic (admissible and consistent on this grid),
  ties broken towards the larger g. The cell path is then shortened by
  line-of-sight shortcuts against the planning discs (string pulling), which
  brings it close to the shortest path around the discs.
* Timing: every leg is flown on its polyline with the rest-to-rest
  accelerate-cruise-decelerate profile of eq. (57) at v_max (sampled by
  :func:`companion.planning.initial_path.leg_positions` on the arc length); the
  first leg starts with the along-track component of the current velocity.
  At the SN (its projection at flight height, or the nearest free cell inside
  its corridor when that is blocked) the path hovers for
  ceil((1 + DWELL_MARGIN) Q' / (r δ)) slots (at least one), r the expected
  rate (11) there with every jammer at the worst point of its uncertainty disc
  and Q' the data still missing after the leg slots into and out of the SN
  that lie inside its corridor (they collect at >= r_th, counted at the same
  worst-case rate). Those leg slots and the hover slots are the SN's
  ``dwell`` slots, so the SCA's data rows see all of them.

No path (the goal or an SN enclosed by obstacles) raises
:class:`~uavdc.errors.PlanningError`.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from companion.planning.channel import Channel
from companion.planning.corridor import find_corridors, worst_case_jammers
from companion.planning.initial_path import flight_height_m
from companion.planning.leg_profile import leg_positions
from companion.planning.ordering import visit_order
from companion.planning.types import Corridor, InitialPath, Unservable, VehicleState
from uavdc.errors import PlanningError
from uavdc.mission import Mission

__all__ = ["AstarGrid", "astar_cells", "build_astar_initial_path", "grid_for", "planned_path_xy", "planning_radius_m"]

FloatArray = NDArray[np.float64]

# Grid size: at most this many cells, never finer than MIN_CELL_M.
MAX_CELLS = 40_000
MIN_CELL_M = 2.0
# Extra radius beyond the chord allowance (metres) so round-off never lands on the boundary.
PLAN_MARGIN_M = 0.5
# Hover slots at the SN are sized for this much more than the data still required. The first SCA
# solution then meets the data with a surplus, which is what lets the planner's horizon compression
# (P0 also minimises over N) shorten the A* plan as it does CFC's r_th-sized dwell; with a 10 % margin
# it never did (paper-data-1m: 183 slots against CFC's 85; with 25 %: 66).
DWELL_MARGIN = 0.25
# Slots closer than this to the flight height count as at the corridor height (m).
AT_HEIGHT_TOL_M = 1.0
# Expansions before A* gives up (a safety net: the grid has at most MAX_CELLS · a few cells).
MAX_EXPANSIONS = 400_000

_SQRT2 = math.sqrt(2.0)
_MOVES = ((1, 0, 1.0), (-1, 0, 1.0), (0, 1, 1.0), (0, -1, 1.0),
          (1, 1, _SQRT2), (1, -1, _SQRT2), (-1, 1, _SQRT2), (-1, -1, _SQRT2))


@dataclass(frozen=True, slots=True)
class AstarGrid:
    """Occupancy grid on the flight plane: cell (i, j) has centre origin + (i + ½, j + ½)·cell."""

    origin_xy: FloatArray  # (2,)
    cell_m: float
    blocked: NDArray[np.bool_]  # (nx, ny)
    disc_xy: FloatArray  # (M', 2) centres of the obstacles that block this plane
    disc_r_m: FloatArray  # (M',) their planning radii

    @property
    def shape(self) -> tuple[int, int]:
        return int(self.blocked.shape[0]), int(self.blocked.shape[1])

    def cell_of(self, xy: ArrayLike) -> tuple[int, int]:
        q = (np.asarray(xy, dtype=float)[:2] - self.origin_xy) / self.cell_m
        nx, ny = self.shape
        return min(max(int(q[0]), 0), nx - 1), min(max(int(q[1]), 0), ny - 1)

    def centre(self, cell: tuple[int, int]) -> FloatArray:
        return self.origin_xy + (np.asarray(cell, dtype=float) + 0.5) * self.cell_m

    def line_clear(self, a_xy: FloatArray, b_xy: FloatArray) -> bool:
        """Whether the segment a -> b stays outside every planning disc."""
        if self.disc_xy.shape[0] == 0:
            return True
        d = b_xy - a_xy
        dd = float(d @ d)
        f = self.disc_xy - a_xy
        t = np.clip((f @ d) / dd, 0.0, 1.0) if dd > 1e-18 else np.zeros(self.disc_xy.shape[0])
        near = a_xy + t[:, None] * d
        gap = np.hypot(near[:, 0] - self.disc_xy[:, 0], near[:, 1] - self.disc_xy[:, 1])
        return bool(np.all(gap >= self.disc_r_m))


def planning_radius_m(mission: Mission, r_safe_m: FloatArray) -> FloatArray:
    """Radius beyond which every slot chord (<= v_max δ) clears r_safe (see the module docstring)."""
    half_chord = 0.5 * mission.vehicle.v_max_mps * mission.planner.slot_s
    return np.sqrt(r_safe_m**2 + half_chord**2) + PLAN_MARGIN_M


def grid_for(mission: Mission, height_m: float, extra_xy: Sequence[ArrayLike] = ()) -> AstarGrid:
    """The occupancy grid of the plane at ``height_m`` over the mission box (and ``extra_xy`` points)."""
    box = mission.box()
    xs = [box.x_m[0], box.x_m[1]] + [float(np.asarray(p)[0]) for p in extra_xy]
    ys = [box.y_m[0], box.y_m[1]] + [float(np.asarray(p)[1]) for p in extra_xy]
    lo = np.array([min(xs), min(ys)], dtype=float)
    hi = np.array([max(xs), max(ys)], dtype=float)
    span = np.maximum(hi - lo, 1.0)
    cell = max(MIN_CELL_M, math.sqrt(float(span[0] * span[1]) / MAX_CELLS))
    nx, ny = (math.ceil(float(s) / cell) + 1 for s in span)
    sd = mission.vehicle.safe_distance_m
    tall = [o for o in mission.obstacles if o.height_m + sd > height_m]  # (44): cannot overfly at this height
    centres = np.array([o.center for o in tall], dtype=float).reshape(-1, 2)
    r_plan = planning_radius_m(mission, np.array([o.radius_m + sd for o in tall], dtype=float))
    gx = lo[0] + (np.arange(nx) + 0.5) * cell
    gy = lo[1] + (np.arange(ny) + 0.5) * cell
    blocked = np.zeros((nx, ny), dtype=bool)
    inflate = cell * _SQRT2 / 2.0  # a free cell's centre-to-centre moves stay outside the discs
    for (cx, cy), r in zip(centres, r_plan, strict=True):
        blocked |= np.hypot(gx[:, None] - cx, gy[None, :] - cy) < r + inflate
    return AstarGrid(origin_xy=lo, cell_m=cell, blocked=blocked, disc_xy=centres, disc_r_m=r_plan)


def _octile(a: tuple[int, int], b: tuple[int, int]) -> float:
    dx, dy = abs(a[0] - b[0]), abs(a[1] - b[1])
    return (dx + dy) + (_SQRT2 - 2.0) * min(dx, dy)


def astar_cells(grid: AstarGrid, start: tuple[int, int], goal: tuple[int, int]) -> list[tuple[int, int]]:
    """A* (8-connected, octile heuristic) from ``start`` to ``goal`` cells; raises PlanningError if none."""
    blocked = grid.blocked
    nx, ny = grid.shape
    if blocked[start] or blocked[goal]:
        raise PlanningError("A* start or goal cell is blocked")
    g_best = {start: 0.0}
    parent: dict[tuple[int, int], tuple[int, int]] = {}
    heap: list[tuple[float, float, tuple[int, int]]] = [(_octile(start, goal), 0.0, start)]
    closed: set[tuple[int, int]] = set()
    expansions = 0
    while heap:
        _f, neg_g, cur = heapq.heappop(heap)
        if cur in closed:
            continue
        if cur == goal:
            path = [cur]
            while path[-1] in parent:
                path.append(parent[path[-1]])
            return path[::-1]
        closed.add(cur)
        expansions += 1
        if expansions > MAX_EXPANSIONS:
            break
        g = -neg_g
        ci, cj = cur
        for di, dj, cost in _MOVES:
            i, j = ci + di, cj + dj
            if i < 0 or j < 0 or i >= nx or j >= ny or blocked[i, j]:
                continue
            if di and dj and (blocked[ci + di, cj] or blocked[ci, cj + dj]):
                continue  # no corner cutting between two blocked cells
            nxt = (i, j)
            ng = g + cost
            if ng < g_best.get(nxt, math.inf):
                g_best[nxt] = ng
                parent[nxt] = cur
                # Ties on f go to the larger g (deeper node): far fewer expansions on open grids.
                heapq.heappush(heap, (ng + _octile(nxt, goal), -ng, nxt))
    raise PlanningError("no path: the target is enclosed by obstacles (A* found no route on the grid)")


def _nearest_free(grid: AstarGrid, xy: FloatArray, allowed: NDArray[np.bool_] | None = None) -> tuple[int, int]:
    """The free cell (within ``allowed`` when given and non-empty) whose centre is nearest to xy."""
    free = ~grid.blocked
    if allowed is not None and np.any(free & allowed):
        free = free & allowed
    idx = np.argwhere(free)
    if idx.shape[0] == 0:
        raise PlanningError("no free cell on the flight plane")
    centres = grid.origin_xy + (idx + 0.5) * grid.cell_m
    k = int(np.argmin(np.hypot(centres[:, 0] - xy[0], centres[:, 1] - xy[1])))
    return int(idx[k, 0]), int(idx[k, 1])


def _string_pull(grid: AstarGrid, pts: FloatArray) -> FloatArray:
    """Shortcut the cell path: from each kept point, jump to the farthest point in line of sight."""
    if pts.shape[0] <= 2:
        return pts
    out = [pts[0]]
    i = 0
    last = pts.shape[0] - 1
    while i < last:
        j = last
        while j > i + 1 and not grid.line_clear(pts[i], pts[j]):
            j -= 1
        out.append(pts[j])
        i = j
    return np.asarray(out, dtype=float)


def planned_path_xy(grid: AstarGrid, a_xy: FloatArray, b_xy: FloatArray,
                    b_cell: tuple[int, int] | None = None) -> FloatArray:
    """Shortened A* polyline (V, 2) from a to b (b replaced by the centre of ``b_cell`` when given)."""
    a_xy = np.asarray(a_xy, dtype=float)[:2]
    b_xy = np.asarray(b_xy, dtype=float)[:2]
    if grid.line_clear(a_xy, b_xy) and b_cell is None:
        return np.vstack([a_xy, b_xy])
    sa = grid.cell_of(a_xy)
    if grid.blocked[sa]:
        sa = _nearest_free(grid, a_xy)
    sb = b_cell if b_cell is not None else grid.cell_of(b_xy)
    if grid.blocked[sb]:
        sb = _nearest_free(grid, b_xy)
    cells = astar_cells(grid, sa, sb)
    end = grid.centre(sb) if b_cell is not None or grid.blocked[grid.cell_of(b_xy)] else b_xy
    pts = np.vstack([a_xy, *[grid.centre(c) for c in cells[1:-1]], end])
    return _string_pull(grid, pts)


def _timed_leg(poly: FloatArray, h_from: float, h_to: float, slot_s: float, v_max: float, a_max: float,
               v0: float) -> FloatArray:
    """Slot positions (n, 3) along the polyline (excluding its first point) at the eq.-(57) profile, rest at the end."""
    seg = np.linalg.norm(np.diff(poly, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    length = float(cum[-1])
    if length < 1e-9:
        return np.zeros((0, 3))
    s = leg_positions([0.0, 0.0, 0.0], [length, 0.0, 0.0], slot_s, v_max, a_max, v0=v0, v1=0.0)[:, 0]
    xy = np.column_stack([np.interp(s, cum, poly[:, 0]), np.interp(s, cum, poly[:, 1])])
    h = h_from + (h_to - h_from) * s / length
    return np.column_stack([xy, h])


def _hover_point(grid: AstarGrid, corridor: Corridor, sn_xy: FloatArray) -> tuple[FloatArray, tuple[int, int] | None]:
    """The SN projection, or the nearest free cell centre inside the corridor when the projection is blocked."""
    cell = grid.cell_of(sn_xy)
    if not grid.blocked[cell] and grid.line_clear(sn_xy, sn_xy):
        return sn_xy.copy(), None
    nx, ny = grid.shape
    gx = grid.origin_xy[0] + (np.arange(nx) + 0.5) * grid.cell_m
    gy = grid.origin_xy[1] + (np.arange(ny) + 0.5) * grid.cell_m
    centres = np.stack(np.meshgrid(gx, gy, indexing="ij"), axis=-1).reshape(-1, 2)
    inside = corridor.contains(centres).reshape(nx, ny)
    best = _nearest_free(grid, sn_xy, inside)
    return grid.centre(best), best


def build_astar_initial_path(
    mission: Mission,
    channel: Channel,
    state: VehicleState,
    jammers_xyh: ArrayLike,
    bits_remaining: ArrayLike,
    *,
    jammer_radius_m: ArrayLike | None = None,
    jammer_ids: Sequence[str] | None = None,
    height_m: float | None = None,
) -> InitialPath:
    """The A* initial path from ``state`` (same call as :func:`~companion.planning.initial_path.build_initial_path`).

    Raises PlanningError when a leg has no path (target enclosed by obstacles).
    """
    veh = mission.vehicle
    slot = mission.planner.slot_s
    v_max, a_max = veh.v_max_mps, veh.a_max_mps2
    h = flight_height_m(mission, height_m)
    bits = np.asarray(bits_remaining, dtype=float).reshape(-1)
    n_sn = channel.n_sensors
    if bits.shape[0] != n_sn:
        raise ValueError(f"bits_remaining has {bits.shape[0]} entries for {n_sn} sensors")
    jam = np.asarray(jammers_xyh, dtype=float).reshape(-1, 3)
    radius = np.zeros(jam.shape[0]) if jammer_radius_m is None else np.asarray(jammer_radius_m, float).reshape(-1)
    jam_ids = list(jammer_ids) if jammer_ids is not None else [j.id for j in mission.jammers]
    corridors: tuple[Corridor | Unservable, ...] = find_corridors(
        channel,
        jam,
        h,
        box=mission.box(),
        sensor_ids=[s.id for s in mission.sensors],
        jammer_radius_m=radius if jam.shape[0] else None,
        jammer_ids=jam_ids if len(jam_ids) == jam.shape[0] else None,
    )
    served = [k for k in range(n_sn) if bits[k] > 0.0 and isinstance(corridors[k], Corridor)]
    goal = np.asarray(mission.goal, dtype=float)
    p0 = np.asarray(state.p, dtype=float).reshape(3)
    order = visit_order(p0[:2], goal[:2], channel.sensor_pos[served, :2], served) if served else ()
    # Obstacles are blocked at the lowest height any leg flies at (conservative for climbs and descents).
    grid = grid_for(mission, min(h, float(p0[2]), float(goal[2])), extra_xy=[p0[:2], goal[:2]])

    # Legs first (rest to rest, so they do not depend on the hovers): cur -> SN ... -> goal.
    legs: list[FloatArray] = []
    hovers: list[FloatArray] = []
    cur = p0.copy()
    for i, k in enumerate(order):
        cor = corridors[k]
        assert isinstance(cor, Corridor)
        hover_xy, hover_cell = _hover_point(grid, cor, channel.sensor_pos[k, :2].astype(float))
        poly = planned_path_xy(grid, cur[:2], hover_xy, hover_cell)
        v0 = _along_track(state.v, poly) if i == 0 else 0.0
        legs.append(_timed_leg(poly, float(cur[2]), h, slot, v_max, a_max, v0))
        cur = np.array([hover_xy[0], hover_xy[1], h])
        hovers.append(cur)
    poly = planned_path_xy(grid, cur[:2], goal[:2])
    v0 = _along_track(state.v, poly) if not order else 0.0
    legs.append(_timed_leg(poly, float(cur[2]), float(goal[2]), slot, v_max, a_max, v0))

    # Every leg slot inside an SN's corridor collects (>= r_th there, worst case); the hover makes up the rest.
    points: list[FloatArray] = [p0[None, :]]
    owner: list[int] = [-1]
    collects: list[NDArray[np.bool_]] = [np.zeros(n_sn, dtype=bool)]
    for i, leg in enumerate(legs):
        flags = np.zeros((leg.shape[0], n_sn), dtype=bool)
        for k in order:
            cor = corridors[k]
            assert isinstance(cor, Corridor)
            flags[:, k] = cor.contains(leg[:, :2]) & (np.abs(leg[:, 2] - h) < AT_HEIGHT_TOL_M)
        points.append(leg)
        owner.extend([-1] * leg.shape[0])
        collects.extend(list(flags))
        if i < len(order):
            k = order[i]
            near = np.concatenate([flags[:, k], _inside(corridors[k], legs[i + 1], h)])
            along = np.vstack([leg, legs[i + 1]])[near]
            got = _worst_bits(channel, k, along, jam, radius, slot)
            n_hover = _hover_slots(channel, k, hovers[i], jam, radius, max(float(bits[k]) - got, 0.0), slot)
            points.append(np.repeat(hovers[i][None, :], n_hover, axis=0))
            owner.extend([k] * n_hover)
            collects.extend([np.zeros(n_sn, dtype=bool)] * n_hover)
    pts = np.vstack(points)
    if not np.allclose(pts[-1], goal):
        pts = np.vstack([pts, goal[None, :]])
        owner.append(-1)
        collects.append(np.zeros(n_sn, dtype=bool))
    dwell = np.zeros((n_sn, pts.shape[0]), dtype=bool)
    own = np.asarray(owner)
    leg_collect = np.asarray(collects).T
    for k in served:
        dwell[k] = (own == k) | leg_collect[k]
    dwell[:, 0] = False  # slot 0 is the current state
    return InitialPath(
        t0_s=float(state.t_s), slot_s=slot, positions=pts, dwell=dwell, order=tuple(order), corridors=corridors
    )


def _along_track(v: FloatArray, poly: FloatArray) -> float:
    """The current velocity's component along the first segment of ``poly`` (>= 0)."""
    if poly.shape[0] < 2:
        return 0.0
    d = poly[1] - poly[0]
    n = float(np.linalg.norm(d))
    return max(float(np.dot(np.asarray(v, dtype=float)[:2], d) / n), 0.0) if n > 1e-9 else 0.0


def _inside(corridor: Corridor | Unservable, pts: FloatArray, h: float) -> NDArray[np.bool_]:
    if not isinstance(corridor, Corridor) or pts.shape[0] == 0:
        return np.zeros(pts.shape[0], dtype=bool)
    return np.asarray(corridor.contains(pts[:, :2]) & (np.abs(pts[:, 2] - h) < AT_HEIGHT_TOL_M), dtype=bool)


def _worst_bits(channel: Channel, k: int, pts: FloatArray, jam: FloatArray, radius: FloatArray,
                slot_s: float) -> float:
    """Bits SN k delivers over the slots ``pts`` at the worst-case effective rate (11), (26i)-(26j)."""
    if pts.shape[0] == 0:
        return 0.0
    worst = worst_case_jammers(pts, jam, radius) if jam.shape[0] else np.zeros((pts.shape[0], 0, 3))
    return float(np.sum(channel.effective_rate_bps(pts, k, worst))) * slot_s


def _hover_slots(channel: Channel, k: int, p: FloatArray, jam: FloatArray, radius: FloatArray, bits: float,
                 slot_s: float) -> int:
    """Slots at ``p`` that deliver ``bits`` (+ DWELL_MARGIN) at the worst-case expected rate there (>= r_th)."""
    worst = worst_case_jammers(p[None, :], jam, radius)[0] if jam.shape[0] else np.zeros((0, 3))
    rate = float(channel.rate_bps(p[None, :], k, worst)[0])
    rate = max(rate, channel.min_rate_bps) if rate >= channel.min_rate_bps else channel.min_rate_bps
    return max(math.ceil((1.0 + DWELL_MARGIN) * bits / (rate * slot_s) - 1e-9), 1)  # >= 1: the arrival slot
