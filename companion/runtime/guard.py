"""The final setpoint guard: nothing leaves the companion outside the mission's safe set.

Every setpoint is checked just before it is sent: finite numbers, inside the
height limits and the mission box, and outside every obstacle. The planner
already keeps the full ``safe_distance_m`` (eq. 44); the guard enforces a
harder floor — the physical cylinder plus ``GUARD_MARGIN_FRACTION`` of the safe
distance — so that the spline's corner-cutting between slots cannot trip it,
while a plan that would really hit something is stopped.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from uavdc.mission import Mission

__all__ = ["GUARD_MARGIN_FRACTION", "HEIGHT_TOLERANCE_M", "SetpointGuard"]

GUARD_MARGIN_FRACTION = 0.5
# Take-off and landing legs may go below h_min, but only this close to their pad.
PAD_RADIUS_M = 5.0
# Heights within this of a limit pass: a plan at h_min is solved to ~1e-4 m and its spline rounds
# to either side; refusing 9.9999 m for h_min = 10 m held the vehicle mid-collection.
HEIGHT_TOLERANCE_M = 0.2
# Velocity and acceleration beyond these multiples of the limits are rejected as absurd.
LIMIT_FACTOR = 1.5


@dataclass(frozen=True, slots=True)
class SetpointGuard:
    """Checks mission-frame setpoints (x north, y east, h up) against the mission's safe set."""

    h_min_m: float
    h_max_m: float
    x_m: tuple[float, float]
    y_m: tuple[float, float]
    obstacles: np.ndarray  # (M, 4): cx, cy, hard radius, hard top
    v_max_mps: float
    a_max_mps2: float
    pads: np.ndarray  # (P, 2) take-off / landing pads (x, y)

    @classmethod
    def from_mission(cls, m: Mission) -> SetpointGuard:
        box = m.box()
        margin = GUARD_MARGIN_FRACTION * m.vehicle.safe_distance_m
        obs = np.array(
            [[o.center[0], o.center[1], o.radius_m + margin, o.height_m + margin] for o in m.obstacles], dtype=float
        ).reshape(-1, 4)
        return cls(
            h_min_m=m.vehicle.h_min_m,
            h_max_m=m.vehicle.h_max_m,
            x_m=box.x_m,
            y_m=box.y_m,
            obstacles=obs,
            v_max_mps=m.vehicle.v_max_mps,
            a_max_mps2=m.vehicle.a_max_mps2,
            pads=np.array([m.start[:2], m.goal[:2]], dtype=float),
        )

    def hold_point(self, p: tuple[float, float, float], *, near_ground_ok: bool = False) -> tuple[float, float, float]:
        """Where a guard stop at ``p`` holds: ``p`` with its height brought into [h_min, h_max].

        A hold is the state every later plan starts from; held outside the band (which the height
        tolerance lets a command reach), each of those plans is infeasible and the vehicle stays
        there. Take-off and landing legs (``near_ground_ok``) keep their height.
        """
        x, y, h = p
        if near_ground_ok or not math.isfinite(h):
            return p
        return (x, y, min(max(h, self.h_min_m), self.h_max_m))

    def violation(
        self,
        p: tuple[float, float, float],
        v: tuple[float, float, float] = (0.0, 0.0, 0.0),
        a: tuple[float, float, float] = (0.0, 0.0, 0.0),
        *,
        near_ground_ok: bool = False,
    ) -> str | None:
        """Why this setpoint may not be sent, or None when it is safe.

        ``near_ground_ok`` admits heights in [0, h_min) above a take-off/landing pad
        (take-off and landing legs); elsewhere the height limits hold.
        """
        vals = (*p, *v, *a)
        if not all(math.isfinite(c) for c in vals):
            return "non-finite setpoint"
        x, y, h = p
        if not (self.x_m[0] <= x <= self.x_m[1] and self.y_m[0] <= y <= self.y_m[1]):
            return f"outside the mission box at ({x:.1f}, {y:.1f})"
        if h > self.h_max_m + HEIGHT_TOLERANCE_M:
            return f"height {h:.1f} m above h_max {self.h_max_m:g} m"
        if h < self.h_min_m - HEIGHT_TOLERANCE_M:
            on_pad = near_ground_ok and h >= -0.5 and bool(
                np.any(np.hypot(self.pads[:, 0] - x, self.pads[:, 1] - y) <= PAD_RADIUS_M)
            )
            if not on_pad:
                return f"height {h:.1f} m below h_min {self.h_min_m:g} m"
        if math.hypot(*v) > LIMIT_FACTOR * self.v_max_mps:
            return "velocity beyond the vehicle's limit"
        if math.hypot(*a) > LIMIT_FACTOR * self.a_max_mps2:
            return "acceleration beyond the vehicle's limit"
        if self.obstacles.shape[0]:
            o = self.obstacles
            inside = (np.hypot(o[:, 0] - x, o[:, 1] - y) < o[:, 2]) & (h < o[:, 3])
            if np.any(inside):
                i = int(np.argmax(inside))
                return f"inside obstacle #{i} at ({x:.1f}, {y:.1f}, {h:.1f})"
        return None

    def path_violation(self, frm: tuple[float, float, float], to: tuple[float, float, float]) -> str | None:
        """Why the straight flight from the vehicle at ``frm`` to the setpoint ``to`` is unsafe, or None.

        A vehicle far behind its setpoint (lost link, a slow autopilot, a setpoint that jumped)
        flies roughly straight at it; the point check alone lets that chord cut through an
        obstacle's hard zone. Checked against the same hard cylinders as :meth:`violation`
        (conservatively: the chord counts as low if either end is below the top).
        """
        if not self.obstacles.shape[0]:
            return None
        vals = (*frm, *to)
        if not all(math.isfinite(c) for c in vals):
            return None  # the point check already refuses non-finite setpoints; no position, no chord
        o = self.obstacles
        ax, ay, ah = frm
        bx, by, bh = to
        dx, dy = bx - ax, by - ay
        seg2 = dx * dx + dy * dy
        t = np.clip(((o[:, 0] - ax) * dx + (o[:, 1] - ay) * dy) / seg2, 0.0, 1.0) if seg2 > 0 else np.zeros(len(o))
        dist = np.hypot(ax + t * dx - o[:, 0], ay + t * dy - o[:, 1])
        hit = (dist < o[:, 2]) & (min(ah, bh) < o[:, 3])
        if np.any(hit):
            i = int(np.argmax(hit))
            return f"the way from ({ax:.1f}, {ay:.1f}) to the setpoint ({bx:.1f}, {by:.1f}) crosses obstacle #{i}"
        return None
