"""The bounded receding horizon: a head that the SCA optimises, and a guide beyond it that it does not.

No replan optimises more than ``horizon_cap`` slots. A plan longer than that is

- a *head*: slots 0..H, the SCA subproblem P1 from the vehicle state to a pinned
  end state (:meth:`~companion.planning.sca.ScaProblem.build` with ``end``);
- a *tail*: the slots beyond H, kept as they are. For a warm replan the tail is
  the previous plan's, shifted; for a cold one (or a warm one re-routed) it is
  made from a *guide* — positions such as the initial path of Algorithms 2-3
  (:func:`guide_trajectory`).

The tail is made jerk-consistent: a uniform cubic B-spline with the guide
points as control points is a trajectory of the jerk-input model (12)-(14)
(its knot states: p = (G_{n-1} + 4 G_n + G_{n+1})/6, v = (G_{n+1} - G_{n-1})/2δ,
a = (G_{n-1} - 2 G_n + G_{n+1})/δ²; the jerk is constant between knots), and
the setpoints' B-spline through those states is that same spline
(:func:`~companion.planning.bspline.state_controls` gives back G). So a head
pinned to a tail state joins it without a kink, and the spline the runtime
flies is exactly the plan up to the head's end and beyond.

The pin (:func:`pin_slot`) is the latest slot <= H whose tail state lies inside
the SCA's polytope of |v| <= v_max, |a| <= a_max and clear of the obstacles: a
guide's bends (the obstacle correction of Algorithm 3 moves points sideways at
speed; the spline cuts the corners a little) must not end a head.

The data the head must collect is what the tail does not (by the exact rate (11));
the exact check covers the head for flight and the whole plan for the data and
the end at the goal at rest (``window`` of
:func:`~companion.planning.check.check_trajectory`). When the jammers have
moved and a warm start's tail no longer collects what is left, the tail is
given hovers where its exact rate is best (:func:`with_hovers`: control points
repeated, so the tail stays jerk-consistent and the head's pin is untouched)
instead of failing the head's data rows.

A guide from the initial path sizes its dwell slots as Algorithm 2 does, at
r_th (Q / (r_th δ) slots), where the exact rate near the SN is often several
times r_th; :func:`trim_dwell` sizes each dwell by the exact rate instead: a
pass across the corridor and a hover at its best point (the receding-horizon
counterpart of the horizon compression of
:func:`~companion.planning.pipeline.finish.compress`, without an SCA run).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from companion.planning.bspline import state_controls
from companion.planning.check import clearance_m
from companion.planning.context import PlanContext, per_slot_jammers
from companion.planning.initial_path import flight_height_m
from companion.planning.leg_profile import leg_positions
from companion.planning.obstacles import segments_clear
from companion.planning.sca import ScaConfig, polytope_limits
from companion.planning.types import InitialPath, Trajectory
from uavdc.mission import Mission

__all__ = [
    "DWELL_MARGIN",
    "PIN_SEARCH",
    "dwell_request",
    "guide_trajectory",
    "hover_height_m",
    "pin_slot",
    "trim_dwell",
    "with_hovers",
]

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

# Slots below the cap searched for a pin whose state is inside the polytope.
PIN_SEARCH = 8
# A dwell sized by the exact rate asks for this much more than the data (the SCA's data rows
# ask for 3 % more).
DWELL_MARGIN = 1.03
# Algorithm 2 is asked for no more than this many slots of dwell per SN (its points, and the cost of
# Algorithm 3's correction, grow with them); the hover is sized by the exact rate afterwards.
DWELL_REQUEST_SLOTS = 60
# Fraction of the polytope's limits a pin state may use (the head's last slots must reach it), and
# the obstacle clearance (eq. 44 margin) of the tail around it.
PIN_LIMIT_FRACTION = 0.98
PIN_CLEARANCE_M = 1.0
# A dwell's hover descends to this height above the SCA's lowest height (h_min plus its margin),
# at this fraction of the polytope's v_z, a_z (a vehicle that tracks the descent loosely can still
# stop above h_min at the SCA's a_z).
HOVER_ABOVE_MIN_M = 0.5
DESCENT_FRACTION = 0.5


def _of_controls(q: FloatArray, t0_s: float, slot_s: float) -> Trajectory:
    """The knot states of the uniform cubic B-spline of control points q (M + 2, 3): M states.

    Knot i: p = (Q_i + 4 Q_{i+1} + Q_{i+2})/6, v = (Q_{i+2} - Q_i)/2δ, a = (Q_i - 2 Q_{i+1} + Q_{i+2})/δ²
    (:mod:`~companion.planning.bspline`); the inverse of :func:`~companion.planning.bspline.state_controls`.
    """
    prev, cur, nxt = q[:-2], q[1:-1], q[2:]
    p = (prev + 4.0 * cur + nxt) / 6.0
    v = (nxt - prev) / (2.0 * slot_s)
    a = (prev - 2.0 * cur + nxt) / slot_s**2
    j = np.diff(a, axis=0) / slot_s
    t = t0_s + slot_s * np.arange(p.shape[0], dtype=float)
    return Trajectory(t_s=t, p=p, v=v, a=a, j=j)


def guide_trajectory(guide: FloatArray, t0_s: float, slot_s: float) -> Trajectory:
    """The jerk-consistent trajectory of the B-spline with the guide points as control points.

    The guide (M + 1, 3) ends at the goal; the trajectory has M + 2 states and its
    last is the goal at rest (the goal repeated as control point). Its first
    states are not the vehicle's: only its part beyond a head's pin is flown.
    """
    g = np.asarray(guide, dtype=float)
    end = g[-1:]
    first = 2.0 * g[:1] - g[1:2] if g.shape[0] > 1 else g[:1]
    return _of_controls(np.vstack([first, g, end, end]), t0_s, slot_s)


def with_hovers(
    ctx: PlanContext, traj: Trajectory, bits: FloatArray, collected: FloatArray, *, from_slot: int
) -> Trajectory:
    """``traj`` with hovers, from slot ``from_slot`` on, for every SN it collects less from than ``bits``.

    Each short SN k gets, at the slot where its exact rate (11) is best (and >= r_th),
    as many hover slots as that rate needs for the missing data with HOVER_MARGIN:
    the slot's control point repeated (Q_{n+1} = p_n - a_n δ²/6), so the states
    before the slot are unchanged and the trajectory stays a B-spline of the
    jerk-input model. An SN that no slot from ``from_slot`` on serves is left short.
    """
    from companion.planning.pipeline.horizon import HOVER_MARGIN

    r_th = ctx.channel.min_rate_bps
    slot = traj.slot_s
    q = state_controls(traj.p, traj.v, traj.a, slot)
    for k in range(bits.size):
        short = float(bits[k] - collected[k])
        n_states = q.shape[0] - 2
        if short <= 1e-6 or from_slot >= n_states:
            continue
        pts = q[from_slot + 1 : n_states + 1]  # the control point of every state from ``from_slot``
        rate = ctx.channel.rate_bps(pts, k, per_slot_jammers(ctx, pts))
        best = int(np.argmax(rate))
        if rate[best] < r_th:
            continue
        count = int(np.ceil(short * HOVER_MARGIN / (float(rate[best]) * slot)))
        at = from_slot + 1 + best
        q = np.insert(q, at, np.repeat(q[at : at + 1], count, axis=0), axis=0)
    if q.shape[0] - 2 == traj.p.shape[0]:
        return traj
    return _of_controls(q, float(traj.t_s[0]), slot)


def pin_slot(
    tail: Trajectory, cap: int, limits: tuple[float, float, float, float], mission: Mission, *, lowest: int
) -> int:
    """The head's last slot: the latest n in [cap - PIN_SEARCH, cap] (and >= ``lowest``) a head can end in.

    Its state lies inside the polytope (``limits``: (v_h, v_z, a_h, a_z) of
    :func:`~companion.planning.sca.polytope_limits`), and the tail's positions
    around it (n - 1 .. n + 2: the flown spline up to the pin depends on them)
    clear the obstacle test (44) by PIN_CLEARANCE_M — the head's end state is
    fixed, and a guide's spline can cut a corner of the polyline Algorithm 3
    bent around an obstacle. ``cap`` when none qualifies (the check then says
    how far the plan is verified).
    """
    v_h, v_z, a_h, a_z = (PIN_LIMIT_FRACTION * x for x in limits)
    lo = max(lowest, cap - PIN_SEARCH)
    near = tail.p[max(lo - 1, 0) : cap + 3]
    clear = clearance_m(near, mission) if mission.obstacles else np.full(near.shape[0], np.inf)
    for n in range(cap, lo - 1, -1):
        v, a = tail.v[n], tail.a[n]
        i = n - max(lo - 1, 0)
        if (
            np.hypot(v[0], v[1]) <= v_h
            and abs(v[2]) <= v_z
            and np.hypot(a[0], a[1]) <= a_h
            and abs(a[2]) <= a_z
            and float(np.min(clear[max(i - 1, 0) : i + 3])) >= PIN_CLEARANCE_M
        ):
            return n
    return cap


def _along(cum: FloatArray, seg: FloatArray, dist: FloatArray) -> FloatArray:
    """Points at arc lengths ``dist`` along the polyline ``seg`` (arc lengths ``cum`` of its points)."""
    return np.column_stack([np.interp(dist, cum, seg[:, c]) for c in range(3)])


def _leg(length_m: float, slot_s: float, v_max: float, a_max: float, v0: float, v1: float) -> FloatArray:
    """Distances (n,) along a straight leg of ``length_m`` at the slots of Algorithm 2's profile (57), from v0 to v1."""
    if length_m < 1e-9:
        return np.zeros(0)
    return leg_positions(np.zeros(3), np.array([length_m, 0.0, 0.0]), slot_s, v_max, a_max, v0=v0, v1=v1)[:, 0]


