"""Setpoint sources: what the setpoint stream evaluates at the runtime clock's time (mission frame).

A source is an immutable value with ``at(t_s) -> (p, v, a)``: swapping the streamer's
source is one attribute assignment, and a source can be evaluated from any thread.

* :class:`SplineSource` — a planned trajectory's B-spline; :class:`HoldSource` — a point;
* :class:`HandoverSource` — one source until a switch time, then the next;
* :class:`BlendSource` — a *reference* (a verified trajectory) plus a :class:`QuinticOffset`
  that starts equal to the difference between the command being replaced and the reference
  (position, velocity, acceleration) and vanishes after ``duration_s``: the handover is C²;
* :class:`StopSource` — a trajectory slowed to rest along its own path (a time warp), so a
  plan is never flown past the end of what the exact check verified.

**The blend** (a new plan that does not start exactly in the commanded state: adopted after
its start, or re-anchored on the measured state). With e0, e1, e2 the offsets of position,
velocity and acceleration at the switch and s = τ/T, per axis::

    e(τ) = e0·h0(s) + e1·T·h1(s) + e2·T²·h2(s)
    h0 = 1 − 10s³ + 15s⁴ − 6s⁵,  h1 = s(1 − s)³(1 + 3s),  h2 = s²(1 − s)³/2

matches (e0, e1, e2) at s = 0 and is zero with its first two derivatives at s = 1. On [0, T]
(the maxima of |h''| and |h'''| over [0, 1])::

    ‖e''‖  ≤ (10/√3)‖e0‖/T² + 3.941‖e1‖/T + ‖e2‖
    ‖e'''‖ ≤ 60‖e0‖/T³ + 36‖e1‖/T² + 9‖e2‖/T
    ‖e‖    ≤ ‖e0‖ + 0.198‖e1‖T + 0.0173‖e2‖T²

:func:`blend_duration_s` takes the shortest T for which the extra acceleration stays within
``accel_fraction``·a_max and the extra jerk within ``jerk_fraction`` of the jerk limit, and refuses
a blend that would carry the command more than ``excursion_m`` beyond ‖e0‖ off the plans. The
jerk limit is a_max/δ: in the jerk-input model, eq. (14) a[n+1] = a[n] + j[n]·δ (stacked as
(15)-(18); docs/paper-corrections.md, (18)), a_max/δ is the jerk that takes the acceleration
from rest to a_max in one slot (the SCA scales its jerk term by the same quantity). Since the
reference is verified within a_max, the blended command stays within (1 + accel_fraction)·a_max,
below the setpoint guard's 1.5·a_max, and its jerk is the reference's own plus at most
jerk_fraction·a_max/δ. An acceleration offset ‖e2‖ ≥ accel_fraction·a_max cannot be blended
within that margin at any T: no blend. A pure position offset (e1 = e2 = 0, a re-anchor) shrinks
monotonically along its own direction (h0 falls from 1 to 0): the command never overshoots.

**The verified stop.** A trajectory that does not end at rest inside its verified part is
flown as itself until ``start_s`` and then along its own path with the plan time σ(t)
slowed by σ'(t) = 1 − S(u), S(u) = 3u² − 2u³, u = (t − start_s)/T_b: σ' goes from 1 to 0
with σ'' = 0 at both ends (C² in position), and the stop uses T_b/2 of plan time, all of it
on the verified path. Its acceleration a = p''(σ)σ'² + p'(σ)σ'' stays within
(1 + accel_fraction)·a_max when T_b = V/(k·a_max), k the largest value with
(1 − S)² + 6k·u(1 − u) ≤ 1 + accel_fraction for all u (:func:`stop_duration_s`).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Protocol

__all__ = [
    "BlendLimits",
    "BlendSource",
    "HandoverSource",
    "HoldSource",
    "QuinticOffset",
    "SetpointSource",
    "Spline",
    "SplineSource",
    "StopSource",
    "Unblendable",
    "Vec3",
    "active_offset",
    "blend_duration_s",
    "height_range_m",
    "offsets_between",
    "reference_at",
    "stop_duration_s",
]

Vec3 = tuple[float, float, float]
_ZERO: Vec3 = (0.0, 0.0, 0.0)

# Maxima over s in [0, 1] of |h0''|, |h1''|, |h2''| and of |h0'''|, |h1'''|, |h2'''| (module docstring).
_ACC_GAIN = (10.0 / math.sqrt(3.0), 3.941, 1.0)
_JERK_GAIN = (60.0, 36.0, 9.0)
# Maxima of |h0|, |h1|, |h2|: how far the offset may wander from the reference.
_POS_GAIN = (1.0, 16.0 / 81.0, 0.01728)
# Offsets below these are floating-point noise of two splines meeting in one state: no blend.
BLEND_NEGLIGIBLE = (1e-6, 1e-6, 1e-6)  # m, m/s, m/s²
_BLEND_MAX_S = 1e4  # the search range of the blend duration (a longer one is no blend at all)


class Spline(Protocol):
    def evaluate(self, t_s: float) -> tuple[Vec3, Vec3, Vec3]: ...


class SetpointSource(Protocol):
    @property
    def near_ground_ok(self) -> bool: ...

    def at(self, t_s: float) -> tuple[Vec3, Vec3, Vec3]: ...


@dataclass(frozen=True, slots=True)
class SplineSource:
    """A planned trajectory (mission frame); ``plan_id`` ties setpoints to the planner log."""

    spline: Spline
    plan_id: int = 0
    near_ground_ok: bool = False

    def at(self, t_s: float) -> tuple[Vec3, Vec3, Vec3]:
        return self.spline.evaluate(t_s)


@dataclass(frozen=True, slots=True)
class HandoverSource:
    """The current source until ``switch_t_s``, then the next one.

    A replan is planned from the commanded state a lead ahead (``switch_t_s``) and may
    arrive before that time; switching at once would send the new plan's start state
    early, a jump of up to v·lead. Handing over at the plan's start is seamless: the new
    plan starts exactly from the state the current one commands then.
    """

    current: SetpointSource
    next: SetpointSource
    switch_t_s: float

    @classmethod
    def between(cls, current: SetpointSource | None, nxt: SetpointSource, switch_t_s: float,
                now_s: float) -> SetpointSource:  # fmt: skip
        """``nxt`` from ``switch_t_s`` on; ``current`` until then (handovers already due are collapsed)."""
        while isinstance(current, HandoverSource) and now_s >= current.switch_t_s:
            current = current.next
        if current is None or now_s >= switch_t_s:
            return nxt
        return cls(current, nxt, switch_t_s)

    @property
    def near_ground_ok(self) -> bool:
        return self.current.near_ground_ok and self.next.near_ground_ok

    def at(self, t_s: float) -> tuple[Vec3, Vec3, Vec3]:
        return self.current.at(t_s) if t_s < self.switch_t_s else self.next.at(t_s)


@dataclass(frozen=True, slots=True)
class HoldSource:
    """Hold a point with zero velocity and acceleration."""

    p: Vec3
    near_ground_ok: bool = False

    def at(self, t_s: float) -> tuple[Vec3, Vec3, Vec3]:
        return self.p, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)


@dataclass(frozen=True, slots=True)
class BlendLimits:
    """How much a blend or a verified stop may add to the verified reference's motion."""

    a_max_mps2: float
    jerk_mps3: float  # the jerk limit a_max/δ of the jerk model (module docstring)
    excursion_m: float  # how far a blend may carry the command beyond the straight way from the old command
    accel_fraction: float = 0.25  # extra acceleration <= this x a_max (command <= 1.25 a_max < the guard's 1.5)
    jerk_fraction: float = 0.5  # extra jerk <= this x the jerk limit

    @classmethod
    def of(cls, a_max_mps2: float, slot_s: float, safe_distance_m: float) -> BlendLimits:
        """The limits for a vehicle's a_max and safe distance and the planner's slot δ: a blend strays at most a
        quarter of the safe distance (at least 1 m) off the way between the old command and the new plan, well
        inside the guard's floor of half the safe distance."""
        return cls(a_max_mps2=a_max_mps2, jerk_mps3=a_max_mps2 / slot_s, excursion_m=max(1.0, 0.25 * safe_distance_m))


