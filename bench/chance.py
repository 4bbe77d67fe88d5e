"""Corridor margins against the tracker's uncertainty, closed loop: ``python -m bench.chance [--seeds N]``.

The planner cuts each SN's corridor against the jammer estimates inflated by a margin
(:func:`companion.runtime.jammers.margin_sigmas`): a fixed 1 σ of the estimate's position, or the
chance constraint of ``planner.corridor_confidence`` p (Φ⁻¹(p) σ: 1.645 σ for 95 %). Every rule is
flown on the same seeded missions (:mod:`bench.seeding`: other fading, bearing noise, payload bias
and jammer phases per seed) with the SITL's realistic direction finder, one Dask task per flight
(:mod:`bench.campaign`), and judged from its record:

* collection slots: every SENSOR_LINK sample of an SN still missing data while the vehicle was inside
  that SN's corridor of the plan adopted at the time (``planner.jsonl``, the tlog's track); the
  fraction below r_th as the SITL received it (``rate_bps`` 0: fading included), and the fraction
  whose expected rate (11) at the true jammers' positions (``sim.jammer_motion``) is below r_th: the
  corridor's own model, so only the estimate's error counts;
* the data shortfall (bits required but not collected) and the mission time, from ``summary.json``.

Writes ``OUT/chance.{json,md}`` and the rows to ``OUT/raw/chance.jsonl`` (``--resume`` continues).
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from bench.campaign.task import FlightTask, record_fields
from bench.flight import FlightRecord
from bench.runlog import Job, RunLog, add_run_options, pending
from bench.seeding import seeded
from uavdc.mission import Mission, load_mission, parse_mission

ROOT = Path(__file__).resolve().parent.parent
MISSIONS = ("paper-dynamic-jamming", "multi-sensor")
RULES: dict[str, float | None] = {"1sigma": None, "p95": 0.95}
DEFAULT_SPEEDUP = 10.0


def with_confidence(mission: Mission, confidence: float | None) -> Mission:
    doc = json.loads(mission.model_dump_json())
    doc["planner"]["corridor_confidence"] = confidence
    return parse_mission(doc)


def _inside(poly: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Points (N, 2) inside the convex polygon (M, 2) (either orientation)."""
    edges = np.roll(poly, -1, axis=0) - poly
    rel = xy[:, None, :] - poly[None, :, :]
    cross = edges[None, :, 0] * rel[:, :, 1] - edges[None, :, 1] * rel[:, :, 0]
    return np.all(cross >= -1e-9, axis=1) | np.all(cross <= 1e-9, axis=1)


def collection_slots(record_dir: Path, mission: Mission) -> dict[str, int]:
    """Collection slots of one record and how many were below r_th (received; expected at the true jammers)."""
    from companion.motion import jammers_xy
    from companion.planning.channel import Channel
    from companion.review.record import load_record

    rec = load_record(record_dir, mission=mission)
    out = {"slots": 0, "received_below": 0, "expected_below": 0}
    if rec.track is None:
        return out
    plans = sorted((p for p in rec.planner if p.get("adopted")), key=lambda p: float(p["t_s"]))
    starts = np.array([float(p["t_s"]) for p in plans])
    channel = Channel.from_mission(mission)
    r_th = mission.radio.min_rate_bps
    heights = np.array([j.height_m for j in mission.jammers])
    for s in rec.sensors:
        if not len(s.t_s) or not len(plans):
            continue
        which = np.searchsorted(starts, s.t_s, side="right") - 1
        p = np.column_stack([np.interp(s.t_s, rec.track.t_s, rec.track.p[:, i]) for i in range(3)])
        missing = s.bits_received < s.bits_required
        slot = np.zeros(len(s.t_s), dtype=bool)
        for k in np.unique(which[(which >= 0) & missing]):
            poly = next((np.asarray(c["polygon"], dtype=float) for c in plans[k]["corridors"]
                         if c["sensor_id"] == s.sensor_id and c.get("polygon")), None)
            if poly is None or len(poly) < 3:
                continue
            sel = np.nonzero((which == k) & missing)[0]
            slot[sel[_inside(poly, p[sel, :2])]] = True
        idx = np.nonzero(slot)[0]
        if not idx.size:
            continue
        out["slots"] += int(idx.size)
        out["received_below"] += int(np.sum(s.rate_bps[idx] <= 0.0))
        if mission.jammers:
            jam = np.stack([np.column_stack([jammers_xy(mission, float(t)), heights]) for t in s.t_s[idx]])
            expected = channel.rate_bps(p[idx], s.index, jam)
        else:
            expected = channel.rate_bps(p[idx], s.index, np.zeros((0, 3)))
        out["expected_below"] += int(np.sum(expected < r_th))
    return out


def finish(task: FlightTask, rec: FlightRecord) -> dict[str, Any]:
    """The row on the worker: the usual fields plus the record's collection slots."""
    fields = record_fields(task, rec)
    try:
        fields["slots"] = collection_slots(Path(task.out), parse_mission(json.loads(task.mission_json)))
    except Exception as exc:  # a record the analysis cannot read is reported in its row, not fatal
        fields["slots_error"] = f"{type(exc).__name__}: {exc}"
    return fields


