"""Flight metrics computed from a record: energy, clearance, data, timing, jammer errors (docs/flight-record.md).

The same functions write ``summary.json`` at the end of a flight (:func:`compute_summary`) and fill
the review's tables, so the numbers of any tlog come out the same way.

Choices the record's contract leaves open (docs/flight-record.md repeats them):

* The flight window is take-off to touch-down: EXTENDED_SYS_STATE leaving/returning to
  ``MAV_LANDED_STATE_ON_GROUND``, or (without it) the height rising 1 m above the lowest sample.
  ``flight_time_s`` is its length; energy is integrated over it (no hover power on the ground).
* ``mission_time_s`` is take-off to the first arrival within ``GOAL_TOLERANCE_M`` (3-D) of the
  goal, as the paper counts it (Algorithm 5 stops at ‖p − p_N‖ ≤ ζ); the landing that follows
  is not part of it. A flight that never reaches the goal reports its flight time instead.
  ``transit_s`` is the part of it after the vehicle last left the start (within the same
  tolerance): what a plan from the start at rest (``companion plan``) is compared with.
* Acceleration and jerk are differentiated from the vehicle's reported velocity resampled on a
  uniform grid (``grid_dt_s``, default 0.1 s or the telemetry period if slower): finer grids make
  jerk mostly telemetry noise.
* ``min_clearance_m`` is taken over every position sample of the log (conservative: also on the
  ground), with eq. (44)'s margin; it is ``None`` for a mission without obstacles or without positions.
* Setpoint continuity is judged on the setpoints as sent (SET_POSITION_TARGET_LOCAL_NED in
  MAV_FRAME_LOCAL_NED, ordered by their ``time_boot_ms``): the jump of each is
  |p_i − p_{i−1} − ½(v_{i−1}+v_i)Δt|, the distance from where the previous one, advanced by the
  mean of the two velocities, says it should be: zero for motion at constant acceleration, and
  |j|Δt³/12 for the constant jerk j of a slot of the jerk model, eqs. (14)–(18) (micrometres at
  50 Hz), so what remains is a jump. Two setpoints with the same stamp count |Δp|.
* Tracking error is the distance between the setpoint position interpolated (linearly) at each
  LOCAL_POSITION_NED ``time_boot_ms`` and the reported position, both in the autopilot's local
  frame, inside the flight window and the span of the setpoint stream, leaving out gaps in the
  stream longer than ``SETPOINT_GAP_S`` (no setpoint was in force there: PX4 leaves OFFBOARD
  below 2 Hz).
* Replan latency is the planner log's ``latency_ms`` (request to adoption decision, wall time) of
  every replan after the first plan (the first is the whole mission, planned from the hover after
  the climb with a budget of its own: ``kind`` "ahead"); a log without it (an older companion)
  gives its ``solve_ms`` instead. ``replan_pacing`` sums up how the replans were paced: their
  budgets, how far ahead they started and the vehicle clock's rate.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.review.record import (
    MAV_LANDED_STATE_ON_GROUND,
    FlightRecord,
    LocalPositions,
    SensorSeries,
    Setpoints,
    Track,
    load_record,
)
from uavdc.mission import Mission

__all__ = [
    "JUMP_MAX_M",
    "LATENCY_LIMITS_MS",
    "PROPULSION",
    "SETPOINT_GAP_S",
    "TRACKING_LIMITS_M",
    "EnergySeries",
    "PropulsionModel",
    "SetpointJumps",
    "TrackingError",
    "bits_collected",
    "clearance_margin_m",
    "compute_summary",
    "energy_series",
    "flight_window",
    "goal_arrival_s",
    "handover_times_s",
    "interval_stats_ms",
    "jammer_errors_m",
    "jammer_index",
    "min_clearance_m",
    "percentile_stats",
    "propulsion_power_w",
    "replan_latency_ms",
    "replan_pacing",
    "replan_solve_ms",
    "setpoint_jumps",
    "tracking_error",
]

FloatArray = NDArray[np.float64]

G_MPS2 = 9.80665
DEFAULT_GRID_DT_S = 0.1
GOAL_TOLERANCE_M = 5.0
# Height above the lowest sample that counts as airborne when the log has no landed state.
AIRBORNE_H_M = 1.0
# Acceptance limits of the record (docs/flight-record.md): continuity, tracking, replan latency.
JUMP_MAX_M = 0.3
TRACKING_LIMITS_M = {"p99": 2.0, "max": 5.0}
LATENCY_LIMITS_MS = {"p50": 10.0, "p95": 50.0, "max": 250.0}
# A setpoint older than this is no longer in force: PX4 leaves OFFBOARD when setpoints come slower than 2 Hz.
SETPOINT_GAP_S = 0.5


@dataclass(frozen=True, slots=True)
class PropulsionModel:
    """Rotary-wing power model of Zeng, Xu & Zhang (IEEE TWC 2019), constants of docs/flight-record.md."""

    p0_w: float = 79.86  # blade profile power in hover
    pi_w: float = 88.63  # induced power in hover
    u_tip_mps: float = 120.0
    v0_mps: float = 4.03  # mean rotor induced velocity in hover
    d0: float = 0.6  # fuselage drag ratio
    rho_kgpm3: float = 1.225
    solidity: float = 0.05
    rotor_area_m2: float = 0.503
    mass_kg: float = 2.0


PROPULSION = PropulsionModel()


def propulsion_power_w(speed_h_mps: Any, climb_mps: Any = 0.0, model: PropulsionModel = PROPULSION) -> FloatArray:
    """P(V) + m·g·max(climb, 0): horizontal-flight power plus the climb term (never negative).

    P(V) = P0(1 + 3V²/U_tip²) + Pi·(√(1 + V⁴/(4v0⁴)) − V²/(2v0²))^½ + ½·d0·ρ·s·A·V³.
    """
    v = np.abs(np.asarray(speed_h_mps, dtype=float))
    v2 = v * v
    blade = model.p0_w * (1.0 + 3.0 * v2 / model.u_tip_mps**2)
    inner = np.sqrt(1.0 + v2 * v2 / (4.0 * model.v0_mps**4)) - v2 / (2.0 * model.v0_mps**2)
    induced = model.pi_w * np.sqrt(np.maximum(inner, 0.0))
    parasite = 0.5 * model.d0 * model.rho_kgpm3 * model.solidity * model.rotor_area_m2 * v2 * v
    climb = model.mass_kg * G_MPS2 * np.maximum(np.asarray(climb_mps, dtype=float), 0.0)
    return np.asarray(blade + induced + parasite + climb, dtype=np.float64)


@dataclass(frozen=True)
class EnergySeries:
    """Cumulative energy measures on a uniform grid over the flight window."""

    t_s: FloatArray
    speed_mps: FloatArray
    accel_mps2: FloatArray
    jerk_mps3: FloatArray
    paper_effort: FloatArray  # ∫ (w1|v|² + w2|a|² + w3|j|²) dt
    accel_integral: FloatArray  # ∫ |a| dt  [m/s]
    propulsion_j: FloatArray  # ∫ P dt  [J]


def _cumtrapz(f: FloatArray, dt: float) -> FloatArray:
    if len(f) < 2:
        return np.zeros(len(f))
    return np.concatenate([[0.0], np.cumsum(0.5 * (f[1:] + f[:-1]) * dt)])


def energy_series(track: Track, *, weights: Sequence[float] = (1.0, 1.0, 1.0),
                  window: tuple[float, float] | None = None, grid_dt_s: float | None = None,
                  model: PropulsionModel = PROPULSION) -> EnergySeries:
    """The three energy measures of docs/flight-record.md, cumulative over ``window`` (default: the whole track)."""
    t0, t1 = window if window is not None else (float(track.t_s[0]), float(track.t_s[-1]))
    t0, t1 = max(t0, float(track.t_s[0])), min(t1, float(track.t_s[-1]))
    if grid_dt_s is None:
        telemetry_dt = float(np.median(np.diff(track.t_s))) if len(track.t_s) > 1 else DEFAULT_GRID_DT_S
        grid_dt_s = max(DEFAULT_GRID_DT_S, telemetry_dt)
    n = max(math.floor((t1 - t0) / grid_dt_s + 1e-9) + 1, 1) if t1 > t0 else 1
    t: FloatArray = t0 + grid_dt_s * np.arange(n, dtype=np.float64)
    v = np.stack([np.interp(t, track.t_s, track.v[:, k]) for k in range(3)], axis=1)
    if n >= 2:
        a = np.gradient(v, grid_dt_s, axis=0)
        j = np.gradient(a, grid_dt_s, axis=0)
    else:
        a = np.zeros_like(v)
        j = np.zeros_like(v)
    w1, w2, w3 = (float(x) for x in weights)
    effort = w1 * np.sum(v * v, axis=1) + w2 * np.sum(a * a, axis=1) + w3 * np.sum(j * j, axis=1)
    amag = np.linalg.norm(a, axis=1)
    power = propulsion_power_w(np.hypot(v[:, 0], v[:, 1]), v[:, 2], model)
    return EnergySeries(t_s=t, speed_mps=np.linalg.norm(v, axis=1), accel_mps2=amag,
                        jerk_mps3=np.linalg.norm(j, axis=1), paper_effort=_cumtrapz(effort, grid_dt_s),
                        accel_integral=_cumtrapz(amag, grid_dt_s), propulsion_j=_cumtrapz(power, grid_dt_s))


def clearance_margin_m(p: FloatArray, mission: Mission, *, chunk: int = 65536) -> FloatArray:
    """Per-sample eq. (44) margin: min over obstacles of max(d_xy − (r + safe), h − (height + safe)).

    Negative means the sample violates :meth:`Mission.is_safe` for some obstacle; +inf without obstacles.
    """
    p = np.asarray(p, dtype=float).reshape(-1, 3)
    if not mission.obstacles:
        return np.full(len(p), np.inf)
    sd = mission.vehicle.safe_distance_m
    c = np.array([ob.center for ob in mission.obstacles], dtype=float)
    r = np.array([ob.radius_m for ob in mission.obstacles]) + sd
    hh = np.array([ob.height_m for ob in mission.obstacles]) + sd
    out = np.empty(len(p))
    for s in range(0, len(p), chunk):
        q = p[s:s + chunk]
        d = np.hypot(q[:, 0:1] - c[None, :, 0], q[:, 1:2] - c[None, :, 1]) - r[None, :]
        up = q[:, 2:3] - hh[None, :]
        out[s:s + chunk] = np.min(np.maximum(d, up), axis=1)
    return out


def min_clearance_m(track: Track | None, mission: Mission | None) -> float | None:
    """Smallest eq. (44) margin over the flight; None when it cannot be computed (no positions/obstacles)."""
    if track is None or mission is None or not mission.obstacles:
        return None
    return float(np.min(clearance_margin_m(track.p, mission)))


def bits_collected(sensors: Sequence[SensorSeries]) -> dict[int, int]:
    """Bits received per sensor index: the largest cumulative SENSOR_LINK.bits_received."""
    return {s.index: int(np.max(s.bits_received)) for s in sensors if len(s.bits_received)}


def percentile_stats(values: Any, percentiles: Sequence[int]) -> dict[str, float] | None:
    """``{"p50": ..., "p99": ..., "max": ...}`` of ``values``; None for no values."""
    x = np.asarray(values, dtype=float)
    x = x[np.isfinite(x)]
    if len(x) == 0:
        return None
    out = {f"p{q}": float(np.percentile(x, q)) for q in percentiles}
    out["max"] = float(np.max(x))
    return out


def interval_stats_ms(times_s: FloatArray) -> dict[str, float] | None:
    """p50/p99/max of the intervals between consecutive times, in ms."""
    if len(times_s) < 2:
        return None
    return percentile_stats(np.diff(np.sort(times_s)) * 1e3, (50, 99))


def jammer_errors_m(planner: Sequence[Mapping[str, Any]], mission: Mission | None, *,
                    predicted: bool = False) -> dict[str, float] | None:
    """Horizontal error of each jammer's last estimate in the planner log against the mission's truth.

    By default the tracker's own estimate when the replan was made (``tracked``: the tracking
    error); with ``predicted`` (or for logs without ``tracked``) the estimate predicted to the
    plan's start ``t_s``, as the planner used it (tracking error plus the prediction's).
    """
    if mission is None or mission.sim is None or not mission.jammers:
        return None
    from companion.motion import jammers_xy

    last: dict[int, tuple[float, list[float]]] = {}
    ids = [j.id for j in mission.jammers]
    for rec in planner:
        for est in rec.get("jammers") or []:
            idx = jammer_index(est.get("id"), ids) if isinstance(est, Mapping) else None
            if idx is None:
                continue
            t_s, pos = rec.get("t_s"), est.get("position")
            tracked = est.get("tracked")
            if not predicted and isinstance(tracked, Mapping):
                t_s, pos = tracked.get("t_s"), tracked.get("position")
            if isinstance(t_s, int | float) and math.isfinite(t_s) and isinstance(pos, list | tuple) and len(pos) >= 2:
                last[idx] = (float(t_s), [float(pos[0]), float(pos[1])])
    if not last:
        return None
    out: dict[str, float] = {}
    for idx, (t_s, pos) in sorted(last.items()):
        truth = jammers_xy(mission, t_s)[idx]
        out[ids[idx]] = float(math.hypot(pos[0] - truth[0], pos[1] - truth[1]))
    return out


def jammer_index(ident: Any, ids: list[str]) -> int | None:
    """A planner log's jammer ``id`` (a mission id, or its index) as the mission's index; None if neither."""
    if isinstance(ident, bool):
        return None
    if isinstance(ident, int):
        return ident if 0 <= ident < len(ids) else None
    if isinstance(ident, str):
        if ident in ids:
            return ids.index(ident)
        if ident.isdigit() and int(ident) < len(ids):
            return int(ident)
    return None


@dataclass(frozen=True)
class SetpointJumps:
    """Per consecutive pair of usable setpoints: the later one's stamp (``Setpoints.stamp_s``) and its jump in m."""

    t_s: FloatArray
    jump_m: FloatArray

    @property
    def max_m(self) -> float | None:
        return float(np.max(self.jump_m)) if len(self.jump_m) else None


