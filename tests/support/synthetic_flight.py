"""Scripted flights written as tlogs: inputs for the review's tests and its speed benchmark.

A scripted flight climbs from the ground below ``start`` to the take-off height, flies straight
legs through the given mission-frame points at a constant speed, descends at the goal and lands;
:func:`flight_tlog` then writes what a companion would have recorded: autopilot HEARTBEAT /
LOCAL_POSITION_NED (origin on the ground below start, as the SITL does) / GLOBAL_POSITION_INT /
EXTENDED_SYS_STATE / GPS_GLOBAL_ORIGIN, the companion's HEARTBEAT and 50 Hz setpoints, and the
radio's SENSOR_LINK with a simple range-gated rate.
"""

from __future__ import annotations

import itertools
import math
import struct
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from uavdc.dialect import uavdc as mavlink
from uavdc.frames import Geodetic
from uavdc.mission import Mission

__all__ = ["ScriptedFlight", "TlogBuilder", "flight_tlog", "planner_log", "range_gated_rate", "scripted_flight"]

FloatArray = NDArray[np.float64]
_STAMP = struct.Struct(">Q")
DEFAULT_BOOT_UNIX_S = 1_796_000_000.0  # a fixed epoch: tests never read the wall clock


def _i(x: float) -> int:
    return int(np.rint(x))


class TlogBuilder:
    """Collects (time, packet) records from several MAVLink sources and writes them in time order."""

    def __init__(self) -> None:
        self._records: list[tuple[float, int, bytes]] = []
        self._mavs: dict[tuple[int, int], Any] = {}

    def add(self, unix_s: float, msg: Any, *, system: int = 1, component: int = 1) -> None:
        mav = self._mavs.get((system, component))
        if mav is None:
            mav = self._mavs[(system, component)] = mavlink.MAVLink(None, srcSystem=system, srcComponent=component)
        packet = msg.pack(mav)
        mav.seq = (mav.seq + 1) % 256
        self._records.append((unix_s, len(self._records), packet))

    def __len__(self) -> int:
        return len(self._records)

    def to_bytes(self) -> bytes:
        parts: list[bytes] = []
        for t, _, pkt in sorted(self._records):
            parts.append(_STAMP.pack(_i(t * 1e6)))
            parts.append(pkt)
        return b"".join(parts)

    def write(self, path: str | Path) -> Path:
        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_bytes(self.to_bytes())
        return p


@dataclass(frozen=True)
class ScriptedFlight:
    """Positions and velocities (mission frame) sampled every ``dt_s`` from ``t_s[0]`` (vehicle time)."""

    t_s: FloatArray
    p: FloatArray
    v: FloatArray
    t_takeoff_s: float
    t_landed_s: float


def scripted_flight(mission: Mission, points: Sequence[Sequence[float]], *, speed_mps: float = 10.0,
                    climb_mps: float = 2.0, dt_s: float = 0.1, t_start_s: float = 5.0,
                    ground_s: float = 2.0) -> ScriptedFlight:
    """Ground (``ground_s``), climb, straight legs through ``points``, descent at the goal, ground again."""
    sx, sy = mission.start[0], mission.start[1]
    gx, gy, gh = mission.goal
    legs = [(sx, sy, 0.0), (sx, sy, mission.takeoff_h_m), *[tuple(map(float, q)) for q in points],
            (gx, gy, gh), (gx, gy, 0.0)]
    knots_t = [t_start_s + ground_s]
    knots_p = [np.array(legs[0], dtype=float)]
    for a, b in itertools.pairwise(legs):
        d = np.subtract(b, a)
        dist = float(np.linalg.norm(d))
        if dist < 1e-9:
            continue
        vertical = math.hypot(d[0], d[1]) < 1e-9
        knots_t.append(knots_t[-1] + dist / (climb_mps if vertical else speed_mps))
        knots_p.append(np.array(b, dtype=float))
    t_land = knots_t[-1]
    t = np.arange(t_start_s, t_land + ground_s + dt_s / 2, dt_s)
    kt = np.array(knots_t)
    kp = np.array(knots_p)
    p = np.stack([np.interp(t, kt, kp[:, k]) for k in range(3)], axis=1)
    seg = np.clip(np.searchsorted(kt, t, side="right") - 1, 0, len(kt) - 2)
    vel_seg = np.diff(kp, axis=0) / np.diff(kt)[:, None]
    inside = (t >= kt[0]) & (t < kt[-1])
    v = np.where(inside[:, None], vel_seg[seg], 0.0)
    return ScriptedFlight(t_s=t, p=p, v=v, t_takeoff_s=float(kt[0]), t_landed_s=float(t_land))