def hover_height_m(mission: Mission, config: ScaConfig | None) -> float:
    """The height a dwell hovers at: HOVER_ABOVE_MIN_M above the lowest height the SCA may plan.

    The rate (11) grows as the vehicle comes down towards the SN, so the hover is
    as low as the SCA's height rows allow (h_min plus ``config.height_margin_m``,
    the room a replanning vehicle keeps for its tracking error).
    """
    margin = 0.0 if config is None else max(config.height_margin_m, 0.0)
    return min(mission.vehicle.h_min_m + margin + HOVER_ABOVE_MIN_M, mission.vehicle.h_max_m)


def _hover_points(ctx: PlanContext, top: FloatArray, k: int, rate_top: float, hover_h_m: float) -> list[FloatArray]:
    """Where SN k's dwell may hover: ``top`` (the polyline's best point) and the better points near it.

    Candidates besides ``top``: over the SN at ``top``'s height, and both lowered
    to the hover height ``hover_h_m`` (:func:`hover_height_m`; never above ``top``)
    — the corridor is cut at the flight height, and the rate (11) is highest over
    the SN and lower down. A candidate counts if its rate is higher than at
    ``top`` and the straight line from ``top`` to it clears the obstacles.
    """
    mission = ctx.mission
    h_hover = min(hover_h_m, float(top[2]))
    sn = ctx.channel.sensor_pos[k]
    cands = np.array([[sn[0], sn[1], top[2]], [top[0], top[1], h_hover], [sn[0], sn[1], h_hover]])
    rates = ctx.channel.effective_rate_bps(cands, k, per_slot_jammers(ctx, cands))
    out = [np.asarray(top, dtype=float)]
    for c, r in zip(cands, rates, strict=True):
        if r > rate_top * (1.0 + 1e-6) and segments_clear(np.vstack([top, c]), mission):
            out.append(np.asarray(c, dtype=float))
    return out


