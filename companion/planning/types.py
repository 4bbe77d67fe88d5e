"""Data passed between the planner's stages (shared vocabulary of companion.planning).

All positions are mission-frame (x north, y east, h up) metres; times are seconds
of vehicle time. Arrays are numpy float64; the dataclasses are frozen, so treat
the arrays as read-only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from companion.planning.reasons import InfeasibleReason, texts

__all__ = [
    "Corridor",
    "InitialPath",
    "JammerEstimate",
    "PlanResult",
    "SensorOutcome",
    "SolveStats",
    "SolveStatus",
    "Trajectory",
    "Unservable",
    "VehicleState",
]

FloatArray = NDArray[np.float64]
# How a plan's solve ended: converged / max_iters (feasible plans), infeasible, failed (no SCA run), trivial,
# budget (a replan's time budget ran out: its best verified iterate, or, infeasible, none verified).
SolveStatus = Literal["converged", "max_iters", "infeasible", "failed", "trivial", "budget"]


@dataclass(frozen=True, slots=True)
class VehicleState:
    """Kinematic state at time ``t_s``: position, velocity, acceleration (3,) each."""

    t_s: float
    p: FloatArray
    v: FloatArray
    a: FloatArray

    @classmethod
    def at_rest(cls, p: FloatArray | list[float] | tuple[float, ...], t_s: float = 0.0) -> VehicleState:
        return cls(t_s=t_s, p=np.asarray(p, dtype=float), v=np.zeros(3), a=np.zeros(3))


@dataclass(frozen=True, slots=True)
class JammerEstimate:
    """A jammer as the planner sees it: horizontal position and velocity, covariance.

    ``cov`` is the 4x4 covariance of (x, y, vx, vy); ``radius_m`` is how far the
    jammer may plausibly be from ``position`` (e.g. 3-sigma), which corridors
    are cut against so that a poor estimate makes the plan cautious.
    """

    index: int
    position: FloatArray  # (2,) x, y
    velocity: FloatArray = field(default_factory=lambda: np.zeros(2))  # (2,)
    height_m: float = 0.0
    cov: FloatArray = field(default_factory=lambda: np.zeros((4, 4)))
    radius_m: float = 0.0

    def xyh(self, dt_s: float = 0.0) -> FloatArray:
        """Predicted (x, y, h) after ``dt_s`` seconds at constant velocity."""
        xy = self.position + self.velocity * dt_s
        return np.array([xy[0], xy[1], self.height_m])


@dataclass(frozen=True, slots=True)
class Corridor:
    """Communication flight corridor of one SN (Algorithm 1): {p : A p <= b} at ``height_m``.

    ``polygon`` lists its vertices counter-clockwise as (V, 2) x, y; the disc of
    the jamming-free range is approximated by an *inscribed* polygon so that the
    polygon never exceeds the true region.
    """

    sensor_index: int
    sensor_id: str
    height_m: float
    A: FloatArray  # (m, 2)
    b: FloatArray  # (m,)
    polygon: FloatArray  # (V, 2)

    def contains(self, xy: FloatArray, tol_m: float = 1e-9) -> NDArray[np.bool_]:
        """Which of the points xy (N, 2) or (2,) lie inside the corridor."""
        pts = np.atleast_2d(np.asarray(xy, dtype=float))
        return np.all(pts @ self.A.T <= self.b + tol_m, axis=1)


@dataclass(frozen=True, slots=True)
class Unservable:
    """An SN that cannot be served now (Algorithm 1 found no p_{j*,k}); a normal outcome."""

    sensor_index: int
    sensor_id: str
    reason: str


@dataclass(frozen=True, slots=True)
class InitialPath:
    """Initial discrete path (Algorithms 2 and 3) at slot ``slot_s`` starting at ``t0_s``.

    ``positions`` has N + 1 rows (slot 0 = the current position). ``dwell`` is a
    (K, N + 1) boolean mask: slots planned inside SN k's corridor for collecting.
    ``order`` is the visit order of the sensors that are served (indices).
    """

    t0_s: float
    slot_s: float
    positions: FloatArray  # (N+1, 3)
    dwell: NDArray[np.bool_]  # (K, N+1)
    order: tuple[int, ...]
    corridors: tuple[Corridor | Unservable, ...]

    @property
    def n_slots(self) -> int:
        return int(self.positions.shape[0] - 1)


@dataclass(frozen=True, slots=True)
class Trajectory:
    """A planned trajectory on the slot grid: t (N+1,), p/v/a (N+1, 3), jerk (N, 3)."""

    t_s: FloatArray
    p: FloatArray
    v: FloatArray
    a: FloatArray
    j: FloatArray

    @property
    def slot_s(self) -> float:
        return float(self.t_s[1] - self.t_s[0]) if self.t_s.shape[0] > 1 else 0.0

    @property
    def n_slots(self) -> int:
        return int(self.j.shape[0])


@dataclass(frozen=True, slots=True)
class SolveStats:
    """How a plan was solved. ``gap``: the relative change of the SCA objective in the last iteration
    of the run that made the plan (<= ``sca_tol`` when it converged; the remaining gap when it
    stopped at ``max_iters``; NaN when no SCA ran)."""

    ms: float
    iterations: int
    status: SolveStatus
    objective: float
    initializer: str
    gap: float = math.nan


@dataclass(frozen=True, slots=True)
class SensorOutcome:
    """Per-SN result of the exact check (bits by the exact rate (11), counted where >= r_th)."""

    sensor_index: int
    sensor_id: str
    servable: bool
    reason: str | None
    bits_required: int
    bits_collected: float


@dataclass(frozen=True, slots=True)
class PlanResult:
    """A plan and its exact check; ``feasible`` only if the exact check passed.

    ``verified_until_s`` is the vehicle time up to which the exact check verified
    the flight of ``trajectory``: from its start state, |v| <= v_max, |a| <= a_max,
    the heights and the obstacle test (44), at the slots and along the B-spline
    the setpoints follow (built from the whole trajectory, as the runtime builds
    it). A plan of the whole horizon is verified to its end. A receding-horizon
    plan optimises a bounded head and keeps the rest as a guide (the previous
    plan's tail, or the initial path of Algorithms 2-3); only the head is verified
    for flight, and nothing must be flown past ``verified_until_s``. The data of
    every SN (by the exact rate (11), head and guide together) and the end at the
    goal at rest are checked on the whole trajectory. ``feasible`` means: the data
    and the end hold, and the verified part covers the whole optimised head.
    For an infeasible result it says how far the flight checks held (its start
    time when nothing was verified).
    """

    trajectory: Trajectory
    feasible: bool
    why: tuple[InfeasibleReason, ...]  # why not feasible (empty when feasible)
    sensors: tuple[SensorOutcome, ...]
    corridors: tuple[Corridor | Unservable, ...]
    min_clearance_m: float
    stats: SolveStats
    verified_until_s: float
    notes: tuple[str, ...] = ()  # informational (e.g. active slacks, jammers treated as absent)

    @property
    def reasons(self) -> tuple[str, ...]:
        """``why`` in words: the lines events, ``planner.jsonl`` and the plan file carry."""
        return texts(self.why)
