"""Robustness set, closed-loop: ``python -m bench.robustness [--scenarios N] [--planners cfc,astar,dwa]``.

Flies ``--scenarios`` seeded random missions (:mod:`bench.scenarios`: SN, obstacle and jammer
placement, moving and sweeping jammers, towers taller than h_max, a jammer parked on an SN,
2–5° bearing noise) with each planner and judges every flight against the scenario's ground truth
(:mod:`bench.judge`). Rows go to ``bench/results/raw/robustness.jsonl`` as flights end
(``--resume`` continues, ``--report-only`` rebuilds the tables). Writes
``bench/results/robustness.json`` and ``robustness.md``: success rate, clearance violations and
data shortfall per planner, success per kind, and every failure grouped by reason with its record
(``companion simulate RECORD/mission.json`` replays it).
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from bench.flight import fly, with_overrides
from bench.judge import Verdict, group_failures, judge, starvation_signs
from bench.runlog import Job, RunLog, add_run_options, chosen_planners, run_jobs
from bench.scenarios import KINDS, scenarios

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "bench" / "results"
PLANNERS = ("cfc", "astar", "dwa")
DEFAULT_SPEEDUP = 5.0


def make_jobs(planners: Sequence[str], n: int, records: Path) -> list[Job]:
    scs = scenarios(n)
    jobs = []
    for planner in planners:
        for sc in scs:
            jobs.append(Job(key=f"{planner}/{sc.name}", mission=with_overrides(sc.mission, planner=planner),
                            out=records / planner / sc.name,
                            meta={"planner": planner, "scenario": sc.name, "seed": sc.seed, "kind": sc.kind,
                                  "expected": {e.id: e.servable for e in sc.expected},
                                  "servable_fraction": {e.id: round(e.servable_fraction, 3) for e in sc.expected}}))
    return jobs


def _verdict(row: Mapping[str, Any]) -> Verdict:
    return judge(row.get("summary"), row.get("error"), (row.get("meta") or {}).get("expected") or {})


def describe(row: Mapping[str, Any]) -> str:
    v = _verdict(row)
    return "success" if v.success else "FAIL: " + "; ".join(f.category for f in v.failures)


def refly_starved(row: Mapping[str, Any]) -> bool:
    """Fly again: starved or summary-less, and not flown again already."""
    bad = row.get("summary") is None or bool(starvation_signs(row.get("summary")))
    return bad and not row.get("previous")


def _fly_one(speedup: float) -> Any:
    def run(job: Job) -> dict[str, Any]:
        rec = fly(job.mission, job.out, speedup=speedup)
        return {"summary": rec.summary, "error": rec.error, "wall_s": rec.wall_s, "out": str(rec.out),
                "speedup": speedup}

    return run


def planner_stats(rows: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    verdicts = [(str(r["meta"]["scenario"]), _verdict(r)) for r in rows]
    starved = {str(r["meta"]["scenario"]): starvation_signs(r.get("summary")) for r in rows}
    n = len(verdicts)
    ok = sum(v.success for _, v in verdicts)
    short = [v for _, v in verdicts if v.shortfall_bits > 0]
    by_kind: dict[str, list[int]] = {}
    for r, (_, v) in zip(rows, verdicts, strict=True):
        by_kind.setdefault(str(r["meta"]["kind"]), []).append(int(v.success))
    return {
        "scenarios": n, "success": ok, "success_rate": ok / n if n else None,
        "clearance_violations": sum(v.clearance_violated for _, v in verdicts),
        "shortfall_flights": len(short), "shortfall_kbit": sum(v.shortfall_bits for v in short) / 1e3,
        "by_kind": {k: {"success": sum(x), "scenarios": len(x)} for k, x in sorted(by_kind.items())},
        "starved_flights": sorted(k for k, v in starved.items() if v),
        "failures": {cat: [{**i, "starvation": starved.get(i["scenario"], [])} for i in items]
                     for cat, items in group_failures([(k, v) for k, v in verdicts if not v.success]).items()},
    }


def report(rows: Sequence[Mapping[str, Any]], *, config: Mapping[str, Any], out: Path) -> str:
    by_planner: dict[str, list[Mapping[str, Any]]] = {}
    for r in sorted(rows, key=lambda r: (r["meta"]["seed"], r["meta"]["planner"])):
        by_planner.setdefault(str(r["meta"]["planner"]), []).append(r)
    planners = [p for p in PLANNERS if p in by_planner]
    stats = {p: planner_stats(by_planner[p]) for p in planners}
    out_of = {r["key"]: r.get("out") for r in rows}
    md = [f"# Robustness set ({config.get('scenarios')} scenarios, speedup {config.get('speedup'):g})\n",
          "Success = landed at the goal, eq. 44 never violated, every ground-truth-servable SN collected in "
          "full, every ground-truth-unservable SN reported unservable.\n",
          "| planner | scenarios | success | success rate | clearance violations | flights with data shortfall "
          "| kbit short |", "|---|---|---|---|---|---|---|"]
    for p in planners:
        s = stats[p]
        rate = f"{100 * s['success_rate']:.0f}%" if s["success_rate"] is not None else "–"
        md.append(f"| {p} | {s['scenarios']} | {s['success']} | {rate} | {s['clearance_violations']} | "
                  f"{s['shortfall_flights']} | {s['shortfall_kbit']:.1f} |")
    for p in planners:
        if stats[p]["starved_flights"]:
            md.append(f"\n{p}: {len(stats[p]['starved_flights'])} flight(s) show telemetry/setpoint loss on "
                      "loopback (the loaded machine was too slow): "
                      + ", ".join(f"`{k}`" for k in stats[p]["starved_flights"]))
    md += ["\n## Success per kind\n", "| kind | " + " | ".join(planners) + " |", "|---|" + "---|" * len(planners)]
    for k in KINDS:
        cols = []
        for p in planners:
            bk = stats[p]["by_kind"].get(k)
            cols.append(f"{bk['success']}/{bk['scenarios']}" if bk else "–")
        md.append(f"| {k} | " + " | ".join(cols) + " |")
    md.append("\n## Failures by reason\n")
    for p in planners:
        md.append(f"### {p}\n")
        groups = stats[p]["failures"]
        if not groups:
            md.append("none\n")
        for cat, items in groups.items():
            md.append(f"**{cat}** ({len(items)})\n")
            md += [f"- `{i['scenario']}`: {i['detail']}"
                   + (f" [machine starvation: {'; '.join(i['starvation'][:2])}]" if i["starvation"] else "")
                   + f" (record `{out_of.get(f'{p}/' + i['scenario'])}`)" for i in items]
            md.append("")
    text = "\n".join(md) + "\n"
    doc = {"config": dict(config), "planners": stats,
           "flights": [{"key": r["key"], **{k: v for k, v in r["meta"].items()}, "out": r.get("out"),
                        "wall_s": r.get("wall_s"), "error": r.get("error"),
                        "outcome": (r.get("summary") or {}).get("outcome"),
                        "final_phase": (r.get("summary") or {}).get("final_phase"),
                        "mission_time_s": (r.get("summary") or {}).get("mission_time_s"),
                        "min_clearance_m": (r.get("summary") or {}).get("min_clearance_m"),
                        "sensors": (r.get("summary") or {}).get("sensors"),
                        "verdict": _verdict(r).as_dict()} for r in sorted(rows, key=lambda r: r["key"])]}
    out.mkdir(parents=True, exist_ok=True)
    (out / "robustness.json").write_text(json.dumps(doc, indent=2, allow_nan=False, default=str) + "\n")
    (out / "robustness.md").write_text(text)
    return text


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.robustness", description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", type=int, default=50, help="number of random scenarios (default 50)")
    add_run_options(ap, records="robustness", planners=PLANNERS, default_speedup=DEFAULT_SPEEDUP, results=RESULTS)
    args = ap.parse_args(argv)
    planners = chosen_planners(args.planners, PLANNERS)
    if planners is None or args.scenarios < 1:
        ap.error("--planners takes cfc, astar, dwa; --scenarios must be >= 1")
    records = args.records or args.out / "records" / "robustness"
    log = RunLog(args.out / "raw" / "robustness.jsonl")
    t0 = time.perf_counter()
    if args.report_only:
        rows = log.rows()
    else:
        jobs = make_jobs(planners, args.scenarios, records)
        rows = run_jobs(jobs, log, _fly_one(args.speedup), resume=args.resume, describe=describe,
                        again=refly_starved if args.refly_starved else None)
    config = {"scenarios": len({r["meta"]["scenario"] for r in rows}), "speedup": args.speedup,
              "planners": sorted({r["meta"]["planner"] for r in rows}, key=PLANNERS.index),
              "command": "python -m bench.robustness " + " ".join(sys.argv[1:] if argv is None else argv),
              "machine": platform.platform(), "wall_s": round(time.perf_counter() - t0, 1)}
    print(report(rows, config=config, out=args.out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