def range_gated_rate(rate_bps: float, range_m: float) -> Callable[[FloatArray, FloatArray], FloatArray]:
    """A rate model for scripts: ``rate_bps`` within ``range_m`` (3-D) of the sensor, else 0."""
    def rate(p: FloatArray, sensor_xyh: FloatArray) -> FloatArray:
        d = np.linalg.norm(p - sensor_xyh[None, :], axis=1)
        return np.where(d <= range_m, rate_bps, 0.0)
    return rate


def flight_tlog(mission: Mission, flight: ScriptedFlight, *, pos_hz: float = 10.0, setpoint_hz: float = 50.0,
                link_hz: float = 5.0, ext_hz: float = 2.0,
                rate_fn: Callable[[FloatArray, FloatArray], FloatArray] | None = None,
                include: Iterable[str] | None = None, boot_unix_s: float = DEFAULT_BOOT_UNIX_S,
                time_scale: float = 1.0, wall_of: Callable[[float], float] | None = None,
                bearing_hz: float = 0.0, reflection_every: int = 10) -> TlogBuilder:
    """The tlog a companion would record on ``flight``; ``include`` limits the message types written.

    ``bearing_hz`` > 0 adds JAMMER_BEARING of every jammer (component 158): the true bearing
    (σ 2° reported, no noise), except every ``reflection_every``-th one per jammer, 30° off.

    ``time_scale`` > 1 records a simulation run faster than real time: the tlog (wall) clock
    advances by t / time_scale while the vehicle's boot clock advances by t. ``wall_of`` (vehicle
    seconds -> wall seconds since boot, increasing) replaces that constant ratio, e.g. with a
    simulation that falls behind its speed-up on a loaded machine.
    """
    from uavdc.frames import LocalFrame

    want = set(include) if include is not None else None
    wall = wall_of if wall_of is not None else (lambda t: t / time_scale)

    def on(name: str) -> bool:
        return want is None or name in want

    b = TlogBuilder()
    t0, t1 = float(flight.t_s[0]), float(flight.t_s[-1])
    home = LocalFrame(Geodetic(mission.home.lat_deg, mission.home.lon_deg, mission.home.alt_m))
    origin_xyh = np.array([mission.start[0], mission.start[1], 0.0])
    origin = home.geodetic_from_mission(origin_xyh)

    def at(times: FloatArray) -> tuple[FloatArray, FloatArray]:
        p = np.stack([np.interp(times, flight.t_s, flight.p[:, k]) for k in range(3)], axis=1)
        idx = np.clip(np.searchsorted(flight.t_s, times, side="right") - 1, 0, len(flight.t_s) - 1)
        return p, flight.v[idx]

    if on("GPS_GLOBAL_ORIGIN"):
        b.add(boot_unix_s + wall(t0), mavlink.MAVLink_gps_global_origin_message(
            _i(origin.lat_deg * 1e7), _i(origin.lon_deg * 1e7), _i(origin.alt_m * 1e3),
            int(t0 * 1e6)))
    for t in np.arange(t0, t1, 1.0):
        u = boot_unix_s + wall(float(t))
        airborne = flight.t_takeoff_s <= t <= flight.t_landed_s
        if on("HEARTBEAT"):
            b.add(u, mavlink.MAVLink_heartbeat_message(
                mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4,
                (128 if airborne else 0) | mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6 << 16, 4, 3))
            b.add(u + 0.0001, mavlink.MAVLink_heartbeat_message(
                mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 4, 3),
                component=191)
    if on("EXTENDED_SYS_STATE"):
        for t in np.arange(t0, t1, 1.0 / ext_hz):
            air = flight.t_takeoff_s < t < flight.t_landed_s
            b.add(boot_unix_s + wall(float(t)) + 0.0002, mavlink.MAVLink_extended_sys_state_message(
                0, mavlink.MAV_LANDED_STATE_IN_AIR if air else mavlink.MAV_LANDED_STATE_ON_GROUND))
    tp = np.arange(t0, t1, 1.0 / pos_hz)
    p, v = at(tp)
    for t, q, w in zip(tp.tolist(), p, v, strict=True):
        ms = _i(t * 1e3)
        u = boot_unix_s + wall(t) + 0.0003
        ned = q - origin_xyh
        if on("LOCAL_POSITION_NED"):
            b.add(u, mavlink.MAVLink_local_position_ned_message(ms, ned[0], ned[1], -ned[2], w[0], w[1], -w[2]))
        if on("GLOBAL_POSITION_INT"):
            g = home.geodetic_from_mission(q)
            b.add(u + 0.00001, mavlink.MAVLink_global_position_int_message(
                ms, _i(g.lat_deg * 1e7), _i(g.lon_deg * 1e7), _i(g.alt_m * 1e3),
                _i(q[2] * 1e3), _i(w[0] * 100), _i(w[1] * 100), _i(-w[2] * 100), 0))
    if on("SET_POSITION_TARGET_LOCAL_NED"):
        ts = np.arange(t0, t1, 1.0 / setpoint_hz)
        ps, vs = at(ts)
        for t, q, w in zip(ts.tolist(), ps, vs, strict=True):
            ned = q - origin_xyh
            b.add(boot_unix_s + wall(t) + 0.0004, mavlink.MAVLink_set_position_target_local_ned_message(
                int(t * 1e3), 1, 1, mavlink.MAV_FRAME_LOCAL_NED, 2048, ned[0], ned[1], -ned[2], w[0], w[1], -w[2],
                0.0, 0.0, 0.0, 0.0, 0.0), component=191)
    if on("SENSOR_LINK") and mission.sensors:
        rate_fn = rate_fn or range_gated_rate(2.0 * mission.radio.min_rate_bps, 150.0)
        tl = np.arange(t0, t1, 1.0 / link_hz)
        pl, _ = at(tl)
        for k, s in enumerate(mission.sensors):
            rate = rate_fn(pl, np.asarray(s.position, dtype=float))
            bits = np.floor(np.concatenate([[0.0], np.cumsum(rate[:-1] / link_hz)]))
            for t, r, nbits in zip(tl.tolist(), rate.tolist(), bits.tolist(), strict=True):
                b.add(boot_unix_s + wall(t) + 0.0005, mavlink.MAVLink_sensor_link_message(
                    int(t * 1e6), k, 10.0 if r > 0 else -5.0, r, int(nbits), int(s.data_bits)), component=159)
    if bearing_hz > 0 and mission.sim is not None and mission.jammers:
        from companion.motion import jammers_xy

        tb = np.arange(t0, t1, 1.0 / bearing_hz)
        pb, _ = at(tb)
        for n, (t, q) in enumerate(zip(tb.tolist(), pb, strict=True)):
            truth = jammers_xy(mission, t)
            for j in range(len(mission.jammers)):
                az = math.degrees(math.atan2(truth[j, 1] - q[1], truth[j, 0] - q[0]))
                off = 30.0 if n % reflection_every == reflection_every - 1 else 0.0
                b.add(boot_unix_s + wall(t) + 0.0006, mavlink.MAVLink_jammer_bearing_message(
                    int(t * 1e6), j, (az + off) % 360.0, math.nan, 2.0, math.nan), component=158)
    return b