def setpoint_jumps(setpoints: Setpoints | None) -> SetpointJumps | None:
    """|p_i − p_{i−1} − ½(v_{i−1}+v_i)Δt| over consecutive setpoints (|Δp| when Δt = 0); None for fewer than two."""
    if setpoints is None:
        return None
    t = setpoints.stamp_s[setpoints.usable]
    p = setpoints.p_ned[setpoints.usable]
    v = setpoints.v_ned[setpoints.usable]
    if len(t) < 2:
        return None
    dt = np.diff(t)
    dp = np.diff(p, axis=0)
    resid = dp - 0.5 * (v[1:] + v[:-1]) * dt[:, None]
    jump = np.where(dt > 0, np.linalg.norm(resid, axis=1), np.linalg.norm(dp, axis=1))
    return SetpointJumps(t_s=t[1:], jump_m=np.asarray(jump, dtype=np.float64))


@dataclass(frozen=True)
class TrackingError:
    """Distance (m) between the commanded and the reported position at each LOCAL_POSITION_NED time judged."""

    t_s: FloatArray
    error_m: FloatArray
    left_out: int  # samples in the window left out because no setpoint was in force (a gap in the stream)


def tracking_error(setpoints: Setpoints | None, positions: LocalPositions | None,
                   window: tuple[float, float] | None) -> TrackingError | None:
    """The setpoint interpolated at each reported position's time, against that position (module docstring)."""
    if setpoints is None or positions is None or window is None:
        return None
    ts = setpoints.t_s[setpoints.usable]
    ps = setpoints.p_ned[setpoints.usable]
    if len(ts) < 2:
        return None
    ts, keep = np.unique(ts, return_index=True)  # a repeated stamp: the first setpoint sent with it
    ps = ps[keep]
    t = positions.t_s
    inside = (t >= max(window[0], float(ts[0]))) & (t <= min(window[1], float(ts[-1])))
    # The setpoints on either side of each sample: too far apart means none was in force.
    hi = np.clip(np.searchsorted(ts, t, side="left"), 1, len(ts) - 1)
    in_gap = (ts[hi] - ts[hi - 1]) > SETPOINT_GAP_S
    judged = inside & ~in_gap
    tj = t[judged]
    cmd = np.stack([np.interp(tj, ts, ps[:, k]) for k in range(3)], axis=1)
    err = np.linalg.norm(cmd - positions.p_ned[judged], axis=1)
    return TrackingError(t_s=tj, error_m=np.asarray(err, dtype=np.float64), left_out=int(np.sum(inside & in_gap)))


