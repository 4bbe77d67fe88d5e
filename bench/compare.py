"""The paper's comparison, closed-loop: ``python -m bench.compare [--seeds N] [--speedup K] [--resume]``.

Flies the three environments (missions/paper-no-jamming, -static-jamming, -dynamic-jamming) with
each planner (cfc, astar, dwa) and the data sweep (missions/paper-data-0, -100k, -500k, -1m) with
CFC, ``--seeds`` seeds each (seed s: other fading, bearing noise and jammer phases, see
:mod:`bench.seeding`; seed 0 is the file as it is). Every flight is a full SITL + companion run
(``companion simulate``), one Dask task each (:mod:`bench.campaign`: ``--workers N`` locally,
``--scheduler URL`` on a cluster); its row is appended to ``OUT/raw/compare.jsonl`` as it ends, so
``--resume`` continues an interrupted run and ``--report-only`` rebuilds the tables from it. A flight
without a summary or with a starved machine's signs is flown once more.

Writes ``OUT/compare.json`` (cells with mean ± std, the paper's claims with verdicts, every
flight), ``OUT/compare.md`` (the same as markdown tables) and overlay figures of seed 0
(``companion review --compare``) under ``OUT/figures/`` (from records the client can read).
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

from bench.claims import DATA_MISSIONS, ENVIRONMENTS, Claim, check_claims
from bench.flight import with_overrides
from bench.judge import row_starvation, row_timing
from bench.oracle import oracle_markdown, oracle_transits
from bench.runlog import Job, RunLog, add_run_options, chosen_planners, pending
from bench.seeding import seeded
from bench.stats import CellStats, aggregate, flight_metrics, markdown_table, md_cell, timing_markdown, timing_summary
from uavdc.errors import UavdcError
from uavdc.mission import load_mission

ROOT = Path(__file__).resolve().parent.parent
PLANNERS = ("cfc", "astar", "dwa")
DEFAULT_SPEEDUP = 5.0


def cells_plan(planners: Sequence[str]) -> list[tuple[str, str]]:
    """(mission name, planner) of every cell: environments × planners, then the data sweep with CFC."""
    cells = [(m, p) for m in ENVIRONMENTS.values() for p in planners]
    if "cfc" in planners:
        cells += [(m, "cfc") for m in DATA_MISSIONS]
    return cells


def make_jobs(planners: Sequence[str], seeds: int, records: Path) -> list[Job]:
    jobs: list[Job] = []
    for name, planner in cells_plan(planners):
        base = load_mission(ROOT / "missions" / f"{name}.json")
        for seed in range(seeds):
            mission = with_overrides(seeded(base, seed), planner=planner)
            jobs.append(Job(key=f"{name}/{planner}/s{seed}", mission=mission,
                            out=records / name / planner / f"s{seed}",
                            meta={"mission": name, "planner": planner, "seed": seed}))
    return jobs


def needs_refly(row: Mapping[str, Any]) -> str | None:
    """Why to fly again, or None: no summary (the flight broke off) or a starved machine (here a completed
    flight too: its time and energy are the table's numbers)."""
    if row.get("summary") is None:
        return f"no summary: {row.get('error')}"
    signs = row_starvation(row)
    return f"machine starved: {signs[-1]}" if signs else None


def refly_starved(row: Mapping[str, Any]) -> bool:
    """With ``--resume --refly-starved``: fly again what :func:`needs_refly`, unless flown again already."""
    return bool(needs_refly(row)) and not row.get("previous")




def describe(row: Mapping[str, Any]) -> str:
    s = row.get("summary")
    if s is None:
        return f"NO SUMMARY ({row.get('error')})"
    t = s.get("mission_time_s")
    state = "completed" if s.get("completed") else f"NOT completed ({s.get('outcome')})"
    return f"{state}, mission time {t:.1f} s" if isinstance(t, int | float) else state


def build_cells(rows: Sequence[Mapping[str, Any]]) -> dict[tuple[str, str], CellStats]:
    by_cell: dict[tuple[str, str], list[Mapping[str, Any] | None]] = {}
    for r in rows:
        meta = r.get("meta") or {}
        by_cell.setdefault((str(meta.get("mission")), str(meta.get("planner"))), []).append(r.get("summary"))
    return {k: aggregate(v) for k, v in by_cell.items()}


def claims_markdown(claims: Sequence[Claim], clean: Sequence[Claim]) -> str:
    lines = ["| claim | verdict | measured | without machine-starved flights |", "|---|---|---|---|"]
    lines += [f"| {md_cell(c.statement)} | **{c.verdict}** | {md_cell(c.detail)} | {c2.verdict}: {md_cell(c2.detail)} |"
              for c, c2 in zip(claims, clean, strict=True)]
    return "\n".join(lines) + "\n"


def failures_markdown(rows: Sequence[Mapping[str, Any]]) -> str:
    lines = []
    for r in sorted(rows, key=lambda r: str(r.get("key"))):
        s = r.get("summary")
        if s is not None and s.get("completed"):
            continue
        why = r.get("error") if s is None else f"{s.get('outcome')} (final phase {s.get('final_phase')})"
        signs = row_starvation(r)
        more = f" [machine starvation: {'; '.join(signs[:2])}]" if signs else ""
        lines.append(f"- `{r.get('key')}`: {why}{more}; record `{r.get('out')}`")
    return ("\n".join(lines) + "\n") if lines else "none\n"


def starved_markdown(rows: Sequence[Mapping[str, Any]]) -> str:
    keys = sorted(str(r["key"]) for r in rows if row_starvation(r))
    if not keys:
        return "none\n"
    return (f"{len(keys)} flight(s) show telemetry/setpoint loss on loopback or setpoint intervals beyond the "
            f"limits, i.e. the loaded machine was "
            f"too slow (their numbers are in the tables): " + ", ".join(f"`{k}`" for k in keys) + "\n")


def overlay_figures(rows: Sequence[Mapping[str, Any]], figures: Path) -> list[str]:
    """``companion review --compare`` of seed 0: planners per environment, data volumes for CFC."""
    # Records on another worker's disk (a cluster without a shared file system) cannot be overlaid here.
    out_of = {(r["meta"]["mission"], r["meta"]["planner"], r["meta"]["seed"]): Path(r["out"])
              for r in rows
              if r.get("summary") is not None and r.get("out") and (Path(r["out"]) / "flight.tlog").exists()}
    groups: dict[str, list[Path]] = {}
    for env, name in ENVIRONMENTS.items():
        groups[f"{env}-jamming"] = [out_of[(name, p, 0)] for p in PLANNERS if (name, p, 0) in out_of]
    groups["data-sweep"] = [out_of[(m, "cfc", 0)] for m in DATA_MISSIONS if (m, "cfc", 0) in out_of]
    notes = []
    from companion.review.report import review

    for label, paths in groups.items():
        if len(paths) < 2:
            notes.append(f"{label}: fewer than two records, no overlay")
            continue
        try:
            review(paths[0], figures / label, compare=paths[1:])
        except UavdcError as exc:
            notes.append(f"{label}: {exc}")
    return notes


def report(rows: Sequence[Mapping[str, Any]], *, config: Mapping[str, Any], out: Path,
           figures: Path | None) -> tuple[str, list[Claim]]:
    cells = build_cells(rows)
    order = [c for c in cells_plan(PLANNERS) if c in cells]
    env_rows = [(m, p, cells[(m, p)]) for m, p in order if m in ENVIRONMENTS.values()]
    data_rows = [(m, p, cells[(m, p)]) for m, p in order if m in DATA_MISSIONS]
    claims = check_claims(cells)
    # The same claims on the flights without starvation signs: what the planners did, not the machine.
    clean = check_claims(build_cells([r for r in rows if r.get("summary") and not row_starvation(r)]))
    fig_notes = overlay_figures(rows, figures) if figures is not None else []
    oracles = {m: oracle_transits(load_mission(ROOT / "missions" / f"{m}.json"), int(config["seeds"]))
               for m in ENVIRONMENTS.values()}
    oracle_md, oracle_rows = oracle_markdown(oracles, cells, [p for p in PLANNERS if any(c[1] == p for c in cells)])
    md = [f"# Closed-loop comparison ({config['seeds']} seeds per cell, speedup {config['speedup']:g})\n",
          "Mean ± std over seeds; time, bits and energy over completed flights only; clearance and replan "
          "time over every flight with a summary.\n",
          "## Environments × planners\n", markdown_table(env_rows),
          "\n## Data volume (CFC, dynamic jamming)\n", markdown_table(data_rows),
          "\n## Against the oracle plan (true jammer trajectories, `companion plan --oracle`)\n", oracle_md,
          "\n## The paper's claims\n", claims_markdown(claims, clean),
          "\n## Flights that did not complete\n", failures_markdown(rows),
          "\n## Flights with machine-starvation signs\n", starved_markdown(rows),
          "\n## Timing\n", timing_markdown({p: timing_summary([row_timing(r) for r in rows
                                                                 if r["meta"]["planner"] == p])
                                             for p in PLANNERS if any(r["meta"]["planner"] == p for r in rows)})]
    text = "\n".join(md)
    doc = {
        "config": dict(config),
        "cells": [{"mission": m, "planner": p, **cells[(m, p)].as_dict()} for m, p in order],
        "oracle": oracle_rows,
        "claims": [c.as_dict() for c in claims],
        "claims_without_starved_flights": [c.as_dict() for c in clean],
        "flights": [{"key": r["key"], **r.get("meta", {}), "wall_s": r.get("wall_s"), "error": r.get("error"),
                     "out": r.get("out"),
                     "outcome": (r.get("summary") or {}).get("outcome"),
                     "final_phase": (r.get("summary") or {}).get("final_phase"),
                     "starvation": row_starvation(r), "timing": row_timing(r),
                     "record_host": (r.get("worker") or {}).get("host"),
                     "metrics": flight_metrics(r.get("summary"))} for r in sorted(rows, key=lambda r: r["key"])],
        "figure_notes": fig_notes,
    }
    out.mkdir(parents=True, exist_ok=True)
    (out / "compare.json").write_text(json.dumps(doc, indent=2, allow_nan=False) + "\n")
    (out / "compare.md").write_text(text)
    return text, claims


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.compare", description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5, help="seeds per cell (default 5)")
    add_run_options(ap, records="compare", planners=PLANNERS, default_speedup=DEFAULT_SPEEDUP)
    ap.add_argument("--no-figures", action="store_true", help="skip the overlay figures")
    args = ap.parse_args(argv)
    planners = chosen_planners(args.planners, PLANNERS)
    if planners is None or args.seeds < 1:
        ap.error("--planners takes cfc, astar, dwa; --seeds must be >= 1")
    from bench.campaign import CampaignError, cluster_spec, fly_campaign

    records = (args.records or args.out / "records" / "compare").absolute()
    log = RunLog(args.out / "raw" / "compare.jsonl")
    t0 = time.perf_counter()
    try:
        if not args.report_only:
            spec = cluster_spec(args)
            todo, before = pending(make_jobs(planners, args.seeds, records), log, resume=args.resume,
                                   again=refly_starved if args.refly_starved else None)
            fly_campaign(todo, log, spec, speedup=args.speedup, before=before, describe=describe,
                         again=needs_refly)
    except CampaignError as exc:
        print(f"python -m bench.compare: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print(f"interrupted; the rows so far are in {log.path} (--resume continues)", file=sys.stderr)
        return 130
    rows = log.rows()
    seeds = 1 + max((int(r["meta"]["seed"]) for r in rows), default=args.seeds - 1)
    config = {"seeds": seeds, "speedup": args.speedup,
              "planners": sorted({str(r["meta"]["planner"]) for r in rows}, key=PLANNERS.index),
              "command": "python -m bench.compare " + " ".join(sys.argv[1:] if argv is None else argv),
              "machine": platform.platform(), "wall_s": round(time.perf_counter() - t0, 1),
              "workers": args.workers, "scheduler": args.scheduler}
    text, claims = report(rows, config=config, out=args.out, figures=None if args.no_figures else
                          args.out / "figures")
    print(text)
    for c in claims:
        print(f"[{c.verdict}] {c.statement} {c.detail}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