@dataclass(frozen=True, slots=True)
class Unblendable:
    """Why no blend within the limits exists (for the event that says the plan was discarded)."""

    reason: str


def _norm(v: Vec3) -> float:
    return math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])


def _shortest(bound: tuple[float, float, float], powers: tuple[int, int, int], sizes: tuple[float, float, float],
              limit: float) -> float | None:  # fmt: skip
    """The smallest T with Σ bound_k·sizes_k / T^powers_k <= limit (decreasing in T), by bisection; None beyond
    _BLEND_MAX_S (or when the T-independent terms alone exceed the limit)."""

    def total(t: float) -> float:
        return sum(b * x / t**k for b, x, k in zip(bound, sizes, powers, strict=True))

    if total(_BLEND_MAX_S) > limit:
        return None
    lo, hi = 1e-6, _BLEND_MAX_S
    if total(lo) <= limit:
        return lo
    for _ in range(80):  # log-space bisection: ~1e-9 relative after 80 halvings of 22 decades
        mid = math.sqrt(lo * hi)
        if total(mid) <= limit:
            hi = mid
        else:
            lo = mid
    return hi


def blend_duration_s(e0: Vec3, e1: Vec3, e2: Vec3, limits: BlendLimits) -> float | Unblendable:
    """The shortest T of a quintic blend of offsets (e0, e1, e2) within ``limits`` (module docstring).

    0.0 when the offsets are negligible (nothing to blend). Unblendable when no T keeps the extra
    acceleration within the margin (an acceleration offset of ``accel_fraction``·a_max or more),
    or when the shortest T that does carries the command more than ``excursion_m`` beyond ‖e0‖
    (a velocity offset that large takes long to absorb and would fly the command off the plans).
    """
    sizes = (_norm(e0), _norm(e1), _norm(e2))
    if all(x <= eps for x, eps in zip(sizes, BLEND_NEGLIGIBLE, strict=True)):
        return 0.0
    t_acc = _shortest(_ACC_GAIN, (2, 1, 0), sizes, limits.accel_fraction * limits.a_max_mps2)
    t_jerk = _shortest(_JERK_GAIN, (3, 2, 1), sizes, limits.jerk_fraction * limits.jerk_mps3)
    if t_acc is None or t_jerk is None:
        return Unblendable(f"{sizes[2]:.1f} m/s^2 off the commanded acceleration")
    duration = max(t_acc, t_jerk)
    stray = _POS_GAIN[1] * sizes[1] * duration + _POS_GAIN[2] * sizes[2] * duration**2
    if stray > limits.excursion_m:
        return Unblendable(f"{sizes[1]:.1f} m/s off the commanded velocity (a blend would stray {stray:.1f} m)")
    return duration