def _after_first_plan(planner: Sequence[Mapping[str, Any]]) -> list[Mapping[str, Any]]:
    """The replans after the first plan: the line of ``kind`` "ahead" when the log has one, else the earliest."""
    if any(r.get("kind") == "ahead" for r in planner):
        return [r for r in planner if r.get("kind") != "ahead"]
    return sorted(planner, key=lambda r: float(r["t_s"]))[1:]


def _numbers(rows: Sequence[Mapping[str, Any]], key: str) -> list[float]:
    return [float(r[key]) for r in rows if isinstance(r.get(key), int | float) and math.isfinite(float(r[key]))]


def replan_latency_ms(planner: Sequence[Mapping[str, Any]]) -> dict[str, float] | None:
    """p50/p95/max of the end-to-end ``latency_ms`` (request to adoption) over the replans after the first
    plan, of ``solve_ms`` when the log does not record it; None with no such replan."""
    rows = _after_first_plan(planner)
    key = "latency_ms" if any("latency_ms" in r for r in rows) else "solve_ms"
    return percentile_stats(_numbers(rows, key), (50, 95))


def replan_solve_ms(planner: Sequence[Mapping[str, Any]]) -> dict[str, float] | None:
    """p50/p95/max of the worker's ``solve_ms`` over the replans after the first plan; None with no such replan."""
    return percentile_stats(_numbers(_after_first_plan(planner), "solve_ms"), (50, 95))