def make_jobs(missions: Sequence[str], rules: Sequence[str], seeds: int, records: Path) -> list[Job]:
    jobs: list[Job] = []
    for name in missions:
        base = load_mission(ROOT / "missions" / f"{name}.json")
        for seed in range(1, seeds + 1):
            for rule in rules:
                jobs.append(Job(key=f"{name}/{rule}/s{seed}", mission=with_confidence(seeded(base, seed), RULES[rule]),
                                out=records / name / rule / f"s{seed}",
                                meta={"mission": name, "rule": rule, "seed": seed}))  # fmt: skip
    return jobs


def _row_numbers(row: Mapping[str, Any]) -> dict[str, float] | None:
    summary, slots = row.get("summary"), row.get("slots")
    if not summary or not slots:
        return None
    short = sum(max(float(s["bits_required"]) - float(s["bits_collected"]), 0.0) for s in summary["sensors"])
    required = sum(float(s["bits_required"]) for s in summary["sensors"])
    return {"completed": float(bool(summary.get("completed"))), "short_frac": short / required if required else 0.0,
            "mission_time_s": float(summary.get("mission_time_s") or math.nan),
            **{k: float(v) for k, v in slots.items()}}


def table(rows: Sequence[Mapping[str, Any]]) -> tuple[list[dict[str, Any]], str]:
    cells: list[dict[str, Any]] = []
    for name in MISSIONS:
        for rule in RULES:
            nums = [n for r in rows if r["meta"]["mission"] == name and r["meta"]["rule"] == rule
                    if (n := _row_numbers(r)) is not None]  # fmt: skip
            if not nums:
                continue
            slots = sum(n["slots"] for n in nums)
            times = np.array([n["mission_time_s"] for n in nums])
            cells.append({
                "mission": name, "rule": rule, "flights": len(nums),
                "completed": int(sum(n["completed"] for n in nums)),
                "slots": int(slots),
                "received_below_frac": sum(n["received_below"] for n in nums) / slots if slots else math.nan,
                "expected_below_frac": sum(n["expected_below"] for n in nums) / slots if slots else math.nan,
                "short_frac_mean": float(np.mean([n["short_frac"] for n in nums])),
                "flights_short": int(sum(n["short_frac"] > 0 for n in nums)),
                "mission_time_s": {"median": float(np.nanmedian(times)), "p90": float(np.nanpercentile(times, 90))},
            })
    lines = ["| mission | margin | flights (completed) | collection slots | below r_th received / expected at the "
             "true jammers | flights short of data, mean shortfall | mission time median / p90 [s] |",
             "|---|---|---|---|---|---|---|"]
    for c in cells:
        label = "1 σ (fixed)" if c["rule"] == "1sigma" else f"chance {c['rule'][1:]} %"
        lines.append(f"| {c['mission']} | {label} | {c['flights']} ({c['completed']}) | {c['slots']} | "
                     f"{100 * c['received_below_frac']:.1f} % / {100 * c['expected_below_frac']:.1f} % | "
                     f"{c['flights_short']}, {100 * c['short_frac_mean']:.1f} % | "
                     f"{c['mission_time_s']['median']:.0f} / {c['mission_time_s']['p90']:.0f} |")
    return cells, "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.chance", description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=50, help="seeds per mission and rule (default 50)")
    ap.add_argument("--missions", default=",".join(MISSIONS), help="comma-separated subset of " + ",".join(MISSIONS))
    add_run_options(ap, records="chance", planners=("cfc",), default_speedup=DEFAULT_SPEEDUP)
    args = ap.parse_args(argv)
    missions = [m for m in args.missions.split(",") if m]
    if args.seeds < 1 or not missions or any(m not in MISSIONS for m in missions):
        ap.error(f"--seeds must be >= 1; --missions takes {', '.join(MISSIONS)}")
    from bench.campaign import CampaignError, cluster_spec, fly_campaign

    records = (args.records or args.out / "records" / "chance").absolute()
    log = RunLog(args.out / "raw" / "chance.jsonl")
    t0 = time.perf_counter()
    try:
        if not args.report_only:
            todo, before = pending(make_jobs(missions, list(RULES), args.seeds, records), log, resume=args.resume)
            fly_campaign(todo, log, cluster_spec(args), speedup=args.speedup, before=before, finish=finish)
    except CampaignError as exc:
        print(f"python -m bench.chance: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print(f"interrupted; the rows so far are in {log.path} (--resume continues)", file=sys.stderr)
        return 130
    cells, md = table(log.rows())
    config = {"command": "python -m bench.chance " + " ".join(sys.argv[1:] if argv is None else argv),
              "speedup": args.speedup, "machine": platform.platform(), "wall_s": round(time.perf_counter() - t0, 1)}
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "chance.json").write_text(json.dumps({"config": config, "cells": cells}, indent=1, allow_nan=True))
    (args.out / "chance.md").write_text(md)
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
