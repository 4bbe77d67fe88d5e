"""Closed-loop flights judged from their records: ``python -m bench.closed_loop [--out bench/results] [--speedup K]``.

(``--report-only`` judges the records already under ``--records`` again, flying nothing.) Each speed-up
has its own table and records (``OUT/closed_loop_xK.{json,md}``, ``OUT/records/xK/``), so the runs at
speed-up 1, 5 and 10 stand side by side.

Every shipped mission and every mission under ``bench/missions/`` is flown with ``companion simulate``
(SITL process + companion over loopback UDP) on each autopilot flavour, one flight after another.
Each flight is judged from its record alone, the way ``companion review`` reads any tlog
(:func:`companion.review.metrics.compute_summary`): the largest setpoint step (each setpoint against
the previous one advanced by their mean velocity), the autopilot's distance from its setpoint (p99,
max, airborne), the replans' solve times and end-to-end latencies (request to adoption) after the
first plan from ``planner.jsonl``, the smallest eq. (44) clearance of
the flown track and the data collected. Plans discarded as late and infeasible replans are counted
from the record's events. The bars are the closed-loop ones: steps ≤ 0.3 m, tracking p99 ≤ 2 m and
max ≤ 5 m, and a clearance that is not negative.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from bench.flight import fly_process
from companion.review.metrics import compute_summary
from uavdc.mission import load_mission

ROOT = Path(__file__).resolve().parents[1]
MISSION_DIRS = (ROOT / "missions", ROOT / "bench" / "missions")
AUTOPILOTS = ("px4", "ardupilot")
STEP_BAR_M, TRACK_P99_BAR_M, TRACK_MAX_BAR_M = 0.3, 2.0, 5.0


@dataclass(frozen=True, slots=True)
class Judged:
    """One flight, from its record."""

    mission: str
    autopilot: str
    completed: bool
    mission_time_s: float | None
    step_max_m: float | None
    tracking_p99_m: float | None
    tracking_max_m: float | None
    solve_ms: dict[str, float] | None  # the worker's, over the replans after the first plan
    late_discarded: int
    infeasible: int
    clearance_m: float | None
    data: list[tuple[int, int]]
    error: str | None = None
    latency_ms: dict[str, float] | None = None  # request to adoption (the solve, for a log without it)

    @property
    def within_bars(self) -> bool:
        return (self.completed and self.step_max_m is not None and self.step_max_m <= STEP_BAR_M
                and self.tracking_p99_m is not None and self.tracking_p99_m <= TRACK_P99_BAR_M
                and self.tracking_max_m is not None and self.tracking_max_m <= TRACK_MAX_BAR_M
                and (self.clearance_m is None or self.clearance_m >= 0.0))


def judge_record(out: Path, mission_name: str, autopilot: str, error: str | None = None) -> Judged:
    """Judge the record in ``out`` (flight.tlog, planner.jsonl, summary.json's events) from the files alone."""
    mission = load_mission(out / "mission.json")
    s = compute_summary(out, mission)
    written = json.loads((out / "summary.json").read_text()) if (out / "summary.json").exists() else {}
    events = [str(e.get("text", "")) for e in written.get("events", [])]
    track = s.get("tracking_error_m") or {}
    return Judged(
        mission=mission_name, autopilot=autopilot, completed=bool(written.get("completed")),
        mission_time_s=s.get("mission_time_s"), step_max_m=s.get("setpoint_jump_max_m"),
        tracking_p99_m=track.get("p99"), tracking_max_m=track.get("max"), solve_ms=s.get("replan_solve_ms"),
        late_discarded=sum(1 for t in events if t.startswith("late by") and t.endswith("discarded")),
        infeasible=sum(1 for t in events if t.startswith("infeasible")),
        clearance_m=s.get("min_clearance_m"),
        data=[(int(x.get("bits_collected", 0)), int(x.get("bits_required", 0))) for x in s.get("sensors", [])],
        error=error, latency_ms=s.get("replan_latency_ms"),
    )


def _num(x: float | None, fmt: str) -> str:
    return "–" if x is None else format(x, fmt)


def markdown(rows: list[Judged], speedup: float) -> str:
    head = (f"Closed-loop flights at --speedup {speedup:g}, judged from their records (steps ≤ {STEP_BAR_M} m, "
            f"tracking p99 ≤ {TRACK_P99_BAR_M} m and max ≤ {TRACK_MAX_BAR_M} m, clearance ≥ 0).\n\n"
            "| mission | autopilot | completed | mission time [s] | largest setpoint step [m] | tracking p99 / max [m] "
            "| replan solve p50 / p95 / max [ms] | replan latency p50 / p95 / max [ms] | discarded late / infeasible "
            "| clearance [m] | data [kbit] |\n"
            "|---|---|---|---|---|---|---|---|---|---|---|\n")
    lines = []
    for r in rows:
        solve, lat = r.solve_ms or {}, r.latency_ms or {}
        data = ", ".join(f"{c / 1e3:.0f}/{q / 1e3:.0f}" for c, q in r.data) or "–"
        lines.append(
            f"| {r.mission} | {r.autopilot} | {'yes' if r.completed else 'no: ' + (r.error or 'see record')} "
            f"| {_num(r.mission_time_s, '.0f')} | {_num(r.step_max_m, '.3f')} "
            f"| {_num(r.tracking_p99_m, '.2f')} / {_num(r.tracking_max_m, '.2f')} "
            f"| {_num(solve.get('p50'), '.0f')} / {_num(solve.get('p95'), '.0f')} / {_num(solve.get('max'), '.0f')} "
            f"| {_num(lat.get('p50'), '.0f')} / {_num(lat.get('p95'), '.0f')} / {_num(lat.get('max'), '.0f')} "
            f"| {r.late_discarded} / {r.infeasible} | {_num(r.clearance_m, '.2f')} | {data} |")
    ok = sum(r.within_bars for r in rows)
    return head + "\n".join(lines) + f"\n\nWithin the bars: {ok}/{len(rows)} flights.\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.closed_loop", description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("runs/closed_loop"), help="where the JSON and table go")
    ap.add_argument("--records", type=Path, default=None, help="flight records (default OUT/records)")
    ap.add_argument("--speedup", type=float, default=5.0)
    ap.add_argument("--autopilot", choices=AUTOPILOTS, action="append", help="default: both")
    ap.add_argument("--mission", type=Path, action="append", help="default: every shipped and bench mission")
    ap.add_argument("--report-only", action="store_true", help="judge the records already under --records")
    args = ap.parse_args(argv)
    missions = args.mission or sorted(p for d in MISSION_DIRS for p in d.glob("*.json"))
    tag = f"x{args.speedup:g}"
    records = args.records or args.out / "records" / tag
    rows: list[Judged] = []
    for autopilot in args.autopilot or AUTOPILOTS:
        for path in missions:
            out = records / f"{path.stem}-{autopilot}"
            error = None
            if not args.report_only:
                error = fly_process(path.read_text(), out, speedup=args.speedup, autopilot=autopilot).error
            elif not (out / "flight.tlog").exists():
                continue
            row = judge_record(out, path.stem, autopilot, error)
            rows.append(row)
            print(f"{path.stem} {autopilot}: completed={row.completed} step={_num(row.step_max_m, '.3f')} m "
                  f"tracking p99={_num(row.tracking_p99_m, '.2f')} m", file=sys.stderr, flush=True)
    rows.sort(key=lambda r: (r.mission, r.autopilot))
    args.out.mkdir(parents=True, exist_ok=True)
    payload: dict[str, Any] = {"speedup": args.speedup, "flights": [asdict(r) | {"within_bars": r.within_bars}
                                                                     for r in rows]}
    (args.out / f"closed_loop_{tag}.json").write_text(json.dumps(payload, indent=1) + "\n")
    table = markdown(rows, args.speedup)
    (args.out / f"closed_loop_{tag}.md").write_text(table)
    print(table)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