def replan_pacing(planner: Sequence[Mapping[str, Any]]) -> dict[str, dict[str, float]] | None:
    """How the replans after the first plan were paced: ``budget_ms`` (the planner's wall-time budget),
    ``lead_s`` (how far ahead of the request a replan started, vehicle s) and ``clock_rate`` (vehicle s per
    wall s), each as min/p50/max; None for a log that does not record them."""
    rows = _after_first_plan(planner)
    out: dict[str, dict[str, float]] = {}
    for key in ("budget_ms", "lead_s", "clock_rate"):
        values = _numbers(rows, key)
        if values:
            out[key] = {"min": float(np.min(values)), "p50": float(np.percentile(values, 50)),
                        "max": float(np.max(values))}
    return out or None


def _discard_times_s(record: FlightRecord) -> list[float]:
    """Vehicle times at which the companion said it discarded a finished replan (its event log, else STATUSTEXT)."""
    events = record.extra.get("events")
    if isinstance(events, list):
        return [float(e["t_s"]) for e in events
                if isinstance(e, Mapping) and e.get("kind") == "replan" and isinstance(e.get("t_s"), int | float)
                and "discarded" in str(e.get("text", ""))]
    return [t for t, _, text in record.statustext if text.startswith("uavdc replan:") and "discarded" in text]