@dataclass(frozen=True, slots=True)
class _Span:
    """SN k's dwell span of the initial path: the polyline, its arc lengths, the speeds in and out."""

    seg: FloatArray
    cum: FloatArray
    k: int
    bits: float
    v_in: float
    v_out: float
    slot_s: float


def _dwell_at(ctx: PlanContext, span: _Span, b: int, hover_at: FloatArray) -> tuple[FloatArray, BoolArray] | None:
    """The dwell that hovers at ``hover_at`` (reached from the polyline's point ``b``): points and data slots.

    Along the polyline to point b at full speed, straight on to the hover point's
    xy, changing height on the way where the lines are clear (else once over it);
    the hover for what the motion does not collect of ``bits`` · DWELL_MARGIN; the
    same way back, climbing while under way, and on along the polyline. None when
    the hover point does not reach r_th.
    """
    mission = ctx.mission
    veh = mission.vehicle
    _, v_z, _, a_z = polytope_limits(mission)
    rate_at = ctx.channel.effective_rate_bps
    seg, cum, slot = span.seg, span.cum, span.slot_s
    s_b, top = float(cum[b]), seg[b]
    v_max, a_max = veh.v_max_mps, veh.a_max_mps2
    over = np.array([hover_at[0], hover_at[1], top[2]])
    to_top = _along(cum, seg, _leg(s_b, slot, v_max, a_max, span.v_in, 0.0))
    to_over = leg_positions(top, over, slot, v_max, a_max)
    back = leg_positions(over, top, slot, v_max, a_max)
    from_top = _along(cum, seg, s_b + _leg(float(cum[-1]) - s_b, slot, v_max, a_max, 0.0, span.v_out))
    if to_top.shape[0] == 0 and back.shape[0] == 0:
        to_top = top[None, :]
    down = leg_positions(over, hover_at, slot, DESCENT_FRACTION * v_z, DESCENT_FRACTION * a_z)[:, 2]
    up = leg_positions(hover_at, over, slot, DESCENT_FRACTION * v_z, DESCENT_FRACTION * a_z)[:, 2]
    horiz_in = np.vstack([to_top, to_over]) if to_over.shape[0] else to_top
    approach = _meet(horiz_in, down, top, hover_at)
    if not segments_clear(np.vstack([seg[:1], approach]), mission):
        # Change height only once over the hover point (its vertical line is clear: _hover_points).
        approach = np.vstack([horiz_in, np.column_stack([np.repeat(hover_at[None, :2], down.size, axis=0), down])])
    horiz_out = np.vstack([back, from_top]) if back.shape[0] else from_top
    # Leaving mirrors arriving: the climb starts at once and the horizontal motion with it.
    depart = _meet(horiz_out[::-1], up[::-1], top, hover_at)[::-1]
    if not segments_clear(np.vstack([hover_at[None, :], depart]), mission):
        depart = np.vstack([np.column_stack([np.repeat(hover_at[None, :2], up.size, axis=0), up]), horiz_out])
    moving = np.vstack([approach, depart])
    got = float(np.sum(rate_at(moving, span.k, per_slot_jammers(ctx, moving)))) * slot
    r_hover = float(rate_at(hover_at[None, :], span.k, per_slot_jammers(ctx, hover_at[None, :]))[0])
    if r_hover <= 0.0:
        return None
    n_hover = max(math.ceil((span.bits * DWELL_MARGIN - got) / (r_hover * slot)), 0)
    pts = np.vstack([approach, np.repeat(hover_at[None, :], n_hover, axis=0), depart])
    # The data slots: everything off the polyline's best point's approach and exit (lower, or nearer the SN).
    off = (np.abs(pts[:, 2] - top[2]) > 0.1) | (np.linalg.norm(pts[:, :2] - top[None, :2], axis=1) > 0.1)
    collects = off.copy()
    collects[approach.shape[0] : approach.shape[0] + n_hover] = True
    return pts, collects


