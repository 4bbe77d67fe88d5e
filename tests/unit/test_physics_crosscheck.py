"""The simulator's physics and the companion's models, written apart, agree to 1e-9 relative.

The SITL grades the companion with its own channel, jammer motions and bearing geometry
(:mod:`sitl.physics`); the companion plans and tracks with its own. On seeded random
geometries (several SNs and jammers, heights, powers, path-loss exponents, reference gains,
carriers, Rician K factors, uncertainty radii) and every motion type and repeat mode, both
sides must describe the same world:

* received powers (4), expected interference, expected SINR (7), faded SINR (6) with the
  same fading gains, the rate (11) and the rate counted only above r_th, (26j)/(27);
* the worst case over each jammer's uncertainty disc (the corridor's SINR) against the SITL's
  SINR with every jammer placed at the point of its disc nearest the vehicle;
* the jamming-free range d_max: the SITL's rate there is r_th;
* jammer positions over time (``static``, ``waypoints`` none/loop/pingpong, ``circle``);
* azimuth, elevation and received power of the bearing payload against the tracker's
  measurement models.

Here, and only here, both sides are imported.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from companion.estimation.ekf import bearing_innovation, elevation_innovation, power_innovation
from companion.motion import jammer_xy, jammers_xy
from companion.planning.channel import Channel
from companion.planning.corridor import worst_case_sinr
from sitl.bearing import DirectionFinder
from sitl.jammers import JammerTruth
from sitl.physics.channel import RadioChannel, reference_gain
from sitl.physics.fading import k_factor_linear, rician_power_gain
from sitl.physics.jammer_motion import motion_xy
from uavdc.mission import Mission, parse_mission

ROOT = Path(__file__).resolve().parents[2]
SEED = 20230412
N_MISSIONS = 150
N_POINTS = 12  # random vehicle positions per mission, plus the special ones of _points
N_TIMES = 60  # times per jammer motion
TOLERANCE = 1e-9

FloatArray = np.ndarray


# -- random worlds ------------------------------------------------------------------------


def _motion(rng: np.random.Generator) -> dict[str, Any]:
    kind = rng.choice(["static", "waypoints", "waypoints", "waypoints", "circle"])
    if kind == "static":
        return {"type": "static", "position": rng.uniform(-800.0, 800.0, 2).tolist()}
    if kind == "circle":
        return {"type": "circle", "center": rng.uniform(-500.0, 500.0, 2).tolist(),
                "radius_m": float(rng.uniform(1.0, 200.0)), "period_s": float(rng.uniform(0.5, 300.0)),
                "phase_deg": float(rng.uniform(-720.0, 720.0))}  # fmt: skip
    repeat = str(rng.choice(["none", "loop", "pingpong"]))
    n = int(rng.integers(1 if repeat == "none" else 2, 7))
    times = np.cumsum(rng.uniform(0.1, 40.0, n)) - (0.0 if rng.random() < 0.5 else rng.uniform(0.0, 0.1))
    points = [[float(max(t, 0.0)), *rng.uniform(-600.0, 600.0, 2).tolist()] for t in times]
    if n > 2 and rng.random() < 0.3:
        points[-1][1:] = points[0][1:]  # a closed loop, as a file may write it
    return {"type": "waypoints", "points": points, "repeat": repeat}


def _mission(rng: np.random.Generator, index: int) -> Mission:
    raw = json.loads((ROOT / "missions" / "paper-dynamic-jamming.json").read_text())
    n_sensors, n_jammers = int(rng.integers(1, 7)), int(rng.integers(0, 6))
    raw["name"] = f"crosscheck-{index}"
    raw["obstacles"] = []
    raw["radio"] = {
        "bandwidth_hz": float(10.0 ** rng.uniform(3.0, 6.0)),
        "noise_psd_dbm_hz": float(rng.uniform(-180.0, -150.0)),
        "path_loss_exponent": float(rng.uniform(1.5, 4.0)),
        "carrier_hz": float(10.0 ** rng.uniform(8.5, 10.0)),
        "ref_gain_db": None if rng.random() < 0.5 else float(rng.uniform(-60.0, -20.0)),
        "rician_k_db": float(rng.uniform(-10.0, 30.0)),
        "min_rate_bps": float(10.0 ** rng.uniform(2.0, 4.0)),
    }
    raw["sensors"] = [{"id": f"sn{i}", "position": [*rng.uniform(-500.0, 500.0, 2).tolist(), 0.0],
                       "tx_power_mw": float(10.0 ** rng.uniform(0.0, 3.5)), "data_bits": 1000}
                      for i in range(n_sensors)]  # fmt: skip
    raw["jammers"] = [{"id": f"j{i}", "tx_power_mw": float(10.0 ** rng.uniform(1.0, 4.5)),
                       "height_m": float(rng.choice([0.0, rng.uniform(0.0, 150.0)])), "prior": None}
                      for i in range(n_jammers)]  # fmt: skip
    raw["sim"]["jammer_motion"] = {f"j{i}": _motion(rng) for i in range(n_jammers)}
    return parse_mission(raw)


def _points(rng: np.random.Generator, m: Mission, jam: FloatArray) -> FloatArray:
    """Random vehicle positions, plus the clamped near field: on an SN, 0.5 m above one, 0.3 m from a jammer."""
    pts = [np.array([*rng.uniform(-700.0, 700.0, 2), rng.uniform(0.0, 200.0)]) for _ in range(N_POINTS)]
    sn = np.asarray(m.sensors[int(rng.integers(len(m.sensors)))].position, dtype=float)
    pts += [sn.copy(), sn + np.array([0.0, 0.0, 0.5]), sn + np.array([*rng.uniform(-30.0, 30.0, 2), 10.0])]
    if jam.shape[0]:
        pts.append(jam[int(rng.integers(jam.shape[0]))] + np.array([0.3, 0.0, 0.0]))
    return np.array(pts)


@cache
def _worlds() -> tuple[tuple[Mission, float, FloatArray, FloatArray], ...]:
    """(mission, t, true jammers (J, 3) at t, vehicle points (N, 3)) of every random case."""
    rng = np.random.default_rng(SEED)
    out = []
    for i in range(N_MISSIONS):
        m = _mission(rng, i)
        t = float(rng.uniform(0.0, 200.0))
        jam = JammerTruth(m).position_xyh(t)
        out.append((m, t, jam, _points(rng, m, jam)))
    return tuple(out)


# -- differences --------------------------------------------------------------------------


class _Worst:
    """The largest relative difference per quantity, and how many values were compared."""

    def __init__(self) -> None:
        self.worst: dict[str, float] = {}
        self.count: dict[str, int] = {}

    def add(self, name: str, ours: Any, theirs: Any, *, floor: float = 0.0) -> None:
        """|a − b| / max(|a|, |b|, floor); ``floor`` > 0 for quantities that may be 0 (positions, angles)."""
        a = np.asarray(ours, dtype=float).ravel()
        b = np.asarray(theirs, dtype=float).ravel()
        assert a.shape == b.shape, name
        scale = np.maximum(np.maximum(np.abs(a), np.abs(b)), floor)
        diff = np.abs(a - b)
        rel = np.divide(diff, scale, out=np.zeros_like(diff), where=scale > 0)
        self.worst[name] = max(self.worst.get(name, 0.0), float(rel.max(initial=0.0)))
        self.count[name] = self.count.get(name, 0) + int(a.size)


def _wrap_pi(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def _worst_case_jammers(p: FloatArray, jam: FloatArray, radius: FloatArray) -> FloatArray:
    """Each jammer moved within its disc to the point horizontally nearest ``p``, at its height."""
    out = jam.copy()
    for j in range(jam.shape[0]):
        offset = p[:2] - jam[j, :2]
        dist = float(np.hypot(*offset))
        out[j, :2] = p[:2] if dist <= radius[j] else jam[j, :2] + offset * (radius[j] / dist)
    return out


def channel_differences() -> _Worst:
    w = _Worst()
    rng = np.random.default_rng(SEED + 1)
    for m, _, jam, pts in _worlds():
        theirs, ours = Channel.from_mission(m), RadioChannel.from_mission(m)
        w.add("mu0 (4)", reference_gain(m.radio), theirs.mu0)
        w.add("noise power σ²B", ours.noise_w, theirs.noise_w)
        n, k_lin = pts.shape[0], k_factor_linear(m.radio.rician_k_db)
        radius = rng.uniform(0.0, 80.0, jam.shape[0])
        # The SITL, one vehicle position at a time (as it samples); the companion, vectorised over positions.
        signal = np.array([ours.sensor_powers_w(p) for p in pts])  # (N, K)
        interference = np.array([ours.jammer_powers_w(p, jam) for p in pts]).reshape(n, -1)  # (N, J)
        w.add("expected interference, per jammer", interference, theirs.jamming_w(pts, jam))
        for k in range(ours.n_sensors):
            g_s, g_j = rician_power_gain(k_lin, rng, n), rician_power_gain(k_lin, rng, (n, jam.shape[0]))
            sinr = np.array([ours.sinr(signal[i, k], interference[i]) for i in range(n)])
            faded = np.array([ours.sinr(signal[i, k] * g_s[i], interference[i] * g_j[i]) for i in range(n)])
            worst = np.array([ours.expected_sinr(p, k, _worst_case_jammers(p, jam, radius)) for p in pts])
            w.add("received SN power (4)", signal[:, k], theirs.signal_w(pts, k))
            w.add("expected SINR (7)", sinr, theirs.sinr(pts, k, jam))
            w.add("expected SINR, one call", [ours.expected_sinr(p, k, jam) for p in pts], sinr)
            w.add("expected rate (11)", [ours.rate_bps(x) for x in sinr], theirs.rate_bps(pts, k, jam))
            w.add("rate above r_th (26j)", [ours.delivered_rate_bps(x) for x in sinr],
                  theirs.effective_rate_bps(pts, k, jam))  # fmt: skip
            w.add("faded SINR (6)", faded, theirs.sinr(pts, k, jam, signal_gain=g_s, jammer_gain=g_j))
            w.add("worst-case SINR over the jammer discs", worst, worst_case_sinr(theirs, k, pts, jam, radius))
            w.add("expected SINR, corridor form", sinr, worst_case_sinr(theirs, k, pts, jam))
            d_max = theirs.d_max(k)
            if d_max >= 1.0:  # the far field: (4) is not used closer than 1 m
                above = np.array([*m.sensors[k].position[:2], d_max])
                w.add("rate at d_max is r_th", ours.rate_bps(ours.expected_sinr(above, k, np.zeros((0, 3)))),
                      m.radio.min_rate_bps)  # fmt: skip
    return w


def motion_differences() -> _Worst:
    w = _Worst()
    rng = np.random.default_rng(SEED + 2)
    for m, _, _, _ in _worlds():
        assert m.sim is not None
        for motion in m.sim.jammer_motion.values():
            times = [*rng.uniform(-10.0, 1000.0, N_TIMES), 0.0, 1e4 + 0.37]
            if motion.type == "waypoints":
                times += [p[0] for p in motion.points]  # on the waypoints, and the turns of loop/pingpong
                span = motion.points[-1][0] - motion.points[0][0]
                times += [motion.points[0][0] + n * span for n in range(1, 5)]
            elif motion.type == "circle":
                times += [n * motion.period_s / 4.0 for n in range(9)]
            name = f"jammer position, {motion.type}" + (f" {motion.repeat}" if motion.type == "waypoints" else "")
            for t in times:
                w.add(name, motion_xy(motion, float(t)), jammer_xy(motion, float(t)), floor=1.0)
        for t in rng.uniform(0.0, 500.0, 5):
            w.add("jammer positions of a mission", JammerTruth(m).position_xy(float(t)), jammers_xy(m, float(t)),
                  floor=1.0)  # fmt: skip
    return w


def bearing_differences() -> _Worst:
    w = _Worst()
    rng = np.random.default_rng(SEED + 3)
    for m, _, jam, pts in _worlds():
        if not jam.shape[0]:
            continue
        sensor = DirectionFinder.exact(RadioChannel.from_mission(m), 0.0, rng)  # noise-free: the geometry itself
        alpha = m.radio.path_loss_exponent
        for p in pts:
            for s in sensor.measure(p, jam):
                q = jam[s.jammer_id]
                state = np.array([q[0], q[1], 0.0, 0.0])
                horizontal, dist = float(np.hypot(*(q[:2] - p[:2]))), float(np.linalg.norm(q - p))
                if horizontal < 1.5:
                    continue  # overhead: the tracker takes no bearing there (its min_range_m)
                az = bearing_innovation(state, 0.0, 1.0, p[:2], 1.0)
                el = elevation_innovation(state, 0.0, 1.0, p, float(q[2]), 1.0)
                assert az is not None and el is not None
                w.add("azimuth", _wrap_pi(math.radians(s.bearing_deg) + az.nu), 0.0, floor=1.0)
                w.add("elevation", math.radians(s.elevation_deg), -el.nu, floor=1.0)
                if dist >= 1.5:  # the far field, where (4) holds
                    ref_dbm = 10.0 * math.log10(m.jammers[s.jammer_id].tx_power_mw * m.radio.mu0)
                    pw = power_innovation(state, s.power_dbm, 1.0, p, float(q[2]), ref_dbm, alpha, 1.0)
                    assert pw is not None
                    w.add("received jammer power, dBm", s.power_dbm, s.power_dbm - pw.nu, floor=1.0)
    return w


# -- tests ----------------------------------------------------------------------------------


CHECKS: dict[str, Callable[[], _Worst]] = {
    "channel": channel_differences,
    "motion": motion_differences,
    "bearing": bearing_differences,
}


@pytest.mark.parametrize("check", sorted(CHECKS))
def test_sitl_and_companion_agree(check: str) -> None:
    w = CHECKS[check]()
    assert w.count and min(w.count.values()) > 0
    bad = {name: worst for name, worst in w.worst.items() if not worst <= TOLERANCE}
    assert bad == {}, f"relative differences above {TOLERANCE:g}: {bad}"


def test_the_random_worlds_cover_what_they_claim() -> None:
    worlds = _worlds()
    sensors = {len(m.sensors) for m, *_ in worlds}
    jammers = {len(m.jammers) for m, *_ in worlds}
    assert sensors >= {1, 2, 6} and jammers >= {0, 1, 5}
    assert {m.radio.ref_gain_db is None for m, *_ in worlds} == {True, False}
    kinds = set()
    for m, *_ in worlds:
        assert m.sim is not None
        kinds |= {(mo.type, getattr(mo, "repeat", "")) for mo in m.sim.jammer_motion.values()}
    assert kinds == {("static", ""), ("circle", ""), ("waypoints", "none"), ("waypoints", "loop"),
                     ("waypoints", "pingpong")}  # fmt: skip
    delivered = [Channel.from_mission(m).effective_rate_bps(pts, k, jam) for m, _, jam, pts in worlds
                 for k in range(len(m.sensors))]  # fmt: skip
    share = float(np.mean(np.concatenate(delivered) > 0.0))
    assert 0.1 < share < 0.9, share  # both sides of r_th are compared
