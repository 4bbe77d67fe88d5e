"""Minimum-time initial path through the corridors (paper Algorithm 2, eqs. 55-63; docs/paper-corrections.md, (57)).

For every served SN, in visit order (nearest neighbour + 2-opt):

* a full-speed leg from the current point to the corridor entry p2 on the line to
  the SN (eqs. 55-57): accelerate at a_max to v_max, cruise, decelerate. The leg is
  shorter than v_max²/a_max -> triangular profile, never a negative N12 (docs/paper-corrections.md, (57)).
  Positions lie along the leg's unit direction. Skipped when already in the corridor.
* a constant-speed dwell p2 -> p3 (the SN projection at flight height) -> p4 (the
  corridor exit towards the next target) with N2 + N3 = ceil(Q / (r_th δ)) slots
  split by distance (58)-(63). Every dwell slot is inside the corridor, where the
  rate is at least r_th, so the dwell collects at least Q.

Then a full-speed leg to the goal that ends at rest. Legs join at the dwell speed
instead of stopping (the paper's legs start and end at rest; joining at the dwell
speed gives SCA a smoother guess). The first leg starts with the along-track
component of the current velocity (the receding-horizon start). Afterwards the
obstacle correction (Algorithm 3) moves points sideways, segments that became
longer than v_max·δ are subdivided, and dwell slots pushed out of a corridor are
made up by hovering at the best dwell point.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from companion.planning.channel import Channel
from companion.planning.corridor import find_corridors
from companion.planning.leg_profile import leg_positions
from companion.planning.obstacles import correct_path, segments_clear
from companion.planning.ordering import best_order
from companion.planning.types import Corridor, InitialPath, Unservable, VehicleState
from companion.planning.visit_costs import site_xy, visit_costs
from uavdc.mission import Mission

__all__ = ["build_initial_path", "flight_height_m"]

FloatArray = NDArray[np.float64]

# Dwell points are kept this far inside the corridor boundary (metres).
INSIDE_MARGIN_M = 0.5
# Heights closer than this count as "at the corridor height".
HEIGHT_TOL_M = 1.0


def flight_height_m(mission: Mission, height_m: float | None = None) -> float:
    """The planned flight height: ``height_m`` or the h of ``start``, clamped to [h_min, h_max]."""
    h = mission.start[2] if height_m is None else height_m
    return float(min(max(h, mission.vehicle.h_min_m), mission.vehicle.h_max_m))


def _enter_param(c: Corridor, x0: FloatArray, x1: FloatArray) -> float:
    """Smallest t in [0, 1] with x0 + t (x1 - x0) inside the corridor (x1 inside)."""
    d = x1 - x0
    ad = c.A @ d
    slack = c.b - c.A @ x0
    t = 0.0
    for i in range(ad.shape[0]):
        if ad[i] < -1e-12:
            t = max(t, slack[i] / ad[i])
    return min(max(t, 0.0), 1.0)


def _exit_param(c: Corridor, x0: FloatArray, x1: FloatArray) -> float:
    """Largest t in [0, 1] with x0 + t (x1 - x0) inside the corridor (x0 inside)."""
    d = x1 - x0
    ad = c.A @ d
    slack = c.b - c.A @ x0
    t = 1.0
    for i in range(ad.shape[0]):
        if ad[i] > 1e-12:
            t = min(t, slack[i] / ad[i])
    return min(max(t, 0.0), 1.0)


def _dwell_positions(p2: FloatArray, p3: FloatArray, p4: FloatArray, n_slots: int) -> FloatArray:
    """Eqs. (60)-(63): n_slots constant-speed positions p2 -> p3 -> p4 split by distance (excl. p2)."""
    d2 = float(np.linalg.norm(p3 - p2))
    d3 = float(np.linalg.norm(p4 - p3))
    total = d2 + d3
    if total < 1e-9:
        return np.repeat(p3[None, :], n_slots, axis=0)
    n2 = round(n_slots * d2 / total)
    n2 = min(max(n2, 1 if d2 > 1e-9 else 0), n_slots - (1 if d3 > 1e-9 else 0))
    n3 = n_slots - n2
    parts = []
    if n2 > 0:
        f = np.arange(1, n2 + 1, dtype=float)[:, None] / n2
        parts.append(p2 + f * (p3 - p2))
    if n3 > 0:
        f = np.arange(1, n3 + 1, dtype=float)[:, None] / n3
        parts.append(p3 + f * (p4 - p3))
    return np.vstack(parts)


def _subdivide(pts: FloatArray, dwell: NDArray[np.bool_], max_step_m: float) -> tuple[FloatArray, NDArray[np.bool_]]:
    """Insert points on segments longer than max_step_m; inserted points are dwell if both ends are."""
    seg = np.diff(pts, axis=0)
    n = np.maximum(np.ceil(np.linalg.norm(seg, axis=1) / max_step_m - 1e-9).astype(int), 1)
    if np.all(n == 1):
        return pts, dwell
    owner = np.repeat(np.arange(seg.shape[0]), n)  # segment of every new point
    first = np.concatenate([[0], np.cumsum(n)[:-1]])
    step = np.arange(owner.shape[0]) - first[owner] + 1  # 1..n within its segment
    frac = (step / n[owner])[:, None]
    new_pts = np.vstack([pts[:1], pts[owner] + frac * seg[owner]])
    both = dwell[:, :-1] & dwell[:, 1:]
    flags = both[:, owner]
    is_end = step == n[owner]
    flags[:, is_end] = dwell[:, 1:]
    return new_pts, np.concatenate([dwell[:, :1], flags], axis=1)


def _retime(
    pts: FloatArray, dwell: NDArray[np.bool_], max_step_m: float, mission: Mission
) -> tuple[FloatArray, NDArray[np.bool_]]:
    """Make every slot step at most max_step_m (v_max·δ) after the obstacle correction.

    A run of consecutive too-long steps outside any dwell is re-spaced evenly by
    arc length with the fewest slots that suffice (sideways moves lengthen a whole
    stretch by a little; one extra slot per step would be wasteful), provided the
    re-spaced chords still clear the obstacles; otherwise each step is subdivided.
    """
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    over = seg > max_step_m * (1.0 + 1e-9)
    if not over.any():
        return pts, dwell
    out_p: list[FloatArray] = [pts[:1]]
    out_d: list[NDArray[np.bool_]] = [dwell[:, :1]]
    i = 0
    n_seg = seg.shape[0]
    while i < n_seg:
        if not over[i]:
            out_p.append(pts[i + 1 : i + 2])
            out_d.append(dwell[:, i + 1 : i + 2])
            i += 1
            continue
        j = i
        while j < n_seg and over[j]:
            j += 1
        run = pts[i : j + 1]  # points i..j, segments i..j-1 all too long
        cum = np.concatenate([[0.0], np.cumsum(seg[i:j])])
        n = max(math.ceil(float(cum[-1]) / max_step_m - 1e-9), 1)
        s = cum[-1] * np.arange(1, n + 1, dtype=float) / n
        even = np.column_stack([np.interp(s, cum, run[:, c]) for c in range(3)])
        even[-1] = pts[j]
        interior_dwell = bool(dwell[:, i + 1 : j].any()) if j > i + 1 else False
        if j > i + 1 and not interior_dwell and segments_clear(np.vstack([pts[i : i + 1], even]), mission):
            flags = np.zeros((dwell.shape[0], n), dtype=bool)
            flags[:, -1] = dwell[:, j]
        else:
            even, flags = _subdivide(run, dwell[:, i : j + 1], max_step_m)
            even, flags = even[1:], flags[:, 1:]
        out_p.append(even)
        out_d.append(flags)
        i = j
    return np.vstack(out_p), np.concatenate(out_d, axis=1)


class _Layout:
    """The initial path as it is laid out: slot positions and whose dwell each slot is (-1: none)."""

    def __init__(self, p0: FloatArray) -> None:
        self.points: list[FloatArray] = [p0[None, :]]
        self.owner: list[int] = [-1]  # slot 0 is the state

    def add(self, seg: FloatArray, who: int) -> None:
        if seg.shape[0]:
            self.points.append(seg)
            self.owner.extend([who] * seg.shape[0])

    def positions(self) -> FloatArray:
        return np.vstack(self.points)

    def dwell(self, n_sn: int, served: Sequence[int]) -> NDArray[np.bool_]:
        """(K, N + 1): the dwell slots of every served SN."""
        own = np.asarray(self.owner)
        dwell = np.zeros((n_sn, own.shape[0]), dtype=bool)
        for k in served:
            dwell[k] = own == k
        return dwell


def _dwell_points(
    cor: Corridor, cur: FloatArray, p3: FloatArray, nxt: FloatArray, h: float, moving_past: bool
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """p2 (corridor entry on the line to the SN), p3 (the SN at flight height), p4 (exit towards ``nxt``).

    Eqs. (58)-(63): the dwell runs p2 -> p3 -> p4 inside the corridor, INSIDE_MARGIN_M
    within its boundary. From a point already in the corridor the dwell starts
    there; ``moving_past`` (the first SN of a receding horizon, already passed and
    moving on) does not turn back to p3.
    """
    inside = bool(cor.contains(cur[:2], tol_m=-1e-6)[0]) and abs(cur[2] - h) < HEIGHT_TOL_M
    if inside:
        p2 = np.array([cur[0], cur[1], h])
        if moving_past:
            p3 = p2.copy()
    else:
        t = _enter_param(cor, cur[:2], p3[:2])
        seg_len = float(np.linalg.norm(p3[:2] - cur[:2]))
        t = min(t + INSIDE_MARGIN_M / seg_len, 1.0) if seg_len > 1e-9 else 1.0
        p2 = np.array([*(cur[:2] + t * (p3[:2] - cur[:2])), h])
    t4 = _exit_param(cor, p3[:2], nxt[:2]) if cor.contains(p3[:2])[0] else 0.0
    out_len = float(np.linalg.norm(nxt[:2] - p3[:2]))
    t4 = max(t4 - INSIDE_MARGIN_M / out_len, 0.0) if out_len > 1e-9 else 0.0
    p4 = np.array([*(p3[:2] + t4 * (nxt[:2] - p3[:2])), h])
    return p2, p3, p4


def _lay_out(
    mission: Mission,
    channel: Channel,
    state: VehicleState,
    corridors: tuple[Corridor | Unservable, ...],
    order: Sequence[int],
    bits: FloatArray,
    h: float,
) -> tuple[_Layout, NDArray[np.int_]]:
    """Algorithm 2's legs and dwells in visit order, then the leg to the goal at rest.

    Also returns, per SN, the dwell slots at r_th that deliver its bits
    (ceil(Q / (r_th δ))), which the obstacle correction must keep.
    """
    veh = mission.vehicle
    slot = mission.planner.slot_s
    v_max, a_max = veh.v_max_mps, veh.a_max_mps2
    goal = np.asarray(mission.goal, dtype=float)
    cur = np.asarray(state.p, dtype=float).reshape(3).copy()
    layout = _Layout(cur.copy())
    needed = np.zeros(channel.n_sensors, dtype=int)
    # Along-track component of the current velocity starts the first leg.
    first_target = np.array([*channel.sensor_pos[order[0], :2], h]) if order else goal
    heading = first_target - cur
    hn = float(np.linalg.norm(heading))
    v_start = float(np.dot(state.v, heading) / hn) if hn > 1e-9 else 0.0
    for idx, k in enumerate(order):
        cor = corridors[k]
        assert isinstance(cor, Corridor)
        p3 = np.array([channel.sensor_pos[k, 0], channel.sensor_pos[k, 1], h])
        nxt = np.array([*channel.sensor_pos[order[idx + 1], :2], h]) if idx + 1 < len(order) else goal
        moving_past = idx == 0 and float(np.dot(state.v[:2], p3[:2] - cur[:2])) < 0.0
        p2, p3, p4 = _dwell_points(cor, cur, p3, nxt, h, moving_past)
        length = float(np.linalg.norm(p3 - p2) + np.linalg.norm(p4 - p3))
        needed[k] = math.ceil(bits[k] / (channel.min_rate_bps * slot) - 1e-12)  # slots at r_th that deliver the bits
        n_dwell = max(int(needed[k]), math.ceil(length / (v_max * slot) - 1e-9), 1)
        v_dwell = length / (n_dwell * slot)
        layout.add(leg_positions(cur, p2, slot, v_max, a_max, v0=v_start, v1=v_dwell), -1)
        if len(layout.owner) > 1:
            layout.owner[-1] = k  # p2 (or the point already in the corridor) collects too; slot 0 is the state
        layout.add(_dwell_positions(p2, p3, p4, n_dwell), k)
        cur, v_start = p4, v_dwell
    layout.add(leg_positions(cur, goal, slot, v_max, a_max, v0=v_start, v1=0.0), -1)
    if layout.points[-1].shape[0] == 0 or not np.allclose(layout.positions()[-1], goal):
        layout.add(goal[None, :], -1)
    return layout, needed


def _visit_order(
    mission: Mission,
    p0: FloatArray,
    goal: FloatArray,
    corridors: tuple[Corridor | Unservable, ...],
    served: list[int],
    sensor_xy: FloatArray,
    h: float,
) -> tuple[int, ...]:
    """The served SNs in the order of least flight time (:mod:`~companion.planning.visit_costs`; exact up to 8)."""
    sites = []
    for k in served:
        cor = corridors[k]
        assert isinstance(cor, Corridor)
        sites.append(site_xy(cor, sensor_xy[k]))
    if not sites:
        return ()
    order = best_order(visit_costs(mission, p0[:2], goal[:2], sites, h))
    return tuple(served[i] for i in order)


def build_initial_path(
    mission: Mission,
    channel: Channel,
    state: VehicleState,
    jammers_xyh: ArrayLike,
    bits_remaining: ArrayLike,
    *,
    height_m: float | None = None,
    jammer_radius_m: ArrayLike | None = None,
    jammer_ids: Sequence[str] | None = None,
    avoid_obstacles: bool = True,
    obstacle_step_m: float = 1.0,
) -> InitialPath:
    """Algorithm 2 (+ Algorithm 3 when ``avoid_obstacles``): the initial discrete path from ``state``.

    ``bits_remaining`` (K,) is what each SN still has to deliver; SNs with <= 0 bits
    or without a corridor are skipped (their corridor entry says why). Steps: the
    corridors (Algorithm 1), the visit order (:func:`_visit_order`), the legs and dwells
    (:func:`_lay_out`), the obstacle correction (Algorithm 3) with the re-timing
    of stretched steps and the dwell slots it pushed out of a corridor made up.
    """
    slot = mission.planner.slot_s
    h = flight_height_m(mission, height_m)
    bits = np.asarray(bits_remaining, dtype=float).reshape(-1)
    n_sn = channel.n_sensors
    if bits.shape[0] != n_sn:
        raise ValueError(f"bits_remaining has {bits.shape[0]} entries for {n_sn} sensors")
    jam_ids = list(jammer_ids) if jammer_ids is not None else [j.id for j in mission.jammers]
    corridors = find_corridors(
        channel,
        jammers_xyh,
        h,
        box=mission.box(),
        sensor_ids=[s.id for s in mission.sensors],
        jammer_radius_m=jammer_radius_m,
        jammer_ids=jam_ids if len(jam_ids) == np.asarray(jammers_xyh).reshape(-1, 3).shape[0] else None,
    )
    served = [k for k in range(n_sn) if bits[k] > 0.0 and isinstance(corridors[k], Corridor)]
    goal = np.asarray(mission.goal, dtype=float)
    p0 = np.asarray(state.p, dtype=float).reshape(3)
    order = _visit_order(mission, p0, goal, corridors, served, channel.sensor_pos[:, :2], h)
    layout, needed = _lay_out(mission, channel, state, corridors, order, bits, h)
    pts, dwell = layout.positions(), layout.dwell(n_sn, served)
    if avoid_obstacles and mission.obstacles:
        pts = correct_path(pts, mission, obstacle_step_m)
        pts, dwell = _retime(pts, dwell, mission.vehicle.v_max_mps * slot, mission)
        pts, dwell = _make_up_dwell(pts, dwell, corridors, needed, h, channel.sensor_pos[:, :2])
    return InitialPath(
        t0_s=float(state.t_s),
        slot_s=slot,
        positions=pts,
        dwell=dwell,
        order=tuple(order),
        corridors=corridors,
    )


def _make_up_dwell(
    pts: FloatArray,
    dwell: NDArray[np.bool_],
    corridors: tuple[Corridor | Unservable, ...],
    needed: NDArray[np.int_],
    h: float,
    sensor_xy: FloatArray,
) -> tuple[FloatArray, NDArray[np.bool_]]:
    """Keep dwell flags only inside the corridor; hover at the best remaining dwell point for any deficit."""
    for k, cor in enumerate(corridors):
        if not isinstance(cor, Corridor) or needed[k] <= 0:
            continue
        at_h = np.abs(pts[:, 2] - h) < HEIGHT_TOL_M
        dwell[k] &= cor.contains(pts[:, :2]) & at_h
        deficit = int(needed[k] - dwell[k].sum())
        if deficit <= 0:
            continue
        idx = np.flatnonzero(dwell[k])
        if idx.size == 0:
            continue  # nothing of the corridor is reachable safely; SCA/check will report it
        gap = pts[idx, :2] - sensor_xy[k]
        best = int(idx[np.argmin(np.hypot(gap[:, 0], gap[:, 1]))])
        if best == 0:
            continue  # slot 0 is the current state; never duplicate it
        pts = np.insert(pts, best, np.repeat(pts[best : best + 1], deficit, axis=0), axis=0)
        extra = np.zeros((dwell.shape[0], deficit), dtype=bool)
        extra[k] = True
        dwell = np.concatenate([dwell[:, :best], extra, dwell[:, best:]], axis=1)
    return pts, dwell