def _meet(horiz: FloatArray, vert: FloatArray, top: FloatArray, hover_at: FloatArray) -> FloatArray:
    """Slot positions that fly ``horiz`` (n_h, 3) in the xy plane while ``vert`` (n_v,) changes the height.

    The horizontal motion comes first and the height change ends with it, so the
    two overlap as much as the slower one allows: n = max(n_h, n_v) slots; the
    positions stay at ``top``'s height until the height change starts, and at
    ``hover_at``'s xy once the horizontal motion has ended.
    """
    n = max(horiz.shape[0], vert.shape[0])
    xy = np.vstack([horiz[:, :2], np.repeat(hover_at[None, :2], n - horiz.shape[0], axis=0)])
    z = np.concatenate([np.full(n - vert.shape[0], float(top[2])), vert])
    return np.column_stack([xy, z])


def _sized_dwell(
    ctx: PlanContext,
    seg: FloatArray,
    k: int,
    bits_k: float,
    speeds: tuple[float, float],
    slot: float,
    hover_h_m: float,
) -> tuple[FloatArray, NDArray[np.bool_]] | None:
    """The dwell of SN k along the polyline ``seg`` sized by the exact rate: its points after seg[0], and which collect.

    The shortest of: flying the polyline through without a stop (when that
    collects ``bits_k`` · DWELL_MARGIN), crossing it at the one speed that does
    (:func:`_slow_crossing`), or a hover at each point of
    :func:`_hover_points` (:func:`_dwell_at`: a lower hover collects faster but
    costs the descent and the climb, at the autopilot's vertical limits). None
    when the polyline's best point does not reach r_th.
    """
    mission = ctx.mission
    v_h, _, a_h, _ = polytope_limits(mission)
    rate_at = ctx.channel.effective_rate_bps
    cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(seg, axis=0), axis=1))])
    rate = rate_at(seg, k, per_slot_jammers(ctx, seg))
    b = int(np.argmax(rate))
    if rate[b] <= 0.0:
        return None
    v_in, v_out = speeds
    # Enough data in passing: fly the polyline through at the polytope's speed (a head may be pinned
    # anywhere on it), no stop, no descent.
    v_pass, a_pass = PIN_LIMIT_FRACTION * v_h, PIN_LIMIT_FRACTION * a_h
    through = _along(cum, seg, _leg(float(cum[-1]), slot, v_pass, a_pass, min(v_in, v_pass), min(v_out, v_pass)))
    if through.shape[0]:
        r_through = rate_at(through, k, per_slot_jammers(ctx, through))
        if float(np.sum(r_through)) * slot >= bits_k * DWELL_MARGIN:
            return through, r_through > 0.0
    span = _Span(seg, cum, k, bits_k, v_in, v_out, slot)
    dwells = [d for h in _hover_points(ctx, seg[b], k, float(rate[b]), hover_h_m) if (d := _dwell_at(ctx, span, b, h))]
    if dwells:
        shortest = min(d[0].shape[0] for d in dwells)
        if (slow := _slow_crossing(ctx, span, through.shape[0], shortest)) is not None:
            dwells.append(slow)
    return min(dwells, key=lambda d: d[0].shape[0]) if dwells else None


