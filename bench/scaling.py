"""Cold plans against size: ``python -m bench.scaling [--json OUT]``.

Synthetic missions on ``missions/paper-no-jamming.json``'s radio and vehicle: K ∈ {1, 4, 8} SNs
along a 600 m route (alternately 60 m left and right of it), M ∈ {5, 20} cylinders (radius 12 m,
60 m tall; rows 30 m and 110 m either side of the route, clear of its ends and of the SNs), weak
SNs (about 5 r_th at the flight height over them), and the data split evenly so that Algorithm 2
would size the dwell at N = 500 or 2000 slots at r_th (Σ Q_k / (r_th δ)): the whole-horizon
problem's size. Each is planned as ``companion plan`` plans it (a swept plan in bounded windows
for these sizes): feasible or not, wall time, planned mission time and the largest SCA
subproblem (slots). A benchmark, not a test: the times depend on the machine's load.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

from companion.planning.planner import plan_mission
from companion.planning.qp.pool import SolverPool
from companion.planning.qp.protocol import QpSolver
from companion.planning.sca import ScaProblem
from uavdc.mission import Mission, load_mission

ROOT = Path(__file__).resolve().parent.parent
BASE = ROOT / "missions" / "paper-no-jamming.json"
OUT = ROOT / "bench" / "results" / "scaling.json"
SENSORS = (1, 4, 8)
OBSTACLES = (5, 20)
DWELL_SLOTS = (500, 2000)
ROUTE_M = 600.0
# Weak SNs: about 12 kbit/s (5 r_th) at the flight height over the SN, so the data is collected by
# dwelling, not in passing (at the base mission's 500 mW the rate is about 100 times r_th).
TX_POWER_MW = 2e-5


class _SizedPool(SolverPool):
    """The planner's pool, remembering the largest SCA subproblem it was asked for."""

    def __init__(self) -> None:
        super().__init__()
        self.largest = 0

    def get(self, problem: ScaProblem, *, t_s: float | None = None) -> QpSolver:
        self.largest = max(self.largest, problem.n_slots)
        return super().get(problem, t_s=t_s)


def mission(base: Mission, k: int, m: int, dwell_slots: int) -> Mission:
    """The synthetic mission of the module docstring."""
    raw = base.model_dump(mode="json")
    raw["name"] = f"scaling-k{k}-m{m}-n{dwell_slots}"
    raw["goal"] = [ROUTE_M, 0.0, raw["start"][2]]
    per_sn = dwell_slots * base.radio.min_rate_bps * base.planner.slot_s / k
    sns = [(ROUTE_M * (i + 1) / (k + 1), 60.0 if i % 2 == 0 else -60.0) for i in range(k)]
    radio = {"tx_power_mw": TX_POWER_MW, "data_bits": int(per_sn)}
    raw["sensors"] = [{"id": f"sn{i + 1}", "position": [x, y, 0.0], **radio} for i, (x, y) in enumerate(sns)]
    obstacles: list[dict[str, Any]] = []
    xs = [60.0 + 480.0 * (j + 0.5) / 10 for j in range(10)]
    for y in (-30.0, 30.0, -110.0, 110.0):
        for x in xs:
            if len(obstacles) >= m:
                break
            if all((x - sx) ** 2 + (y - sy) ** 2 > 45.0**2 for sx, sy in sns):
                obstacles.append({"id": f"o{len(obstacles) + 1}", "center": [x, y], "radius_m": 12.0,
                                  "height_m": 60.0})
    raw["obstacles"] = obstacles
    return Mission.model_validate(raw)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.scaling", description=__doc__.split("\n")[0])
    ap.add_argument("--json", type=Path, default=OUT)
    args = ap.parse_args(argv)
    base = load_mission(BASE)
    rows: list[dict[str, Any]] = []
    head = "| SNs K | obstacles M | dwell at r_th N | feasible | cold plan (ms) | planned T (s) | largest subproblem |"
    lines = [head, "|---|---|---|---|---|---|---|"]
    for k in SENSORS:
        for m in OBSTACLES:
            for n in DWELL_SLOTS:
                mis = mission(base, k, m, n)
                pool = _SizedPool()
                t0 = time.perf_counter()
                res = plan_mission(mis, pool=pool)
                ms = (time.perf_counter() - t0) * 1e3
                row = {"sensors": k, "obstacles": len(mis.obstacles), "dwell_slots": n, "feasible": res.feasible,
                       "plan_ms": ms, "planned_s": float(res.trajectory.t_s[-1] - res.trajectory.t_s[0]),
                       "largest_subproblem": pool.largest, "reasons": list(res.reasons)}
                rows.append(row)
                lines.append(f"| {k} | {row['obstacles']} | {n} | {res.feasible} | {ms:.0f} | {row['planned_s']:.0f} "
                             f"| {pool.largest} |")
                print(lines[-1], flush=True)
    failures = sum(not r["feasible"] for r in rows)
    text = "\n".join(lines) + f"\n\n{len(rows) - failures} of {len(rows)} feasible.\n"
    print(text)
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps({"rows": rows}, indent=2) + "\n")
    args.json.with_suffix(".md").write_text(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
