"""Jammer motions of the mission format (spec §2): where a jammer truly is at time t.

Used by the SITL (ground truth), by ``companion plan`` (jammers at t = 0) and by
the review (true tracks). t is seconds since the SITL started.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from companion.mission import CircleMotion, JammerMotion, Mission, StaticMotion, WaypointMotion

__all__ = ["jammer_xy", "jammers_xy", "mission_jammers_at"]


def _waypoint_xy(m: WaypointMotion, t_s: float) -> tuple[float, float]:
    pts = m.points
    t0, t_end = pts[0][0], pts[-1][0]
    if len(pts) == 1 or t_s <= t0:
        return pts[0][1], pts[0][2]
    span = t_end - t0
    if m.repeat == "loop":
        # The loop closes from the last point back to the first over one average leg.
        leg = span / (len(pts) - 1)
        period = span + leg
        u = (t_s - t0) % period
        if u > span:
            f = (u - span) / leg
            return (pts[-1][1] + f * (pts[0][1] - pts[-1][1]), pts[-1][2] + f * (pts[0][2] - pts[-1][2]))
        t_s = t0 + u
    elif m.repeat == "pingpong":
        u = (t_s - t0) % (2.0 * span)
        t_s = t0 + (u if u <= span else 2.0 * span - u)
    elif t_s >= t_end:
        return pts[-1][1], pts[-1][2]
    times = [p[0] for p in pts]
    i = int(np.searchsorted(times, t_s, side="right")) - 1
    i = min(max(i, 0), len(pts) - 2)
    (ta, xa, ya), (tb, xb, yb) = pts[i], pts[i + 1]
    f = (t_s - ta) / (tb - ta)
    return xa + f * (xb - xa), ya + f * (yb - ya)


def jammer_xy(motion: JammerMotion, t_s: float) -> tuple[float, float]:
    """Horizontal position (x north, y east) of one motion at time t_s."""
    if isinstance(motion, StaticMotion):
        return motion.position
    if isinstance(motion, WaypointMotion):
        return _waypoint_xy(motion, t_s)
    if isinstance(motion, CircleMotion):
        ang = math.radians(motion.phase_deg) + 2.0 * math.pi * t_s / motion.period_s
        return (motion.center[0] + motion.radius_m * math.cos(ang), motion.center[1] + motion.radius_m * math.sin(ang))
    raise TypeError(f"unknown motion {motion!r}")  # unreachable: the model admits only the three types


def jammers_xy(mission: Mission, t_s: float) -> NDArray[np.float64]:
    """True (J, 2) jammer positions from ``mission.sim``; raises if the mission has no sim block."""
    if mission.sim is None:
        raise ValueError("mission has no sim block: true jammer positions are unknown")
    return np.array([jammer_xy(mission.sim.jammer_motion[j.id], t_s) for j in mission.jammers], dtype=float).reshape(
        -1, 2
    )


def mission_jammers_at(mission: Mission, t_s: float) -> list[tuple[float, float] | None]:
    """Best-known jammer positions: truth from ``sim`` when present, else ``prior``, else None."""
    out: list[tuple[float, float] | None] = []
    for j in mission.jammers:
        if mission.sim is not None and j.id in mission.sim.jammer_motion:
            out.append(jammer_xy(mission.sim.jammer_motion[j.id], t_s))
        else:
            out.append(j.prior)
    return out