@dataclass(frozen=True, slots=True)
class QuinticOffset:
    """e(t) of the module docstring from ``t0_s`` on: (e0, e1, e2) at t0, zero from t0 + duration_s."""

    t0_s: float
    duration_s: float
    e0: Vec3
    e1: Vec3
    e2: Vec3

    @property
    def end_s(self) -> float:
        return self.t0_s + self.duration_s

    def at(self, t_s: float) -> tuple[Vec3, Vec3, Vec3]:
        """(e, e', e''); before t0 the offset at t0 (a tick that raced the switch), zero after the end."""
        big_t = self.duration_s
        if t_s >= self.end_s or big_t <= 0.0:
            return _ZERO, _ZERO, _ZERO
        s = max(0.0, (t_s - self.t0_s) / big_t)
        s2, s3 = s * s, s * s * s
        s4, s5 = s3 * s, s3 * s2
        h0 = 1.0 - 10.0 * s3 + 15.0 * s4 - 6.0 * s5
        h1 = s - 6.0 * s3 + 8.0 * s4 - 3.0 * s5
        h2 = 0.5 * (s2 - 3.0 * s3 + 3.0 * s4 - s5)
        d0 = (-30.0 * s2 + 60.0 * s3 - 30.0 * s4) / big_t
        d1 = 1.0 - 18.0 * s2 + 32.0 * s3 - 15.0 * s4
        d2 = 0.5 * (2.0 * s - 9.0 * s2 + 12.0 * s3 - 5.0 * s4) * big_t
        dd0 = (-60.0 * s + 180.0 * s2 - 120.0 * s3) / (big_t * big_t)
        dd1 = (-36.0 * s + 96.0 * s2 - 60.0 * s3) / big_t
        dd2 = 1.0 - 9.0 * s + 18.0 * s2 - 10.0 * s3
        t1, t2 = big_t, big_t * big_t
        e0, e1, e2 = self.e0, self.e1, self.e2
        p = tuple(e0[k] * h0 + e1[k] * t1 * h1 + e2[k] * t2 * h2 for k in range(3))
        v = tuple(e0[k] * d0 + e1[k] * d1 + e2[k] * d2 for k in range(3))
        a = tuple(e0[k] * dd0 + e1[k] * dd1 + e2[k] * dd2 for k in range(3))
        return (p[0], p[1], p[2]), (v[0], v[1], v[2]), (a[0], a[1], a[2])

    def max_offset_m(self) -> float:
        """A bound on ‖e‖ over the blend: how far the command may be from the reference."""
        sizes = (_norm(self.e0), _norm(self.e1), _norm(self.e2))
        return _POS_GAIN[0] * sizes[0] + _POS_GAIN[1] * sizes[1] * self.duration_s \
            + _POS_GAIN[2] * sizes[2] * self.duration_s**2

    def max_accel_mps2(self) -> float:
        """A bound on ‖e''‖ over the blend (module docstring)."""
        sizes = (_norm(self.e0), _norm(self.e1), _norm(self.e2))
        return sum(g * x / self.duration_s**k for g, x, k in zip(_ACC_GAIN, sizes, (2, 1, 0), strict=True))

    def max_jerk_mps3(self) -> float:
        """A bound on ‖e'''‖ over the blend (module docstring)."""
        sizes = (_norm(self.e0), _norm(self.e1), _norm(self.e2))
        return sum(g * x / self.duration_s**k for g, x, k in zip(_JERK_GAIN, sizes, (3, 2, 1), strict=True))