def _slow_crossing(ctx: PlanContext, span: _Span, fewest: int, most: int) -> tuple[FloatArray, BoolArray] | None:
    """The polyline crossed at one constant speed, the fastest that collects ``bits`` · DWELL_MARGIN.

    Algorithm 2's dwell, but sized by the exact rate (11) instead of r_th: the
    fewest slots n in (``fewest``, ``most``) whose evenly spaced points collect
    the data (bisection; the data collected grows with n). None when even
    ``most`` - 1 slots do not.
    """
    rate_at = ctx.channel.effective_rate_bps
    length = float(span.cum[-1])

    def crossing(n: int) -> tuple[FloatArray, FloatArray]:
        pts = _along(span.cum, span.seg, np.linspace(0.0, length, n + 1)[1:])
        return pts, rate_at(pts, span.k, per_slot_jammers(ctx, pts))

    need = span.bits * DWELL_MARGIN
    lo, hi = max(fewest, 1), most - 1
    if hi <= lo or float(np.sum(crossing(hi)[1])) * span.slot_s < need:
        return None
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if float(np.sum(crossing(mid)[1])) * span.slot_s >= need:
            hi = mid
        else:
            lo = mid
    pts, rate = crossing(hi)
    return pts, rate > 0.0


def dwell_request(ctx: PlanContext, bits: FloatArray, hover_h_m: float) -> FloatArray | None:
    """The data to ask Algorithm 2 for so that its dwells are about as long as :func:`trim_dwell` makes them.

    Algorithm 2 sizes a dwell at r_th; SN k is asked for Q_k r_th / r_k instead,
    r_k the exact rate (worst-case jammers) over the SN at the flight height or
    at the hover height ``hover_h_m``, whichever is better. The initial path is then no longer
    than needed before Algorithm 3 corrects it for the obstacles (its cost grows
    with the points), and :func:`trim_dwell` sizes every dwell by the rates along
    it all the same; the ask is capped at DWELL_REQUEST_SLOTS slots at r_th (the
    hover, not Algorithm 2's crossing, takes a long dwell). None: nothing to scale.
    """
    mission = ctx.mission
    r_th = ctx.channel.min_rate_bps
    h = flight_height_m(mission)
    ask = bits.copy()
    for k in range(bits.size):
        if bits[k] <= 0.0:
            continue
        xy = ctx.channel.sensor_pos[k, :2]
        pts = np.array([[xy[0], xy[1], h], [xy[0], xy[1], min(hover_h_m, h)]])
        rate = float(np.max(ctx.channel.effective_rate_bps(pts, k, per_slot_jammers(ctx, pts))))
        if rate > r_th:
            # Algorithm 2 only has to cross the corridor: a longer dwell is hovered, not flown.
            ask[k] = min(bits[k] * r_th / rate, DWELL_REQUEST_SLOTS * r_th * mission.planner.slot_s)
    return ask if np.any(ask < bits) else None


