"""Plans against the data volume: ``python -m bench.data_volume [--runs N] [--whole-upto MBIT] [--json OUT]``.

``bench/missions/one-sn-20m.json`` (one SN next to a static jammer) is planned
with ``companion plan``'s planner for 0.1-20 Mbit, and ``bench/missions/four-sn-3m.json``
as it is. Per row: the median cold plan time over ``--runs`` runs, the planned
mission time T, the data-limited lower bound T_lb
(:func:`~companion.planning.bounds.data_time_bound`: the no-data plan's transit
plus Σ Q_k / r*_k) and T / T_lb, whether the plan was swept in windows
(:mod:`~companion.planning.pipeline.sweep`), its windows and its largest SCA
subproblem (slots). ``--whole-upto`` also plans the rows up to that volume with
the whole-horizon SCA for comparison (it grows fast: 20 Mbit took about 110 s).
A benchmark, not a test: the times depend on the machine's load.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path
from typing import Any

from companion.planning.bounds import data_time_bound
from companion.planning.planner import plan_mission
from companion.planning.types import PlanResult
from uavdc.mission import Mission, load_mission

ROOT = Path(__file__).resolve().parent.parent
ONE_SN = ROOT / "bench" / "missions" / "one-sn-20m.json"
FOUR_SN = ROOT / "bench" / "missions" / "four-sn-3m.json"
VOLUMES_MBIT = (0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0, 20.0)
OUT = ROOT / "bench" / "results" / "data_volume.json"


def with_data(mission: Mission, bits: float) -> Mission:
    """``mission`` with every SN asked for ``bits``."""
    raw = mission.model_dump(mode="json")
    for s in raw["sensors"]:
        s["data_bits"] = int(bits)
    return Mission.model_validate(raw)


def _planned(mission: Mission, runs: int, sweep: bool | None) -> tuple[PlanResult, list[float]]:
    times: list[float] = []
    result: PlanResult | None = None
    for _ in range(runs):
        t0 = time.perf_counter()
        result = plan_mission(mission, sweep=sweep)
        times.append((time.perf_counter() - t0) * 1e3)
    assert result is not None
    return result, times


def row(label: str, mission: Mission, runs: int, whole: bool) -> dict[str, Any]:
    """One row of the table (see the module docstring)."""
    result, times = _planned(mission, runs, None)
    transit = plan_mission(with_data(mission, 0.0))
    bound = data_time_bound(mission, float(transit.trajectory.t_s[-1] - transit.trajectory.t_s[0]))
    t_plan = float(result.trajectory.t_s[-1] - result.trajectory.t_s[0])
    swept = any(n.startswith("planned in ") for n in result.notes)
    out: dict[str, Any] = {
        "mission": label,
        "data_mbit": sum(s.data_bits for s in mission.sensors) / 1e6,
        "plan_ms_median": statistics.median(times),
        "plan_ms": times,
        "feasible": result.feasible,
        "status": result.stats.status,
        "planned_s": t_plan,
        "bound_s": bound.total_s,
        "transit_s": bound.transit_s,
        "best_rate_bps": list(bound.best_rate_bps),
        "ratio": t_plan / bound.total_s if bound.total_s > 0 else None,
        "swept": swept,
        "note": next((n for n in result.notes if n.startswith("planned in ")), ""),
    }
    if whole:
        full, full_times = _planned(mission, 1, False)
        out["whole_ms"] = full_times[0]
        out["whole_planned_s"] = float(full.trajectory.t_s[-1] - full.trajectory.t_s[0])
        out["whole_feasible"] = full.feasible
    return out


def table(rows: list[dict[str, Any]]) -> str:
    head = "| mission | data (Mbit) | cold plan (ms, median) | planned T (s) | T_lb (s) | T / T_lb | swept | feasible |"
    lines = [head, "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        ratio = "-" if r["ratio"] is None else f"{r['ratio']:.3f}"
        lines.append(
            f"| {r['mission']} | {r['data_mbit']:g} | {r['plan_ms_median']:.0f} | {r['planned_s']:.0f} "
            f"| {r['bound_s']:.0f} | {ratio} | {'yes' if r['swept'] else 'no'} | {r['feasible']} |"
        )
    whole = [r for r in rows if "whole_ms" in r]
    if whole:
        lines += ["", "| whole-horizon SCA | data (Mbit) | plan ms | planned T (s) | feasible |"]
        lines.append("|---|---|---|---|---|")
        for r in whole:
            lines.append(
                f"| {r['mission']} | {r['data_mbit']:g} | {r['whole_ms']:.0f} | {r['whole_planned_s']:.0f} "
                f"| {r['whole_feasible']} |"
            )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.data_volume", description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=3, help="cold plans per row (median)")
    ap.add_argument("--whole-upto", type=float, default=0.0, metavar="MBIT", help="also plan whole-horizon up to this")
    ap.add_argument("--json", type=Path, default=OUT)
    args = ap.parse_args(argv)
    one = load_mission(ONE_SN)
    rows = []
    for mbit in VOLUMES_MBIT:
        rows.append(row(one.name, with_data(one, mbit * 1e6), args.runs, mbit <= args.whole_upto))
        print(table(rows[-1:]).splitlines()[-1], flush=True)
    four = load_mission(FOUR_SN)
    rows.append(row(four.name, four, args.runs, False))
    text = table(rows)
    print(text)
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps({"rows": rows}, indent=2) + "\n")
    args.json.with_suffix(".md").write_text(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