def handover_times_s(record: FlightRecord) -> FloatArray:
    """Plan start times ``t_s`` of the replans the setpoint stream switched to (empty for a foreign tlog).

    A record's own ``adopted`` flag decides when the log has one; otherwise a feasible replan is
    adopted unless the companion reported discarding it (late): a discard reported at time τ belongs
    to the last replan starting before τ, since replans run one at a time and each is logged when it
    returns, before the next one starts.
    """
    recs = sorted(record.planner, key=lambda r: float(r["t_s"]))
    if not recs:
        return np.zeros(0)
    if any(isinstance(r.get("adopted"), bool) for r in recs):
        return np.array([float(r["t_s"]) for r in recs if r.get("adopted") is True])
    t = np.array([float(r["t_s"]) for r in recs])
    adopted = np.array([r.get("feasible", r.get("status") not in ("infeasible", "failed")) is True for r in recs])
    for tau in _discard_times_s(record):
        k = int(np.searchsorted(t, tau, side="left")) - 1
        if k >= 0:
            adopted[k] = False
    return np.asarray(t[adopted], dtype=np.float64)


def flight_window(record: FlightRecord) -> tuple[float, float] | None:
    """(take-off, touch-down) on vehicle time; touch-down is the end of the log if it never landed."""
    tr = record.track
    if len(record.landed_state):
        air = record.landed_state != MAV_LANDED_STATE_ON_GROUND
        air &= record.landed_state != 0  # MAV_LANDED_STATE_UNDEFINED says nothing
        if np.any(air):
            first = int(np.argmax(air))
            last = len(air) - 1 - int(np.argmax(air[::-1]))
            if last + 1 < len(air):
                t_end = float(record.landed_t_s[last + 1])
            else:  # still airborne when the log ends
                t_end = float(tr.t_s[-1]) if tr is not None else float(record.landed_t_s[last])
            return float(record.landed_t_s[first]), t_end
    if tr is None:
        return None
    h = tr.p[:, 2]
    air = h > float(np.min(h)) + AIRBORNE_H_M
    if not np.any(air):
        return None
    first = int(np.argmax(air))
    last = len(air) - 1 - int(np.argmax(air[::-1]))
    return float(tr.t_s[max(first - 1, 0)]), float(tr.t_s[min(last + 1, len(air) - 1)])


