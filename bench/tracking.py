"""Jammer-tracking accuracy, replayed from flight records: ``python -m bench.tracking DIR [DIR ...]``.

Each record's JAMMER_BEARING messages are fed, in order and with the vehicle
position at their time stamp, through :class:`~companion.estimation.tracker.JammerTracker`
(the companion's tracker, default configuration unless a variant is named), and the
horizontal error of every jammer's estimate is measured against the mission's
ground truth (``sim.jammer_motion``, :mod:`companion.motion`) once per second.
Prints, per record and jammer, the error at the end and the median and p90 over
the flight; writes ``bench/results/tracking.json``.
"""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from companion.estimation.config import TrackerConfig
from companion.estimation.tracker import JammerTracker
from companion.motion import jammers_xy
from companion.review.record import load_record
from uavdc.mission import Mission, load_mission

__all__ = ["replay_tracking"]

RESULTS = Path(__file__).resolve().parent / "results" / "tracking.json"


def replay_tracking(record_dir: Path, mission: Mission, config: TrackerConfig | None = None) -> dict[str, Any]:
    """Errors (m) per jammer of a tracker replayed over one record's bearings."""
    rec = load_record(record_dir, mission=mission)
    if rec.track is None:
        raise ValueError(f"{record_dir}: no vehicle track in the log")
    bearings = rec.tlog.get("JAMMER_BEARING")
    if bearings is None:
        raise ValueError(f"{record_dir}: no JAMMER_BEARING in the log")
    t_b = bearings["time_usec"].astype(np.float64) * 1e-6
    order = np.argsort(t_b, kind="stable")
    tr = rec.track
    pos = np.column_stack([np.interp(t_b, tr.t_s, tr.p[:, i]) for i in range(3)])
    tracker = JammerTracker(mission, config=config)
    ids = [j.id for j in mission.jammers]
    errors: dict[str, list[float]] = {i: [] for i in ids}
    times: list[float] = []
    next_t = math.ceil(float(t_b[order[0]])) if len(order) else 0.0
    for k in order:
        t = float(t_b[k])
        while t >= next_t:
            err = tracker.error_m(next_t, jammers_xy(mission, next_t))
            times.append(next_t)
            for i, e in zip(ids, err, strict=True):
                errors[i].append(float(e))
            next_t += 1.0
        b = bearings[k]
        tracker.update_bearing(t, int(b["jammer_id"]), float(b["bearing_deg"]), float(b["stddev_deg"]), pos[k],
                               elevation_deg=float(b["elevation_deg"]), power_dbm=float(b["power_dbm"]),
                               source=int(b["_comp"]))  # fmt: skip
    t_end = float(t_b[order[-1]])
    final = tracker.error_m(t_end, jammers_xy(mission, t_end))
    out: dict[str, Any] = {"record": str(record_dir), "t_end_s": t_end, "jammers": {}}
    for i, e_end in zip(ids, final, strict=True):
        e = np.array([x for x in errors[i] if math.isfinite(x)])
        out["jammers"][i] = {
            "final_m": float(e_end),
            "median_m": float(np.median(e)) if e.size else math.nan,
            "p90_m": float(np.percentile(e, 90)) if e.size else math.nan,
        }
    out["series"] = {"t_s": times, **errors}
    return out


def _variant(name: str) -> TrackerConfig:
    base = TrackerConfig()
    if name == "default":
        return base
    key, _, value = name.partition("=")
    if not hasattr(base, key):
        raise SystemExit(f"unknown TrackerConfig field in variant '{name}'")
    kind = type(getattr(base, key))
    return replace(base, **{key: kind(value) if kind is not bool else value.lower() in ("1", "true", "yes")})


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.tracking", description=__doc__.splitlines()[0])
    ap.add_argument("records", nargs="+", type=Path, help="flight record directories (with mission.json or --mission)")
    ap.add_argument("--mission", type=Path, default=None, help="mission file (default: DIR/mission.json)")
    ap.add_argument("--variant", action="append", default=None,
                    help="TrackerConfig override FIELD=VALUE (repeatable; each is a separate replay)")
    ap.add_argument("--out", type=Path, default=RESULTS)
    args = ap.parse_args(argv)
    variants = ["default", *(args.variant or [])]
    rows = []
    print(f"{'record':<28} {'variant':<24} {'jammer':<6} {'final m':>8} {'median m':>9} {'p90 m':>7}")
    for d in args.records:
        mission = load_mission(args.mission or d / "mission.json")
        for v in variants:
            res = replay_tracking(d, mission, _variant(v))
            res["variant"] = v
            rows.append({k: res[k] for k in ("record", "variant", "t_end_s", "jammers")})
            for j, e in res["jammers"].items():
                print(f"{d.name:<28} {v:<24} {j:<6} {e['final_m']:8.1f} {e['median_m']:9.1f} {e['p90_m']:7.1f}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"runs": rows}, indent=2, allow_nan=True) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
