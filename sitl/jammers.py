"""True jammer motion (spec §2: ``static``, ``waypoints`` with none/loop/pingpong, ``circle``).

``JammerTruth(mission).position_xy(t_s)`` is the one evaluation of the ground
truth; the SITL's bearing sensor and radio, the planner's ``plan`` command and
the review all use it. Time t is seconds since the SITL started.

Conventions (documented choices):
* ``waypoints``: linear between points; before the first time the jammer sits
  at the first point; ``none`` holds the last point afterwards; ``loop``
  restarts the timeline (a jump back to the first point unless the file repeats
  it at the end); ``pingpong`` runs the timeline forwards then backwards.
* ``circle``: x = cx + r·cos θ, y = cy + r·sin θ with θ = phase + 2π t / period
  (x north, y east: increasing θ turns from north towards east, clockwise seen
  from above).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from companion.mission import CircleMotion, JammerMotion, Mission, StaticMotion, WaypointMotion

__all__ = ["JammerTruth", "motion_xy"]

FloatArray = NDArray[np.float64]


def _waypoints_xy(m: WaypointMotion, t_s: float) -> tuple[float, float]:
    ts = [p[0] for p in m.points]
    t0, t1 = ts[0], ts[-1]
    if len(ts) == 1 or t_s <= t0:
        return (m.points[0][1], m.points[0][2])
    span = t1 - t0
    u = t_s - t0
    if m.repeat == "loop":
        u = math.fmod(u, span)
    elif m.repeat == "pingpong":
        u = math.fmod(u, 2.0 * span)
        if u > span:
            u = 2.0 * span - u
    else:
        u = min(u, span)
    t = t0 + u
    xs = np.interp(t, ts, [p[1] for p in m.points])
    ys = np.interp(t, ts, [p[2] for p in m.points])
    return (float(xs), float(ys))


def motion_xy(m: JammerMotion, t_s: float) -> tuple[float, float]:
    """Horizontal position (x north, y east) of one motion at time ``t_s``."""
    if isinstance(m, StaticMotion):
        return (m.position[0], m.position[1])
    if isinstance(m, WaypointMotion):
        return _waypoints_xy(m, t_s)
    if isinstance(m, CircleMotion):
        th = math.radians(m.phase_deg) + 2.0 * math.pi * t_s / m.period_s
        return (m.center[0] + m.radius_m * math.cos(th), m.center[1] + m.radius_m * math.sin(th))
    raise TypeError(f"unknown jammer motion {type(m).__name__}")


@dataclass(frozen=True)
class JammerTruth:
    """Ground-truth jammer positions of a mission (from ``sim.jammer_motion``, else ``prior``)."""

    mission: Mission

    @property
    def n_jammers(self) -> int:
        return len(self.mission.jammers)

    def position_xy(self, t_s: float) -> FloatArray:
        """(J, 2) horizontal positions at time ``t_s``; a jammer with neither motion nor prior sits at (0, 0)."""
        out = np.zeros((self.n_jammers, 2))
        motions = self.mission.sim.jammer_motion if self.mission.sim is not None else {}
        for i, j in enumerate(self.mission.jammers):
            motion = motions.get(j.id)
            if motion is not None:
                out[i] = motion_xy(motion, t_s)
            elif j.prior is not None:
                out[i] = j.prior
        return out

    def position_xyh(self, t_s: float) -> FloatArray:
        """(J, 3) positions (x, y, h) with each jammer's height."""
        heights = np.array([j.height_m for j in self.mission.jammers], dtype=float)
        return np.column_stack([self.position_xy(t_s), heights]) if self.n_jammers else np.zeros((0, 3))
