"""The jammer tracking of a flight, judged from its record: estimates against the truth, NEES, rejected bearings.

Two sources, both in the record:

* the planner log's ``jammers``: each replan's estimate (position predicted to the plan's start
  ``t_s`` and its 2×2 covariance, docs/flight-record.md), against the mission's ``sim`` truth at
  ``t_s``: the error the planner flew with, and its normalised estimation error squared
  NEES = eᵀ P⁻¹ e (2 degrees of freedom: 95 % of honest estimates lie in [0.05, 7.38]);
* the tlog's JAMMER_BEARING: every reading replayed, with the vehicle position at its stamp,
  through the companion's :class:`~companion.estimation.tracker.JammerTracker` (as in flight), so
  the readings the tracker rejected as outliers (outside its gate) are known; with the truth each
  bearing's error is known too (a reflection stands out).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from companion.estimation.tracker import JammerTracker
from companion.review.metrics import jammer_index
from companion.review.record import FlightRecord
from uavdc.mission import Mission

__all__ = ["NEES_95", "BearingReplay", "EstimateSeries", "estimate_series", "replay_bearings"]

FloatArray = NDArray[np.float64]
NEES_95 = (0.0506, 7.378)  # two-sided 95 % interval of a chi-square with 2 degrees of freedom


@dataclass(frozen=True, slots=True)
class EstimateSeries:
    """One jammer's estimates as the planner used them: time, error (m), 1σ of the largest axis (m), NEES."""

    jammer_id: str
    t_s: FloatArray
    error_m: FloatArray
    sigma_m: FloatArray
    nees: FloatArray

    @property
    def nees_inside_fraction(self) -> float:
        inside = (self.nees >= NEES_95[0]) & (self.nees <= NEES_95[1])
        return float(np.mean(inside)) if self.nees.size else math.nan


@dataclass(frozen=True, slots=True)
class BearingReplay:
    """Every JAMMER_BEARING of the tlog: time, jammer index, error against the truth (deg, NaN without a
    bearing or truth) and whether the tracker replay rejected it as an outlier."""

    t_s: FloatArray
    jammer: NDArray[np.int64]
    error_deg: FloatArray
    gated: NDArray[np.bool_]


def estimate_series(record: FlightRecord, mission: Mission) -> list[EstimateSeries]:
    """Per mission jammer, its planner-log estimates against ``mission.sim``'s truth (empty without either)."""
    if mission.sim is None or not mission.jammers:
        return []
    from companion.motion import jammers_xy

    ids = [j.id for j in mission.jammers]
    rows: dict[int, list[tuple[float, float, float, float]]] = {}
    for rec in record.planner:
        t = rec.get("t_s")
        if not isinstance(t, int | float) or not math.isfinite(t):
            continue
        for est in rec.get("jammers") or []:
            j = jammer_index(est.get("id"), ids) if isinstance(est, dict) else None
            if j is None:
                continue
            try:
                pos = np.asarray(est["position"], dtype=float)[:2]
                cov = np.asarray(est["cov"], dtype=float).reshape(2, 2)
            except (KeyError, TypeError, ValueError):
                continue
            if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(cov))):
                continue
            e = pos - jammers_xy(mission, float(t))[j]
            try:
                nees = float(e @ np.linalg.solve(cov, e))
            except np.linalg.LinAlgError:
                nees = math.inf
            sigma = math.sqrt(max(float(np.max(np.linalg.eigvalsh(0.5 * (cov + cov.T)))), 0.0))
            rows.setdefault(j, []).append((float(t), float(np.hypot(*e)), sigma, nees))
    out = []
    for j, pts in sorted(rows.items()):
        a = np.array(pts)
        out.append(EstimateSeries(ids[j], a[:, 0], a[:, 1], a[:, 2], a[:, 3]))
    return out


def replay_bearings(record: FlightRecord, mission: Mission) -> BearingReplay | None:
    """The record's JAMMER_BEARING through a fresh tracker; None without bearings or a vehicle track."""
    bearings = record.tlog.get("JAMMER_BEARING")
    track = record.track
    if bearings is None or track is None or not len(bearings) or not mission.jammers:
        return None
    t_b = bearings["time_usec"].astype(np.float64) * 1e-6
    order = np.argsort(t_b, kind="stable")
    pos = np.column_stack([np.interp(t_b, track.t_s, track.p[:, i]) for i in range(3)])
    tracker = JammerTracker(mission)
    truth_at = None
    if mission.sim is not None:
        from companion.motion import jammers_xy

        truth_at = jammers_xy
    n = len(order)
    gated = np.zeros(n, dtype=bool)
    error = np.full(n, math.nan)
    jam = np.zeros(n, dtype=np.int64)
    for i, k in enumerate(order):
        b = bearings[k]
        j = int(b["jammer_id"])
        jam[i] = j
        before = tracker.counters.gated
        tracker.update_bearing(float(t_b[k]), j, float(b["bearing_deg"]), float(b["stddev_deg"]), pos[k],
                               elevation_deg=float(b["elevation_deg"]), power_dbm=float(b["power_dbm"]),
                               source=int(b["_comp"]))  # fmt: skip
        gated[i] = tracker.counters.gated > before
        if truth_at is not None and 0 <= j < len(mission.jammers) and math.isfinite(float(b["bearing_deg"])):
            q = truth_at(mission, float(t_b[k]))[j]
            true_deg = math.degrees(math.atan2(q[1] - pos[k][1], q[0] - pos[k][0]))
            error[i] = (float(b["bearing_deg"]) - true_deg + 180.0) % 360.0 - 180.0
    return BearingReplay(t_b[order], jam, error, gated)