def trim_dwell(ctx: PlanContext, init: InitialPath, bits: FloatArray, hover_h_m: float) -> InitialPath:
    """``init`` with every SN's dwell sized by the exact rate (11): approach, hover at its best point, leave.

    Algorithm 2 gives SN k ceil(Q_k / (r_th δ)) slots at constant speed across its
    corridor, sized as if the rate there were r_th; near the SN it is several
    times that, and higher still lower down. The dwell's span (its first to last
    dwell slot, which stay) becomes: a full-speed approach along it to its best
    point, a descent towards h_min where that raises the rate (and clears the
    obstacles), a hover for what the rest of Q_k DWELL_MARGIN needs at the rate
    there (worst-case jammers), the climb back and a full-speed exit along it
    (:func:`_sized_dwell`). The approach and the exit are transit slots (stretched
    for the inscribed polytope like the other legs). The plan is exact-checked
    for Q_k all the same.
    """
    slot = init.slot_s
    pos, dwell = init.positions, init.dwell
    spans = []
    for k in range(min(bits.size, dwell.shape[0])):
        idx = np.flatnonzero(dwell[k])
        idx = idx[idx > 0]
        if bits[k] > 0.0 and idx.size >= 3:
            spans.append((int(idx[0]), int(idx[-1]), k))
    for i0, i1, k in sorted(spans, reverse=True):  # from the last, so earlier indices stay valid
        seg = pos[i0 : i1 + 1]
        v_in = float(np.linalg.norm(pos[i0 + 1] - pos[i0])) / slot
        v_out = float(np.linalg.norm(pos[i1] - pos[i1 - 1])) / slot
        sized = _sized_dwell(ctx, seg, k, float(bits[k]), (v_in, v_out), slot, hover_h_m)
        if sized is None:
            continue
        pts, collects = sized
        flags = np.zeros((dwell.shape[0], pts.shape[0]), dtype=bool)
        flags[k] = collects
        pos = np.vstack([pos[: i0 + 1], pts, pos[i1 + 1 :]])
        dwell = np.concatenate([dwell[:, : i0 + 1], flags, dwell[:, i1 + 1 :]], axis=1)
    return InitialPath(
        t0_s=init.t0_s, slot_s=slot, positions=pos, dwell=dwell, order=init.order, corridors=init.corridors
    )
