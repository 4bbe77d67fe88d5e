"""Do cold plans converge? ``python -m bench.convergence [--scenarios N] [--reference] [--json OUT]``.

Every shipped mission and ``--scenarios`` robustness scenarios (:mod:`bench.scenarios`) are planned
as ``companion plan`` plans them (median of ``--runs`` cold plans): the status (``converged``, or
``max_iters`` with the gap that remained: the relative change of the SCA objective in the last
iteration, ``solve.gap`` of the plan file), the SCA iterations and the wall time. With
``--reference``, each shipped mission's plan is also iterated to convergence (tolerance 1e-4, up
to 300 iterations) by Algorithm 4 with the CVXPY + Clarabel reference backend, from the plan
itself, on the plan's own horizon, from the smallest proximal weight of the default configuration
(``prox_min``: the plan is verified; from the cold weight the reference itself crept, and 60
iterations had not converged on multi-sensor, 2 % above its fixed point): the objective (effort
f1 (24)) of the plan against that of the polished one is the honest measure of how far from a fixed
point the plan stopped. Whether the reference converged is in the JSON (``reference_converged``).
A benchmark, not a test: the times depend on the machine's load.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from bench.scenarios import scenarios
from companion.planning.context import context_for, per_slot_jammers
from companion.planning.planner import plan_mission
from companion.planning.qp.reference_cvxpy import ReferenceCvxpySolver
from companion.planning.sca import ScaConfig, ScaProblem, effort, run_sca, update_masks
from companion.planning.types import PlanResult, VehicleState
from uavdc.mission import Mission, load_mission

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "bench" / "results" / "convergence.json"
REFERENCE_TOL = 1e-4
REFERENCE_MAX_ITERS = 300


def polished_by_reference(mission: Mission, plan: PlanResult) -> tuple[float, int, bool]:
    """(effort, iterations, converged) of Algorithm 4 with the CVXPY reference from ``plan``, its horizon."""
    ctx = context_for(mission, None)
    tr = plan.trajectory
    bits = np.array([s.data_bits for s in mission.sensors], dtype=float)
    config = ScaConfig()
    problem = ScaProblem.build(mission, ctx.channel, VehicleState.at_rest(mission.start), tr.n_slots,
                               per_slot_jammers(ctx, tr.p), bits, config=replace(config, prox_data=config.prox_min))
    kappa, _, _ = update_masks(problem, tr.p, None, None)
    out = run_sca(problem, tr.p, kappa, ReferenceCvxpySolver(), max_iters=REFERENCE_MAX_ITERS, tol=REFERENCE_TOL)
    sol = out.solution
    return effort(problem.weights, sol.v, sol.a, sol.j), out.iterations, out.converged


def row(label: str, mission: Mission, runs: int, reference: bool) -> dict[str, Any]:
    times: list[float] = []
    plan: PlanResult | None = None
    for _ in range(runs):
        t0 = time.perf_counter()
        plan = plan_mission(mission)
        times.append((time.perf_counter() - t0) * 1e3)
    assert plan is not None
    out: dict[str, Any] = {
        "mission": label, "sensors": len(mission.sensors), "feasible": plan.feasible,
        "status": plan.stats.status, "gap": plan.stats.gap, "iterations": plan.stats.iterations,
        "plan_ms_median": statistics.median(times), "objective": plan.stats.objective,
    }
    if reference and plan.feasible:
        obj, its, conv = polished_by_reference(mission, plan)
        out.update(reference_objective=obj, reference_iterations=its, reference_converged=conv,
                   above_reference=plan.stats.objective / obj - 1.0 if obj > 0 else None)
    return out


def _fmt(x: Any, spec: str) -> str:
    return "-" if x is None or (isinstance(x, float) and x != x) else format(x, spec)


def table(rows: list[dict[str, Any]]) -> str:
    lines = ["| mission | SNs | status | gap | iterations | cold plan (ms, median) | above the polished reference |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['mission']} | {r['sensors']} | {r['status']} | {_fmt(r['gap'], '.1e')} | {r['iterations']} "
                     f"| {r['plan_ms_median']:.0f} | {_fmt(r.get('above_reference'), '+.1%')} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.convergence", description=__doc__.split("\n")[0])
    ap.add_argument("--scenarios", type=int, default=50)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--reference", action="store_true", help="polish the shipped plans with the CVXPY reference")
    ap.add_argument("--json", type=Path, default=OUT)
    args = ap.parse_args(argv)
    rows = []
    for path in sorted((ROOT / "missions").glob("*.json")):
        rows.append(row(path.stem, load_mission(path), args.runs, args.reference))
        print(table(rows[-1:]).splitlines()[-1], flush=True)
    scen = []
    for sc in scenarios(args.scenarios):
        scen.append(row(f"scenario {sc.seed} ({sc.kind})", sc.mission, 1, False))
    converged = sum(r["status"] == "converged" for r in scen)
    gaps = [r["gap"] for r in scen if r["status"] == "max_iters" and r["gap"] == r["gap"]]
    one = [r["plan_ms_median"] for r in rows if r["sensors"] == 1]
    summary = {
        "scenarios": len(scen), "scenarios_converged": converged,
        "scenarios_feasible": sum(bool(r["feasible"]) for r in scen),
        "scenario_gap_max": max(gaps) if gaps else None,
        "scenario_gap_median": statistics.median(gaps) if gaps else None,
        "scenario_plan_ms_median": statistics.median([r["plan_ms_median"] for r in scen]) if scen else None,
        "one_sn_shipped_plan_ms_median": statistics.median(one) if one else None,
    }
    text = table(rows) + "\n\n" + "\n".join(f"- {k}: {v}" for k, v in summary.items())
    print(text)
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps({"shipped": rows, "scenarios": scen, "summary": summary}, indent=2) + "\n")
    args.json.with_suffix(".md").write_text(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