@dataclass(frozen=True, slots=True)
class BlendSource:
    """``reference`` (a verified trajectory) plus a decaying ``offset``: the command handed over C²."""

    reference: SetpointSource
    offset: QuinticOffset

    @classmethod
    def between(cls, old: SetpointSource, reference: SetpointSource, switch_t_s: float,
                duration_s: float) -> BlendSource:  # fmt: skip
        """``reference`` plus the offset that makes it start in ``old``'s state at ``switch_t_s``."""
        return cls(reference, QuinticOffset(switch_t_s, duration_s, *offsets_between(old, reference, switch_t_s)))

    @property
    def near_ground_ok(self) -> bool:
        return self.reference.near_ground_ok

    def at(self, t_s: float) -> tuple[Vec3, Vec3, Vec3]:
        p, v, a = self.reference.at(t_s)
        if t_s >= self.offset.end_s:
            return p, v, a
        ep, ev, ea = self.offset.at(t_s)
        return _add(p, ep), _add(v, ev), _add(a, ea)


def height_range_m(source: SetpointSource, t0_s: float, t1_s: float, step_s: float = 0.05) -> tuple[float, float]:
    """The lowest and highest height ``source`` commands over [t0, t1], sampled every ``step_s`` (both ends
    included): a blend is verified against the height band this way, since its offset, unlike either plan, is
    not bounded by h_min and h_max."""
    n = max(2, math.ceil((t1_s - t0_s) / step_s) + 1)
    hs = [source.at(t0_s + (t1_s - t0_s) * i / (n - 1))[0][2] for i in range(n)]
    return min(hs), max(hs)


