"""Small local initial paths for the planner tests (a polyline flown with a trapezoidal profile)."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from companion.mission import Mission
from companion.planning.channel import Channel
from companion.planning.types import Corridor, InitialPath, Unservable, VehicleState

FloatArray = NDArray[np.float64]


def trapezoid_along(points: FloatArray, v_max: float, a_max: float, slot_s: float) -> FloatArray:
    """Positions on the slot grid along a polyline, from rest to rest at v_max / a_max (eq. 57)."""
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    total = float(cum[-1])
    if total < 1e-9:
        return points[:1].copy()
    t_acc = v_max / a_max
    if total < v_max * t_acc:  # triangular profile (errata (57))
        t_acc = math.sqrt(total / a_max)
        v_top = a_max * t_acc
        t_cruise = 0.0
    else:
        v_top = v_max
        t_cruise = (total - v_max * t_acc) / v_max
    t_end = 2 * t_acc + t_cruise
    n = max(1, math.ceil(t_end / slot_s))
    t = np.linspace(0.0, t_end, n + 1)
    s = np.where(
        t < t_acc,
        0.5 * a_max * t**2,
        np.where(
            t < t_acc + t_cruise,
            0.5 * a_max * t_acc**2 + v_top * (t - t_acc),
            total - 0.5 * a_max * np.maximum(t_end - t, 0.0) ** 2,
        ),
    )
    out = np.column_stack([np.interp(s, cum, points[:, i]) for i in range(3)])
    return out


def polyline_initial_path(
    mission: Mission,
    state: VehicleState,
    via: list[list[float]],
    *,
    dwell_at: int | None = None,
    dwell_slots: int = 0,
) -> InitialPath:
    """Start -> via... -> goal; optionally hover ``dwell_slots`` at via[dwell_at] (marked as dwell for SN 0)."""
    veh = mission.vehicle
    slot = mission.planner.slot_s
    pts = [np.asarray(state.p, dtype=float)] + [np.asarray(p, dtype=float) for p in via] + [np.asarray(mission.goal)]
    k = len(mission.sensors)
    if dwell_at is None or dwell_slots == 0:
        pos = trapezoid_along(np.array(pts), veh.v_max_mps, veh.a_max_mps2, slot)
        dwell = np.zeros((k, pos.shape[0]), dtype=bool)
    else:
        first = trapezoid_along(np.array(pts[: dwell_at + 2]), veh.v_max_mps, veh.a_max_mps2, slot)
        second = trapezoid_along(np.array(pts[dwell_at + 1 :]), veh.v_max_mps, veh.a_max_mps2, slot)
        hover = np.repeat(first[-1:], dwell_slots, axis=0)
        pos = np.vstack([first, hover, second[1:]])
        dwell = np.zeros((k, pos.shape[0]), dtype=bool)
        dwell[0, first.shape[0] - 1 : first.shape[0] + dwell_slots] = True
    corridors: tuple[Corridor | Unservable, ...] = ()
    return InitialPath(
        t0_s=state.t_s, slot_s=slot, positions=pos, dwell=dwell, order=tuple(range(k)), corridors=corridors
    )


def paper_initial_path(mission: Mission, state: VehicleState, h_dwell: float = 15.0) -> InitialPath:
    """Detour north of tower1, hover above the SN long enough at a conservative rate, then to the goal."""
    ch = Channel.from_mission(mission)
    bits = mission.sensors[0].data_bits
    sn = mission.sensors[0].position
    above = [sn[0], sn[1], h_dwell]
    if bits == 0:
        return polyline_initial_path(mission, state, [[120.0, 50.0, 30.0]])
    slots = max(1, math.ceil(bits / (2.0 * ch.min_rate_bps) / mission.planner.slot_s))
    return polyline_initial_path(mission, state, [[120.0, 50.0, 30.0], above], dwell_at=1, dwell_slots=slots)
