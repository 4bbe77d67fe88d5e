"""The heuristic visit order's gap to the exact one: ``python -m bench.visit_order [--instances N] [--json OUT]``.

Random worlds: the obstacles of ``missions/paper-static-jamming.json`` (tower1 is too tall to
overfly) and 8 SNs placed uniformly in its box (outside the obstacles). The leg costs are those
the planner uses (:func:`~companion.planning.visit_costs.visit_costs`); per instance the exact
order (Held-Karp, :func:`~companion.planning.ordering.exact_order`) and the heuristic beyond 8
(nearest neighbour + 2-opt, :func:`~companion.planning.ordering.heuristic_order`) and the former
straight-line order (:func:`~companion.planning.ordering.visit_order`) are costed. Prints the gap
distribution and the exact order's time; writes JSON (and a markdown table next to it).
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import numpy as np

from companion.planning.ordering import EXACT_MAX_SITES, exact_order, heuristic_order, order_cost, visit_order
from companion.planning.visit_costs import visit_costs
from uavdc.mission import load_mission

ROOT = Path(__file__).resolve().parent.parent
WORLD = ROOT / "missions" / "paper-static-jamming.json"
OUT = ROOT / "bench" / "results" / "visit_order.json"


def _quantile(values: list[float], q: float) -> float:
    return float(np.quantile(np.asarray(values), q))


def _gaps(gaps: list[float]) -> dict[str, float]:
    return {
        "mean": statistics.fmean(gaps),
        "p95": _quantile(gaps, 0.95),
        "max": max(gaps),
        "optimal_share": sum(g < 1e-9 for g in gaps) / len(gaps),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.visit_order", description=__doc__.split("\n")[0])
    ap.add_argument("--instances", type=int, default=200)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--json", type=Path, default=OUT)
    args = ap.parse_args(argv)
    m = load_mission(WORLD)
    rng = np.random.default_rng(args.seed)
    box = m.box()
    centers = np.array([o.center for o in m.obstacles], dtype=float)
    radii = np.array([o.radius_m + m.vehicle.safe_distance_m for o in m.obstacles], dtype=float)
    gaps_heur: list[float] = []
    gaps_line: list[float] = []
    exact_ms: list[float] = []
    for _ in range(args.instances):
        sites: list[np.ndarray] = []
        while len(sites) < EXACT_MAX_SITES:
            p = np.array([rng.uniform(*box.x_m), rng.uniform(*box.y_m)])
            if np.all(np.linalg.norm(centers - p, axis=1) > radii):
                sites.append(p)
        c = visit_costs(m, m.start[:2], m.goal[:2], sites, m.start[2])
        t0 = time.perf_counter()
        best = order_cost(c, exact_order(c))
        exact_ms.append((time.perf_counter() - t0) * 1e3)
        gaps_heur.append(order_cost(c, heuristic_order(c)) / best - 1.0)
        gaps_line.append(order_cost(c, visit_order(m.start[:2], m.goal[:2], np.array(sites))) / best - 1.0)
    rows = {
        "instances": args.instances,
        "sites": EXACT_MAX_SITES,
        "heuristic_gap": _gaps(gaps_heur),
        "straight_line_gap": _gaps(gaps_line),
        "exact_ms": {"p50": statistics.median(exact_ms), "max": max(exact_ms)},
    }
    lines = [
        f"| order ({EXACT_MAX_SITES} SNs, {args.instances} random worlds) | mean gap | p95 | max | optimal |",
        "|---|---|---|---|---|",
    ]
    for key, label in (("heuristic_gap", "nearest neighbour + 2-opt, flight-time costs"),
                       ("straight_line_gap", "former: straight lines")):
        g = rows[key]
        lines.append(f"| {label} | {g['mean']:.2%} | {g['p95']:.2%} | {g['max']:.2%} | {g['optimal_share']:.0%} |")
    ms = rows["exact_ms"]
    lines.append(f"| exact (Held-Karp) time | p50 {ms['p50']:.0f} ms | | max {ms['max']:.0f} ms | |")
    text = "\n".join(lines)
    print(text)
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(rows, indent=2) + "\n")
    args.json.with_suffix(".md").write_text(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