def offsets_between(old: SetpointSource, new: SetpointSource, t_s: float) -> tuple[Vec3, Vec3, Vec3]:
    """(e0, e1, e2) = old − new in position, velocity and acceleration at ``t_s``."""
    po, vo, ao = old.at(t_s)
    pn, vn, an = new.at(t_s)
    return _sub(po, pn), _sub(vo, vn), _sub(ao, an)


@functools.cache
def _stop_gain(accel_fraction: float) -> float:
    """k of the module docstring: the largest k with (1 − S(u))² + 6k·u(1 − u) <= 1 + accel_fraction."""
    n = 4000
    best = math.inf
    for i in range(1, n):
        u = i / n
        s = 3.0 * u * u - 2.0 * u**3
        best = min(best, (1.0 + accel_fraction - (1.0 - s) ** 2) / (6.0 * u * (1.0 - u)))
    return best * 0.999  # the grid's minimum is a hair above the true one


def stop_duration_s(speed_mps: float, limits: BlendLimits, *, min_s: float = 1.0) -> float:
    """T_b of a verified stop from at most ``speed_mps`` (module docstring): its acceleration stays within
    (1 + accel_fraction)·a_max; at least ``min_s``."""
    return max(min_s, speed_mps / (_stop_gain(limits.accel_fraction) * limits.a_max_mps2))


@dataclass(frozen=True, slots=True)
class StopSource:
    """``path`` until ``start_s``, then slowed to rest along its own path over ``duration_s`` (time warp).

    The path is evaluated only up to :attr:`path_end_s` = start_s + duration_s/2; afterwards
    the source holds the path's point there at rest.
    """

    path: SetpointSource
    start_s: float
    duration_s: float

    @property
    def path_end_s(self) -> float:
        return self.start_s + 0.5 * self.duration_s

    @property
    def end_s(self) -> float:
        return self.start_s + self.duration_s

    @property
    def near_ground_ok(self) -> bool:
        return self.path.near_ground_ok

    def at(self, t_s: float) -> tuple[Vec3, Vec3, Vec3]:
        if t_s <= self.start_s:
            return self.path.at(t_s)
        big_t = self.duration_s
        u = min(1.0, (t_s - self.start_s) / big_t)
        sigma = self.start_s + big_t * (u - u**3 + 0.5 * u**4)  # ∫ (1 − S) dt
        rate = 1.0 - 3.0 * u * u + 2.0 * u**3  # σ'
        rate_dot = -6.0 * u * (1.0 - u) / big_t  # σ''
        p, v, a = self.path.at(sigma)
        vel = (v[0] * rate, v[1] * rate, v[2] * rate)
        r2 = rate * rate
        acc = (a[0] * r2 + v[0] * rate_dot, a[1] * r2 + v[1] * rate_dot, a[2] * r2 + v[2] * rate_dot)
        return p, vel, acc


def reference_at(source: SetpointSource, t_s: float) -> SetpointSource:
    """The verified part of ``source`` that is flown at ``t_s``: handovers resolved, blends' offsets removed."""
    while True:
        if isinstance(source, HandoverSource):
            source = source.current if t_s < source.switch_t_s else source.next
        elif isinstance(source, BlendSource):
            source = source.reference
        else:
            return source


def active_offset(source: SetpointSource, t_s: float) -> QuinticOffset | None:
    """The blend offset ``source`` adds at ``t_s``, if one is still running then."""
    while True:
        if isinstance(source, HandoverSource):
            source = source.current if t_s < source.switch_t_s else source.next
        elif isinstance(source, BlendSource):
            return source.offset if t_s < source.offset.end_s else None
        else:
            return None


def _sub(a: Vec3, b: Vec3) -> Vec3:
    return a[0] - b[0], a[1] - b[1], a[2] - b[2]


def _add(a: Vec3, b: Vec3) -> Vec3:
    return a[0] + b[0], a[1] + b[1], a[2] + b[2]
