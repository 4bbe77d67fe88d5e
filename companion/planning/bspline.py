"""Uniform cubic B-spline of the setpoint stream (paper eqs. 64-67).

Segment m (time t in [t0 + m δ, t0 + (m+1) δ), s = (t - t0)/δ - m) uses the control
points q_m = [Q_m, Q_{m+1}, Q_{m+2}, Q_{m+3}]::

    p(s) = [1 s s² s³] · M4 · q_m                                           (64)-(66)

    M4 = 1/6 · [[ 1,  4,  1, 0],
                [-3,  0,  3, 0],
                [ 3, -6,  3, 0],
                [-1,  3, -3, 1]]                                             (67)

The printed (67) has two typos: its first row reads (1, 4, 0, 0) and its last
(1, 3, -3, 1); neither gives a partition of unity, the matrix above does (it is
the standard uniform cubic basis of the cited reference).

At a knot: p = (Q0 + 4Q1 + Q2)/6, v = (Q2 - Q0)/(2δ), a = (Q0 - 2Q1 + Q2)/δ².

Control points. The paper takes the path points themselves as control points
(:meth:`UniformBSpline.from_points`), which smooths the path: the spline passes
near, not through, the points, and its acceleration at a knot is their second
difference. For a plan of the jerk-input model that overshoots the planned
acceleration by up to ~15 % at the jerk switches (measured on every shipped
mission: spline max |a| 5.6-5.7 m/s² for plans within a_max = 5), so the
setpoints would ask for more than a_max. But a plan of (12)-(14) — constant
jerk per slot — is itself a uniform C² cubic spline with knots at the slots, so
there are control points whose B-spline *is* the plan:
Q_{i+1} = p_i - a_i δ²/6 (and Q_0, Q_{M+1} from the end states), by the knot
formulas above. :meth:`UniformBSpline.from_states` uses them: the setpoints
then follow exactly the trajectory the exact check verified (limits at the
slots, and, acceleration being linear between knots, |a| <= a_max throughout).
:meth:`UniformBSpline.evaluate` uses per-segment polynomial coefficients in plain
Python floats (it runs at the setpoint rate); :meth:`UniformBSpline.sample` is
the vectorised form for review and tests.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "M4",
    "M4_PRINTED",
    "UniformBSpline",
    "control_points",
    "knot_state",
    "sample_positions",
    "state_controls",
]

FloatArray = NDArray[np.float64]
Vec3 = tuple[float, float, float]

M4: FloatArray = (
    np.array([[1.0, 4.0, 1.0, 0.0], [-3.0, 0.0, 3.0, 0.0], [3.0, -6.0, 3.0, 0.0], [-1.0, 3.0, -3.0, 1.0]]) / 6.0
)
# Eq. (67) as printed, kept so a test can show why it is not used.
M4_PRINTED: FloatArray = (
    np.array([[1.0, 4.0, 0.0, 0.0], [-3.0, 0.0, 3.0, 0.0], [3.0, -6.0, 3.0, 0.0], [1.0, 3.0, -3.0, 1.0]]) / 6.0
)


def knot_state(
    q0: FloatArray, q1: FloatArray, q2: FloatArray, dt_s: float
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """(p, v, a) of a uniform cubic B-spline at the knot that starts the segment of q0, q1, q2."""
    return (q0 + 4.0 * q1 + q2) / 6.0, (q2 - q0) / (2.0 * dt_s), (q0 - 2.0 * q1 + q2) / dt_s**2


def _start_controls(p: FloatArray, v: FloatArray, a: FloatArray, dt_s: float) -> FloatArray:
    """The three control points whose knot state is exactly (p, v, a)."""
    q1 = p - a * dt_s**2 / 6.0
    mid = p + a * dt_s**2 / 3.0
    return np.array([mid - v * dt_s, q1, mid + v * dt_s])


def control_points(
    points: ArrayLike,
    dt_s: float,
    start_state: tuple[ArrayLike, ArrayLike, ArrayLike] | None = None,
    *,
    end_at_rest: bool = True,
) -> FloatArray:
    """The control points :meth:`UniformBSpline.from_points` puts through a plan's points (see there)."""
    pts = np.asarray(points, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 3 or pts.shape[0] < 2:
        raise ValueError(f"need at least 2 points of shape (M, 3), got {pts.shape}")
    if start_state is None:
        head = np.vstack([2.0 * pts[0] - pts[1], pts[:2]])
    else:
        p, v, a = (np.asarray(x, dtype=float).reshape(3) for x in start_state)
        head = _start_controls(p, v, a, dt_s)
    tail = pts[2:]
    parts = [head, tail]
    if end_at_rest:
        parts.append(np.repeat(pts[-1:], 2, axis=0))
    control = np.vstack(parts)
    if control.shape[0] < 4:
        control = np.vstack([control, np.repeat(control[-1:], 4 - control.shape[0], axis=0)])
    return control


def state_controls(
    p: ArrayLike,
    v: ArrayLike,
    a: ArrayLike,
    dt_s: float,
    start_state: tuple[ArrayLike, ArrayLike, ArrayLike] | None = None,
) -> FloatArray:
    """Control points (..., M + 2, 3) whose B-spline passes through the states (..., M, 3) of a plan.

    Exact for a trajectory of the jerk-input model (12)-(14) (see the module
    docstring): Q_0 = p_0 + a_0 δ²/3 - v_0 δ, Q_{i+1} = p_i - a_i δ²/6,
    Q_{M+1} = p_{M-1} + a_{M-1} δ²/3 + v_{M-1} δ. The first three control points
    come from ``start_state`` when given (else from state 0), so the spline starts
    exactly in it. Works on a batch of trajectories (leading axes).
    """
    pp, vv, aa = (np.asarray(x, dtype=float) for x in (p, v, a))
    if pp.shape != vv.shape or pp.shape != aa.shape or pp.ndim < 2 or pp.shape[-1] != 3 or pp.shape[-2] < 2:
        raise ValueError(f"need p, v, a of one shape (..., M >= 2, 3), got {pp.shape}, {vv.shape}, {aa.shape}")
    d2 = dt_s * dt_s
    last = pp[..., -1:, :] + aa[..., -1:, :] * (d2 / 3.0) + vv[..., -1:, :] * dt_s
    q = np.concatenate([pp[..., :1, :], pp - aa * (d2 / 6.0), last], axis=-2)
    if start_state is None:
        q[..., :3, :] = np.moveaxis(_start_controls(pp[..., 0, :], vv[..., 0, :], aa[..., 0, :], dt_s), 0, -2)
    else:
        s0 = [np.asarray(x, dtype=float).reshape(3) for x in start_state]
        q[..., :3, :] = _start_controls(s0[0], s0[1], s0[2], dt_s)
    return q


def _segments(
    n_segments: int, t0_s: float, dt_s: float, ts: ArrayLike
) -> tuple[NDArray[np.int_], FloatArray, NDArray[np.bool_]]:
    """Segment index m, local parameter s in [0, 1] and "after the end" flag per time (clamped as evaluate)."""
    t = np.asarray(ts, dtype=float).reshape(-1)
    u = (t - t0_s) / dt_s
    m = np.clip(np.floor(u), 0, n_segments - 1).astype(int)
    return m, np.clip(u - m, 0.0, 1.0), u >= n_segments


def _blend(basis: FloatArray, control: FloatArray, m: NDArray[np.int_]) -> FloatArray:
    """Σ_i basis[:, i] · Q_{m+i}: (T, 4) weights of each sample's four control points -> (T, 3)."""
    out = basis[:, :1] * control[m]
    for i in range(1, 4):
        out += basis[:, i : i + 1] * control[m + i]
    return out


def sample_positions(control: FloatArray, t0_s: float, dt_s: float, ts: ArrayLike) -> FloatArray:
    """Positions (T, 3) of the spline of ``control`` at times ts: the p part of :meth:`UniformBSpline.sample`.

    For checks that need many samples of a spline they never evaluate point by point
    (no per-segment coefficients are built).
    """
    m, s, _ = _segments(control.shape[0] - 3, t0_s, dt_s, ts)
    return _blend(np.stack([np.ones_like(s), s, s * s, s**3], axis=1) @ M4, control, m)


@dataclass(frozen=True, slots=True)
class UniformBSpline:
    """A uniform cubic B-spline: control points (n, 3), first knot at ``t0_s``, knot spacing ``dt_s``.

    It has n - 3 segments and is defined on [t0_s, t_end_s]. Outside, ``evaluate``
    clamps: before t0 it returns the state at t0, after the end it holds the final
    point with zero velocity and acceleration.
    """

    control: FloatArray  # (n, 3)
    t0_s: float
    dt_s: float
    _coef: tuple[tuple[float, ...], ...]  # per segment: c0x c0y c0z c1x ... c3z (12 floats)

    @classmethod
    def from_controls(cls, control: ArrayLike, t0_s: float, dt_s: float) -> UniformBSpline:
        q = np.asarray(control, dtype=float)
        if q.ndim != 2 or q.shape[1] != 3 or q.shape[0] < 4:
            raise ValueError(f"need at least 4 control points of shape (n, 3), got {q.shape}")
        if not dt_s > 0.0:
            raise ValueError("dt_s must be > 0")
        # Coefficients of s^0..s^3 for every segment: (n-3, 4, 3) = M4 @ q_m.
        windows = np.stack([q[i : q.shape[0] - 3 + i] for i in range(4)], axis=1)
        coef = np.einsum("ij,mjk->mik", M4, windows)
        flat = tuple(tuple(seg) for seg in coef.reshape(coef.shape[0], -1).tolist())
        return cls(control=q, t0_s=float(t0_s), dt_s=float(dt_s), _coef=flat)

    @classmethod
    def from_points(
        cls,
        points: ArrayLike,
        t0_s: float,
        dt_s: float,
        start_state: tuple[ArrayLike, ArrayLike, ArrayLike] | None = None,
        *,
        end_at_rest: bool = True,
    ) -> UniformBSpline:
        """Spline through a plan's points P_0..P_{M-1} (slot times t0 + i·dt) used as control points.

        Without ``start_state`` the first control point is the reflection 2P_0 - P_1, so
        the spline starts at P_0 with the velocity (P_1 - P_0)/dt and follows the
        points one slot per knot. With ``start_state = (p, v, a)`` the first three
        control points are chosen so the spline at t0 is exactly (p, v, a) — a new
        plan continues the commanded state without a jump — followed by P_2, P_3, ...
        With ``end_at_rest`` the last point is repeated twice so the spline ends on
        it with zero velocity and acceleration (C² into the final hold).
        """
        return cls.from_controls(control_points(points, dt_s, start_state, end_at_rest=end_at_rest), t0_s, dt_s)

    @classmethod
    def from_states(
        cls,
        p: ArrayLike,
        v: ArrayLike,
        a: ArrayLike,
        t0_s: float,
        dt_s: float,
        start_state: tuple[ArrayLike, ArrayLike, ArrayLike] | None = None,
    ) -> UniformBSpline:
        """The spline through a plan's states (M, 3) at t0 + i·dt: the plan itself (see :func:`state_controls`).

        It ends with the plan's last state; a plan that does not end at rest (plans
        end at rest; a baseline's may stop only nearly) is brought to rest on its last
        point by three more segments.
        """
        q = state_controls(p, v, a, dt_s, start_state)
        end_v, end_a = np.asarray(v, dtype=float)[-1], np.asarray(a, dtype=float)[-1]
        if float(np.max(np.abs(end_v))) > 1e-9 or float(np.max(np.abs(end_a))) > 1e-9:
            q = np.vstack([q, np.repeat(np.asarray(p, dtype=float)[-1:], 3, axis=0)])
        return cls.from_controls(q, t0_s, dt_s)

    @property
    def n_segments(self) -> int:
        return len(self._coef)

    @property
    def t_end_s(self) -> float:
        return self.t0_s + self.n_segments * self.dt_s

    def evaluate(self, t_s: float) -> tuple[Vec3, Vec3, Vec3]:
        """(p, v, a) at time t as plain float tuples (eq. 64 in Horner form; clamped outside)."""
        dt = self.dt_s
        u = (t_s - self.t0_s) / dt
        n = len(self._coef)
        hold = False
        if u <= 0.0:
            m, s = 0, 0.0
        elif u >= n:
            m, s, hold = n - 1, 1.0, True
        else:
            m = int(u)
            s = u - m
        c = self._coef[m]
        px = c[0] + s * (c[3] + s * (c[6] + s * c[9]))
        py = c[1] + s * (c[4] + s * (c[7] + s * c[10]))
        pz = c[2] + s * (c[5] + s * (c[8] + s * c[11]))
        if hold:
            return (px, py, pz), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
        inv = 1.0 / dt
        vx = (c[3] + s * (2.0 * c[6] + 3.0 * s * c[9])) * inv
        vy = (c[4] + s * (2.0 * c[7] + 3.0 * s * c[10])) * inv
        vz = (c[5] + s * (2.0 * c[8] + 3.0 * s * c[11])) * inv
        inv2 = inv * inv
        ax = (2.0 * c[6] + 6.0 * s * c[9]) * inv2
        ay = (2.0 * c[7] + 6.0 * s * c[10]) * inv2
        az = (2.0 * c[8] + 6.0 * s * c[11]) * inv2
        return (px, py, pz), (vx, vy, vz), (ax, ay, az)

    def sample(self, ts: ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Vectorised matrix form (64)-(67): p, v, a (T, 3) at times ts (same clamping as evaluate)."""
        m, s, hold = _segments(self.n_segments, self.t0_s, self.dt_s, ts)
        q = self.control
        basis_p = np.stack([np.ones_like(s), s, s * s, s**3], axis=1) @ M4  # (T, 4)
        basis_v = np.stack([np.zeros_like(s), np.ones_like(s), 2.0 * s, 3.0 * s * s], axis=1) @ M4 / self.dt_s
        basis_a = np.stack([np.zeros_like(s), np.zeros_like(s), 2.0 * np.ones_like(s), 6.0 * s], axis=1) @ M4
        basis_a = basis_a / self.dt_s**2
        p, v, a = _blend(basis_p, q, m), _blend(basis_v, q, m), _blend(basis_a, q, m)
        v[hold] = 0.0
        a[hold] = 0.0
        return p, v, a