def goal_arrival_s(record: FlightRecord, after_s: float) -> float | None:
    """First time at or after ``after_s`` the vehicle is within GOAL_TOLERANCE_M (3-D) of the goal."""
    tr, m = record.track, record.mission
    if tr is None or m is None:
        return None
    near = (np.linalg.norm(tr.p - np.asarray(m.goal, dtype=float)[None, :], axis=1) <= GOAL_TOLERANCE_M)
    near &= tr.t_s >= after_s
    return float(tr.t_s[int(np.argmax(near))]) if np.any(near) else None


def start_departure_s(record: FlightRecord, after_s: float) -> float | None:
    """Last time before the goal arrival that the vehicle was within GOAL_TOLERANCE_M (3-D) of the start.

    The transit (leaving the start to reaching the goal) begins when the vehicle,
    climbed to the start's height, leaves it for good; None without a track or
    mission, or when the vehicle never came within the tolerance of the start.
    """
    tr, m = record.track, record.mission
    if tr is None or m is None:
        return None
    arrival = goal_arrival_s(record, after_s)
    near = np.linalg.norm(tr.p - np.asarray(m.start, dtype=float)[None, :], axis=1) <= GOAL_TOLERANCE_M
    near &= tr.t_s >= after_s
    if arrival is not None:
        near &= tr.t_s <= arrival
    if not np.any(near):
        return None
    return float(tr.t_s[len(near) - 1 - int(np.argmax(near[::-1]))])


def _landed_at_end(record: FlightRecord) -> bool:
    if len(record.landed_state):
        return bool(record.landed_state[-1] == MAV_LANDED_STATE_ON_GROUND) and bool(
            np.any(record.landed_state != MAV_LANDED_STATE_ON_GROUND))
    tr = record.track
    if tr is None:
        return False
    return bool(tr.p[-1, 2] <= float(np.min(tr.p[:, 2])) + AIRBORNE_H_M and np.max(tr.p[:, 2]) > AIRBORNE_H_M)


