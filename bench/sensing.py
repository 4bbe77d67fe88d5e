"""Jammer tracking against the SITL's direction finder, over many seeds: ``python -m bench.sensing``.

For every mission with jammers (default: the shipped ones), the offline plan
(:func:`~companion.planning.planner.plan_mission`) is flown exactly, open loop, while the
SITL's payloads (:class:`sitl.payloads.Payloads`, the mission's ``sim.payloads`` or a
variant of it) measure the true jammers along it; every JAMMER_BEARING goes, with the
vehicle position at its stamp, through the companion's
:class:`~companion.estimation.tracker.JammerTracker`, as in flight. Per mission, variant and
seed: the horizontal error of each jammer's estimate at the end of the plan, and once per
second the normalised estimation error squared (NEES, e^T P^-1 e of the position, 2 dof) and
whether it lies within its 95 % interval. Open loop means the path does not react to the
estimates; the closed-loop flights of ``bench.closed_loop`` carry the same tracker.

Prints a table (median / p95 of the final error over seeds and jammers, the NEES fraction,
outliers gated) and writes ``bench/results/sensing.{json,md}``.
"""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from companion.estimation.tracker import JammerTracker
from companion.motion import jammers_xy
from companion.planning.planner import plan_mission
from companion.planning.types import Trajectory
from sitl.payloads import Payloads
from uavdc.mission import Mission, PayloadMeasures, load_mission

__all__ = ["VARIANTS", "main", "track_along"]

RESULTS = Path(__file__).resolve().parent / "results"
MISSIONS = Path(__file__).resolve().parents[1] / "missions"
# Two-sided 95 % interval of a chi-square with 2 degrees of freedom (one run's NEES at one step).
NEES_95 = (0.0506, 7.378)
STEP_S = 0.05  # payload time step of the replay (the SITL's payloads run at its 100 Hz physics rate)

# Payload variants a user fields; "default" is the mission's own sim.payloads.
VARIANTS: dict[str, tuple[PayloadMeasures, ...] | None] = {
    "default": None,
    "bearing": ("bearing",),
    "bearing_elevation": ("bearing_elevation_power",),
    "power": ("power",),
    "two_payloads": ("bearing_power", "bearing_power"),
}


@dataclass(frozen=True, slots=True)
class SeedResult:
    final_error_m: tuple[float, ...]  # per jammer; NaN when never tracked
    nees_inside: int
    nees_steps: int
    gated: int
    reflections: int
    missed: int


def with_payloads(mission: Mission, measures: tuple[PayloadMeasures, ...] | None, seed: int) -> Mission:
    """``mission`` with seed ``seed`` and (unless None) one realistic payload per entry of ``measures``."""
    assert mission.sim is not None
    update: dict[str, Any] = {"seed": seed}
    if measures is not None:
        base = mission.sim.payloads[0]
        update["payloads"] = [base.model_copy(update={"measures": m}) for m in measures]
    return mission.model_copy(update={"sim": mission.sim.model_copy(update=update)})