def planner_log(mission: Mission, flight: ScriptedFlight, *, every_s: float = 1.0, solve_ms: float = 3.0,
                corridor_radius_m: float = 100.0, jammer_offset_m: float = 20.0,
                horizon_s: float | None = None) -> list[dict[str, Any]]:
    """Replan records (``planner.jsonl``, docs/flight-record.md) along a scripted flight.

    Each record's path is the rest of the flight (or the next ``horizon_s``) at 1 s slots, its
    corridors are octagons around the sensors, and each jammer estimate is the truth offset north by ``jammer_offset_m``
    shrinking to zero over the flight (so the final error is known exactly).
    """
    from companion.motion import jammers_xy

    out: list[dict[str, Any]] = []
    t_a, t_b = flight.t_takeoff_s, flight.t_landed_s
    ang = np.linspace(0.0, 2.0 * np.pi, 9)[:-1]
    corridors = [[[s.position[0] + corridor_radius_m * math.cos(a), s.position[1] + corridor_radius_m * math.sin(a)]
                  for a in ang] for s in mission.sensors]
    for n, t in enumerate(np.arange(t_a, t_b, every_s).tolist()):
        ts = np.arange(t, t_b if horizon_s is None else min(t_b, t + horizon_s), 1.0)
        path = [[float(tt), *(float(np.interp(tt, flight.t_s, flight.p[:, k])) for k in range(3))] for tt in ts]
        frac = 1.0 - (t - t_a) / max(t_b - t_a, 1e-9)
        jams = []
        if mission.sim is not None and mission.jammers:
            truth = jammers_xy(mission, t)
            for j in range(len(mission.jammers)):
                jams.append({"id": j, "position": [float(truth[j, 0] + jammer_offset_m * frac), float(truth[j, 1])],
                             "cov": [[4.0, 0.0], [0.0, 4.0]]})
        out.append({"t_s": t, "solve_ms": solve_ms + 0.1 * (n % 7), "iterations": 3 + n % 4, "status": "converged",
                    "objective": 100.0, "initializer": mission.planner.initializer, "corridors": corridors,
                    "path": path, "jammers": jams})
    return out