def compute_summary(source: str | Path | FlightRecord, mission: Mission | None = None,
                    planner_log: str | Path | None = None, *, extra: Mapping[str, Any] | None = None,
                    grid_dt_s: float | None = None) -> dict[str, Any]:
    """``summary.json`` (docs/flight-record.md) of a record directory, a tlog, or a loaded record.

    ``extra`` holds what the companion knows but the log cannot show: ``completed`` and the
    sensors' ``servable``/``reason`` (by sensor id) override; any other key fills a gap only.
    """
    record = source if isinstance(source, FlightRecord) else load_record(source, mission=mission,
                                                                         planner_log=planner_log)
    m = record.mission
    tr = record.track
    window = flight_window(record)
    summary: dict[str, Any] = {}
    notes = list(record.notes)

    at_goal = False
    if m is not None and tr is not None:
        at_goal = math.hypot(tr.p[-1, 0] - m.goal[0], tr.p[-1, 1] - m.goal[1]) <= GOAL_TOLERANCE_M
    summary["completed"] = bool(_landed_at_end(record) and at_goal)
    if m is None:
        notes.append("no mission: completion cannot be judged from the log (completed = false unless told)")
    arrival = goal_arrival_s(record, window[0]) if window is not None else None
    if window is None:
        summary["mission_time_s"] = None
    elif arrival is not None:
        summary["mission_time_s"] = float(arrival - window[0])
    else:
        summary["mission_time_s"] = float(window[1] - window[0])
        if m is not None:
            notes.append("the vehicle never came within "
                         f"{GOAL_TOLERANCE_M:g} m of the goal: mission_time_s is the whole flight time")
    summary["flight_time_s"] = None if window is None else float(window[1] - window[0])
    summary["goal_reached_t_s"] = arrival
    departure = start_departure_s(record, window[0]) if window is not None and arrival is not None else None
    summary["transit_s"] = None if departure is None or arrival is None else float(arrival - departure)

    got = bits_collected(record.sensors)
    by_index = {s.index: s for s in record.sensors}
    sensors: list[dict[str, Any]] = []
    if m is not None:
        for i, s in enumerate(m.sensors):
            sensors.append({"id": s.id, "servable": None, "reason": None, "bits_required": int(s.data_bits),
                            "bits_collected": got.get(i)})
    else:
        for idx, series in sorted(by_index.items()):
            sensors.append({"id": series.sensor_id, "servable": None, "reason": None,
                            "bits_required": int(series.bits_required), "bits_collected": got.get(idx)})
    summary["sensors"] = sensors
    summary["min_clearance_m"] = min_clearance_m(tr, m)
    if tr is not None:
        weights = m.planner.weights if m is not None else (1.0, 1.0, 1.0)
        e = energy_series(tr, weights=weights, window=window, grid_dt_s=grid_dt_s)
        summary["energy"] = {"paper_effort": float(e.paper_effort[-1]), "accel_integral": float(e.accel_integral[-1]),
                             "propulsion_j": float(e.propulsion_j[-1])}
        summary["distance_m"] = float(np.sum(np.linalg.norm(np.diff(tr.p, axis=0), axis=1)))
    else:
        summary["energy"] = None
    summary["replans"] = len(record.planner)
    solve = [r.get("solve_ms") for r in record.planner if isinstance(r.get("solve_ms"), int | float)]
    summary["solve_ms"] = percentile_stats(solve, (50, 95))
    summary["setpoint_interval_ms"] = interval_stats_ms(record.setpoint_tlog_s)
    jumps = setpoint_jumps(record.setpoints)
    summary["setpoint_jump_max_m"] = jumps.max_m if jumps is not None else None
    tracking = tracking_error(record.setpoints, record.local_positions, window)
    summary["tracking_error_m"] = percentile_stats(tracking.error_m, (50, 99)) if tracking is not None else None
    if tracking is not None and tracking.left_out:
        notes.append(f"tracking error: {tracking.left_out} position samples in the flight window left out "
                     f"(no setpoint for more than {SETPOINT_GAP_S:g} s around them)")
    summary["replan_latency_ms"] = replan_latency_ms(record.planner)
    summary["replan_solve_ms"] = replan_solve_ms(record.planner)
    pacing = summary["replan_pacing"] = replan_pacing(record.planner)
    if pacing is not None and {"budget_ms", "lead_s", "clock_rate"} <= pacing.keys():
        b, lead, rate = pacing["budget_ms"], pacing["lead_s"], pacing["clock_rate"]
        notes.append(f"replans were paced to the vehicle clock ({rate['p50']:.2f}x wall time at p50): a budget of "
                     f"{b['min']:.0f}-{b['max']:.0f} ms of wall time each, started {lead['p50']:.2f} s ahead at p50 "
                     f"and {lead['max']:.2f} s at most")
    summary["jammer_error_m"] = jammer_errors_m(record.planner, m)
    summary["jammer_prediction_error_m"] = jammer_errors_m(record.planner, m, predicted=True)
    summary["flight_window_s"] = None if window is None else [float(window[0]), float(window[1])]

    merged = _merge_extra(summary, {**record.extra, **(extra or {})})
    merged["notes"] = notes
    merged["warnings"] = list(record.warnings)
    return merged


_COMPANION_FIELDS = ("completed",)


def _merge_extra(summary: dict[str, Any], extra: Mapping[str, Any]) -> dict[str, Any]:
    out = dict(summary)
    for key, value in extra.items():
        if key in ("notes", "warnings"):
            continue
        if key == "sensors" and isinstance(value, list):
            known = {str(s.get("id")): s for s in value if isinstance(s, Mapping)}
            have = {str(s["id"]) for s in out["sensors"]}
            # Sensors the log never mentions (no mission, no SENSOR_LINK) come from the companion as they are.
            out["sensors"] = [*out["sensors"], *(dict(s) for i, s in known.items() if i not in have)]
            for s in out["sensors"]:
                src = known.get(str(s["id"]))
                if src is None:
                    continue
                for k in ("servable", "reason"):
                    if k in src:
                        s[k] = src[k]
                for k, v in src.items():
                    if s.get(k) is None:
                        s[k] = v
        elif key in _COMPANION_FIELDS or out.get(key) is None:
            out[key] = value
    return out