def track_along(mission: Mission, traj: Trajectory) -> SeedResult:
    """Replay the payloads of ``mission`` along ``traj`` through a fresh tracker."""
    assert mission.sim is not None
    ss = np.random.SeedSequence(mission.sim.seed)
    radio_ss, bearing_ss = ss.spawn(2)
    payloads = Payloads(mission, np.random.default_rng(radio_ss), np.random.default_rng(bearing_ss))
    tracker = JammerTracker(mission)
    t_end = float(traj.t_s[-1])
    inside = steps = 0
    next_judge = 1.0
    for t in np.arange(0.0, t_end + 1e-9, STEP_S):
        p = np.array([np.interp(t, traj.t_s, traj.p[:, i]) for i in range(3)])
        for out in payloads.due(float(t), p):
            if out.msg.get_type() == "JAMMER_BEARING":
                b = out.msg
                tracker.update_bearing(b.time_usec * 1e-6, b.jammer_id, b.bearing_deg, b.stddev_deg, p,
                                       elevation_deg=b.elevation_deg, power_dbm=b.power_dbm,
                                       source=out.component)  # fmt: skip
        if t + 1e-9 >= next_judge:
            next_judge += 1.0
            truth = jammers_xy(mission, float(t))
            for j in tracker.known_estimates(float(t)):
                e = j.position - truth[j.index]
                nees = float(e @ np.linalg.solve(j.cov[0:2, 0:2], e))
                steps += 1
                inside += NEES_95[0] <= nees <= NEES_95[1]
    final = tracker.error_m(t_end, jammers_xy(mission, t_end))
    finders = payloads.finders
    return SeedResult(tuple(float(x) for x in final), inside, steps, tracker.counters.gated,
                      sum(f.reflections for f in finders), sum(f.missed for f in finders))  # fmt: skip


def _pct(xs: list[float], q: float) -> float:
    finite = [x for x in xs if math.isfinite(x)]
    return float(np.percentile(finite, q)) if finite else math.nan


def run(missions: list[Path], variants: list[str], seeds: int) -> list[dict[str, Any]]:
    rows: list[dict[str, Any]] = []
    for path in missions:
        mission = load_mission(path)
        if not mission.jammers or mission.sim is None:
            continue
        traj = plan_mission(mission).trajectory
        for name in variants:
            results = [track_along(with_payloads(mission, VARIANTS[name], s), traj) for s in range(seeds)]
            errors = [e for r in results for e in r.final_error_m]
            untracked = sum(1 for e in errors if not math.isfinite(e))
            steps = sum(r.nees_steps for r in results)
            row: dict[str, Any] = {
                "mission": path.stem, "variant": name, "seeds": seeds, "flight_s": float(traj.t_s[-1]),
                "final_error_m": {"median": _pct(errors, 50), "p95": _pct(errors, 95), "max": _pct(errors, 100),
                                  "untracked": untracked, "all": errors},
                "nees_inside_fraction": (sum(r.nees_inside for r in results) / steps) if steps else math.nan,
                "gated": sum(r.gated for r in results), "reflections": sum(r.reflections for r in results),
                "missed": sum(r.missed for r in results),
            }  # fmt: skip
            rows.append(row)
            fe = row["final_error_m"]
            print(f"{path.stem:32s} {name:18s} final error median {fe['median']:6.1f} m  p95 {fe['p95']:6.1f} m  "
                  f"max {fe['max']:6.1f} m  untracked {untracked}  NEES in 95 % {row['nees_inside_fraction']:.2f}",
                  flush=True)  # fmt: skip
    return rows


def markdown(rows: list[dict[str, Any]]) -> str:
    lines = [
        "| mission | payload | final error median / p95 / max [m] | never tracked | NEES inside its 95 % interval |"
        " gated / reflections |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        fe = r["final_error_m"]
        lines.append(f"| {r['mission']} | {r['variant']} | {fe['median']:.1f} / {fe['p95']:.1f} / {fe['max']:.1f} | "
                     f"{fe['untracked']} | {100 * r['nees_inside_fraction']:.0f} % | {r['gated']} / "
                     f"{r['reflections']} |")  # fmt: skip
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.sensing", description=__doc__.splitlines()[0])
    ap.add_argument("--mission", type=Path, action="append", default=None, help="default: every shipped mission")
    ap.add_argument("--variant", action="append", choices=sorted(VARIANTS), default=None, help="default: all")
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--out", type=Path, default=RESULTS)
    args = ap.parse_args(argv)
    missions = args.mission or sorted(MISSIONS.glob("*.json"))
    rows = run(missions, args.variant or list(VARIANTS), args.seeds)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "sensing.json").write_text(json.dumps({"rows": rows}, indent=1))
    (args.out / "sensing.md").write_text(markdown(rows))
    print(markdown(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
