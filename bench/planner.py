"""Planner benchmark: ``python -m bench.planner [--runs N] [--quick] [--record | --from-records DIR]``
(``--closed-loop-only``: the replay alone).

The headline is what flies: the replans of a recorded closed-loop flight of every mission in
``missions/`` (the shipped ones and the three-SN long-dwell mission), replayed in sequence
through the planner as it is now (:mod:`bench.replay_replans`), as p50/p95/max over every replan
after each flight's first plan (wall and CPU ms), per mission and pooled, against the in-flight
targets of docs/flight-record.md (p50 <= 10, p95 <= 50, max <= 250 ms). The flights' planner logs
live in ``bench/results/flights/<mission>/`` (trimmed to what the replay reads, with the mission as
flown); a missing one is flown first (``companion simulate`` at ``--speedup``, default 1), and
``--record`` flies them all again, e.g. after the planner or the runtime changed what flies;
``--from-records DIR`` stores instead the flights of a ``bench.closed_loop`` run (``DIR/<mission>-px4``,
e.g. ``bench/results/records/x1``), so one set of flights is judged there and replayed here.

Details, measured on missions/paper-dynamic-jamming.json (median and p95 over the runs):
(a) a cold plan (``plan_mission``), (b) one warm replan step (one receding-horizon step
from the previous solution, the same step every run), (c) one SCA subproblem, the
default QP backend vs the CVXPY reference ("fast": the dense DAQP solve per
iteration of Algorithm 4, each starting from the last iteration's active set;
also a cold start and sparse PIQP), (d) one B-spline setpoint evaluation; where
the time of a warm replan goes; and a scaling table of one subproblem (sparse
PIQP, dense DAQP) over N, SNs and obstacles on synthetic missions (seeded).
Prints tables and writes bench/results/planner.json (its "fast" keys are the
default backend's). A benchmark, not a test: the numbers depend on the machine and its load.
"""

from __future__ import annotations

import argparse
import json
import platform
import shutil
import subprocess
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from bench.replay_replans import ReplayRow, read_log, replay, trim_record
from bench.replay_replans import summary as replay_summary
from companion.motion import mission_jammers_at
from companion.planning.bspline import UniformBSpline
from companion.planning.check import check_trajectory
from companion.planning.context import context_for, per_slot_jammers
from companion.planning.corridor import find_corridors
from companion.planning.initial_path import build_initial_path, flight_height_m
from companion.planning.pipeline import plan as pipeline_plan
from companion.planning.pipeline.horizon import initial_horizon, stretch
from companion.planning.pipeline.run import PlanRun
from companion.planning.planner import plan_mission
from companion.planning.qp.dense_daqp import DenseDaqpSolver
from companion.planning.qp.fallback import DenseWithSparseFallback
from companion.planning.qp.pool import DENSE_MAX_SLOTS, SolverPool
from companion.planning.qp.protocol import QpBackend, QpSolver
from companion.planning.qp.reference_cvxpy import ReferenceCvxpySolver
from companion.planning.qp.sparse_piqp import SparsePiqpSolver
from companion.planning.replanner import Replanner
from companion.planning.sca import Linearization, ScaProblem, linearize, run_sca, update_masks
from companion.planning.types import JammerEstimate, PlanResult, VehicleState
from uavdc.errors import SolverFailed, UavdcError
from uavdc.mission import Mission, load_mission, parse_mission

ROOT = Path(__file__).resolve().parent.parent
MISSION = ROOT / "missions" / "paper-dynamic-jamming.json"
MISSIONS_DIR = ROOT / "missions"
FLIGHTS = ROOT / "bench" / "results" / "flights"
OUT = ROOT / "bench" / "results" / "planner.json"
TARGETS = {"warm_replan_ms": 3.0, "cold_plan_ms": 100.0, "fast_vs_cvxpy": 20.0}
# A replan in flight (docs/flight-record.md, replan latency after the first plan).
CLOSED_LOOP_TARGETS_MS = {"p50": 10.0, "p95": 50.0, "max": 250.0}
# As bench.replay_replans: beyond this from the logged start, a replay starts from the logged state.
REANCHOR_M = 5.0


@dataclass(frozen=True, slots=True)
class StoredFlight:
    """A recorded flight's planner log (trimmed), the mission as flown, and how it was recorded."""

    name: str
    mission_path: Path
    log: Path
    meta: dict[str, Any]


def stored_flight(mission_path: Path, *, record: bool, speedup: float, flights: Path = FLIGHTS) -> StoredFlight:
    """The stored flight of ``mission_path``, flown first when missing (or when ``record``)."""
    d = flights / mission_path.stem
    if record or not (d / "planner.jsonl").exists() or not (d / "mission.json").exists():
        record_flight(mission_path, d, speedup=speedup)
    meta_path = d / "flight.json"
    meta: dict[str, Any] = json.loads(meta_path.read_text()) if meta_path.exists() else {}
    return StoredFlight(mission_path.stem, d / "mission.json", d / "planner.jsonl", meta)


def record_flight(mission_path: Path, d: Path, *, speedup: float) -> None:
    """Fly the mission closed loop and keep its trimmed planner log, the mission as flown and a note of the flight."""
    from bench.flight import fly

    mission = load_mission(mission_path)
    print(f"flying {mission.name} at speedup {speedup:g} ...", flush=True)
    with tempfile.TemporaryDirectory(prefix="bench-planner-") as tmp:
        rec = fly(mission, Path(tmp), speedup=speedup)
        keep_flight(Path(tmp), d, speedup=speedup, completed=rec.completed, summary=rec.summary or {},
                    error=rec.error, wall_s=rec.wall_s)


def keep_flight(record: Path, d: Path, *, speedup: float, completed: bool, summary: dict[str, Any],
                error: str | None = None, wall_s: float | None = None) -> None:
    """Keep the flight record in ``record`` as a stored flight in ``d``: its planner log trimmed to what the
    replay reads, the mission as flown and a note of the flight."""
    log = record / "planner.jsonl"
    mission = load_mission(record / "mission.json")
    if not log.exists():
        raise UavdcError(f"{mission.name}: the flight left no planner log ({error or 'no error given'})")
    lines = [json.dumps(trim_record(json.loads(x)), separators=(",", ":"))
             for x in log.read_text().splitlines() if x.strip()]
    d.mkdir(parents=True, exist_ok=True)
    (d / "planner.jsonl").write_text("\n".join(lines) + "\n")
    shutil.copyfile(record / "mission.json", d / "mission.json")
    meta = {"mission": mission.name, "speedup": speedup, "completed": completed,
            "outcome": summary.get("outcome") or error, "replans": summary.get("replans"),
            "mission_time_s": summary.get("mission_time_s"), "solve_ms_in_flight": summary.get("solve_ms"),
            "latency_ms_in_flight": summary.get("replan_latency_ms"),
            "wall_s": None if wall_s is None else round(wall_s, 1), "commit": _commit()}
    (d / "flight.json").write_text(json.dumps(meta, indent=1) + "\n")


def keep_closed_loop_flights(records: Path, flights: Path = FLIGHTS) -> None:
    """Store the PX4 flights of a ``bench.closed_loop`` run (``records/<mission>-px4``) for every mission in
    ``missions/`` that it flew; a mission it did not fly keeps its stored flight."""
    for path in sorted(MISSIONS_DIR.glob("*.json")):
        rec = records / f"{path.stem}-px4"
        if not (rec / "planner.jsonl").exists():
            print(f"{path.stem}: not in {records}, its stored flight is kept", flush=True)
            continue
        summary = json.loads((rec / "summary.json").read_text()) if (rec / "summary.json").exists() else {}
        keep_flight(rec, flights / path.stem, speedup=float(summary.get("time_scale") or 1.0),
                    completed=bool(summary.get("completed")), summary=summary)


def _commit() -> str | None:
    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True,
                             timeout=10, check=True)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None


def replay_flight(flight: StoredFlight) -> list[ReplayRow]:
    """Every logged replan of the flight, replayed in sequence through one replanner."""
    mission = load_mission(flight.mission_path)
    return list(replay(mission, read_log(flight.log, mission), reanchor_m=REANCHOR_M))


def closed_loop(flights: Sequence[StoredFlight], replayed: Sequence[Sequence[ReplayRow]]) -> dict[str, Any]:
    """Distributions of the replayed replans after each flight's first plan: per mission and pooled."""
    by_mission: dict[str, Any] = {}
    pooled: list[ReplayRow] = []
    firsts: list[ReplayRow] = []
    for flight, rows in zip(flights, replayed, strict=True):
        if not rows:
            by_mission[flight.name] = {"replans": 0, "flight": flight.meta}
            continue
        firsts.append(rows[0])
        rest = list(rows[1:])
        pooled += rest
        entry: dict[str, Any] = {"first_plan_ms": rows[0].ms, "first_plan_cpu_ms": rows[0].cpu_ms}
        entry.update(replay_summary(rest) if rest else {"replans": 0})
        entry["flight"] = flight.meta
        by_mission[flight.name] = entry
    if not pooled:
        raise UavdcError("no replans after a first plan in any stored flight")
    headline = replay_summary(pooled)
    headline["flights"] = len(by_mission)
    headline["met"] = {k: headline[f"{k}_ms"] <= v for k, v in CLOSED_LOOP_TARGETS_MS.items()}
    return {"headline": headline, "targets_ms": CLOSED_LOOP_TARGETS_MS, "reanchor_m": REANCHOR_M,
            "first_plans": replay_summary(firsts), "by_mission": by_mission}


def _print_closed_loop(doc: dict[str, Any]) -> None:
    print("closed-loop replans: recorded flights replayed through the planner (after each flight's first plan)")
    head = f"{'mission':<28}{'replans':>8}{'p50 ms':>9}{'p95 ms':>9}{'max ms':>10}{'CPU p50':>9}{'CPU p95':>9}" \
           f"{'CPU max':>10}{'feasible':>10}{'first ms':>10}"
    print(head)
    rows = [*doc["by_mission"].items(), ("all flights", doc["headline"])]
    for name, e in rows:
        if not e.get("replans"):
            print(f"{name:<28}{0:>8}")
            continue
        first = e.get("first_plan_ms")
        print(f"{name:<28}{e['replans']:>8}{e['p50_ms']:>9.1f}{e['p95_ms']:>9.1f}{e['max_ms']:>10.1f}"
              f"{e['cpu_p50_ms']:>9.1f}{e['cpu_p95_ms']:>9.1f}{e['cpu_max_ms']:>10.1f}"
              f"{e['feasible']:>6}/{e['replans']:<3}{'' if first is None else f'{first:>10.1f}'}")
    met = doc["headline"]["met"]
    print("targets: " + ", ".join(f"{k} <= {v:g} ms ({'met' if met[k] else 'not met'})"
                                  for k, v in CLOSED_LOOP_TARGETS_MS.items()))


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def timed(fn: Callable[[], Any], runs: int, clock: Callable[[], float] = time.perf_counter) -> dict[str, float]:
    samples = []
    for _ in range(runs):
        t0 = clock()
        fn()
        samples.append((clock() - t0) * 1e3)
    arr = np.asarray(samples)
    return {"median_ms": float(np.median(arr)), "p95_ms": float(np.percentile(arr, 95)), "runs": runs}


def estimates(m: Mission, t_s: float, radius_m: float = 5.0) -> list[JammerEstimate]:
    return [
        JammerEstimate(index=i, position=np.array(p, dtype=float), height_m=m.jammers[i].height_m, radius_m=radius_m)
        for i, p in enumerate(mission_jammers_at(m, t_s))
        if p is not None
    ]


def first_subproblem(m: Mission) -> tuple[ScaProblem, Linearization, Any, Any]:
    ctx = context_for(m, None)
    state = VehicleState.at_rest(m.start)
    bits = np.array([s.data_bits for s in m.sensors], dtype=float)
    init = build_initial_path(m, ctx.channel, state, ctx.jammers_xyh, bits)
    n = initial_horizon(init, state, m)
    p, kappa = stretch(init, n)
    problem = ScaProblem.build(m, ctx.channel, state, n, per_slot_jammers(ctx, p), bits)
    _, lxy, lz = update_masks(problem, p, None, None)
    return problem, linearize(problem, p, kappa, lxy, lz, problem.config.prox_data), p, kappa


def warm_replan(m: Mission, runs: int) -> tuple[dict[str, float], dict[str, Any]]:
    rp = Replanner(m)
    bits = np.array([float(s.data_bits) for s in m.sensors])
    cold = rp.replan(VehicleState.at_rest(m.start), estimates(m, 0.0), bits)
    tr = cold.trajectory
    state = VehicleState(t_s=float(tr.t_s[1]), p=tr.p[1], v=tr.v[1], a=tr.a[1])
    jams = estimates(m, state.t_s)
    results: list[PlanResult] = []

    def step() -> None:
        rp.last = cold  # every run is the same single step from the cold solution
        results.append(rp.replan(state, jams, bits))

    stats = timed(step, runs)
    last = results[-1]
    inside = _warm_parts(step, runs)
    # Where the time of one warm replan goes.
    ctx = context_for(m, jams, channel=rp.channel)
    box = m.box()
    ids = [s.id for s in m.sensors]
    parts: dict[str, Any] = {
        "attempts": "+".join(rp.last_trace),
        "corridors_ms": timed(
            lambda: find_corridors(
                ctx.channel,
                ctx.jammers_xyh,
                flight_height_m(m),
                box=box,
                sensor_ids=ids,
                jammer_radius_m=ctx.jammer_radius_m,
            ),
            runs,
        )["median_ms"],
        # Measured inside the warm replans (the pieces a warm replan actually runs):
        **inside,
        # Built by cold attempts only (a warm replan needs just the corridors): not on the warm path.
        "initial_path_cold_only_ms": timed(
            lambda: build_initial_path(
                m, ctx.channel, state, ctx.jammers_xyh, bits, jammer_radius_m=ctx.jammer_radius_m
            ),
            runs,
        )["median_ms"],
        "exact_check_ms": timed(lambda: check_trajectory(m, ctx.channel, last.trajectory, ctx.jammers_xyh, bits), runs)[
            "median_ms"
        ],
        "sca_iterations": last.stats.iterations,
        "feasible": last.feasible,
        "horizon_slots": last.trajectory.n_slots,
        "structure_builds": rp.pool.sparse_builds,
        "condensed_builds": rp.pool.dense_builds,
    }
    return stats, parts


def _warm_parts(step: Callable[[], None], runs: int) -> dict[str, float]:
    """Median ms per warm replan spent in the corridors, the subproblem solves and the exact checks."""
    spent: dict[str, float] = {"corridors": 0.0, "subproblem": 0.0, "exact_check": 0.0}
    patched = [
        (pipeline_plan, "cut_corridors", "corridors"),
        (PlanRun, "check", "exact_check"),
        (DenseWithSparseFallback, "solve", "subproblem"),
    ]
    originals = [(obj, name, getattr(obj, name)) for obj, name, _ in patched]

    def wrap(fn: Callable[..., Any], label: str) -> Callable[..., Any]:
        def inner(*args: Any, **kwargs: Any) -> Any:
            t0 = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                spent[label] += (time.perf_counter() - t0) * 1e3

        return inner

    samples: dict[str, list[float]] = {k: [] for k in spent}
    try:
        for (obj, name, label), (_, _, fn) in zip(patched, originals, strict=True):
            setattr(obj, name, wrap(fn, label))
        for _ in range(runs):
            for k in spent:
                spent[k] = 0.0
            step()
            for k, v in spent.items():
                samples[k].append(v)
    finally:
        for obj, name, fn in originals:
            setattr(obj, name, fn)
    return {f"in_replan_{k}_ms": float(np.median(v)) for k, v in samples.items()}


def _cold_solve(solver: DenseDaqpSolver, problem: ScaProblem, lin: Linearization) -> None:
    solver.forget()
    solver.solve(problem, lin)


class _Timed:
    """A subproblem solver that records the ms of every solve."""

    def __init__(self, solver: QpSolver, out: list[float]) -> None:
        self.solver = solver
        self.out = out

    @property
    def last_infeasible(self) -> bool:
        return self.solver.last_infeasible

    def compatible(self, problem: ScaProblem) -> bool:
        return self.solver.compatible(problem)

    def solve(self, problem: ScaProblem, lin: Linearization) -> Any:
        t0 = time.perf_counter()
        try:
            return self.solver.solve(problem, lin)
        finally:
            self.out.append((time.perf_counter() - t0) * 1e3)


def sca_iterations(problem: ScaProblem, lin: Linearization, p: Any, kappa: Any, runs: int) -> dict[str, Any]:
    """One SCA subproblem: dense DAQP (cold, and per iteration of a whole run) and sparse PIQP."""
    cond = DenseDaqpSolver(problem)

    def cold() -> None:
        cond.forget()
        cond.solve(problem, lin)

    cold_stats = timed(cold, runs)
    # Per iteration of Algorithm 4 on this subproblem: each iteration starts from the last one's active set.
    per_iter: list[float] = []
    iters: list[int] = []
    for _ in range(max(runs // 5, 3)):
        solver = _Timed(SolverPool(QpBackend.DENSE_DAQP).get(problem), per_iter)
        out = run_sca(problem, p, kappa, solver, max_iters=50, tol=1e-3)
        iters.append(out.iterations)
    sparse = SparsePiqpSolver(problem)
    sparse.solve(problem, lin)
    arr = np.asarray(per_iter)
    return {
        "condensed_cold": cold_stats,
        "condensed_per_sca_iteration": {
            "median_ms": float(np.median(arr)),
            "p95_ms": float(np.percentile(arr, 95)),
            "runs": int(arr.size),
            "sca_iterations": int(np.median(iters)),
        },
        "sparse_piqp": timed(lambda: sparse.solve(problem, lin), runs),
    }


def bspline_eval(m: Mission, runs: int) -> dict[str, float]:
    res = plan_mission(m)
    tr = res.trajectory
    spline = UniformBSpline.from_states(tr.p, tr.v, tr.a, 0.0, tr.slot_s)
    ts = np.linspace(0.0, spline.t_end_s, 1000)
    per_call = []
    for _ in range(runs):
        t0 = time.perf_counter()
        for t in ts:
            spline.evaluate(float(t))
        per_call.append((time.perf_counter() - t0) * 1e3 / ts.size)
    arr = np.asarray(per_call)
    return {"median_ms": float(np.median(arr)), "p95_ms": float(np.percentile(arr, 95)), "runs": runs}


def synthetic_mission(n_slots: int, n_sensors: int, n_obstacles: int, seed: int) -> Mission:
    """A transit of about n_slots slots at ~20 m/s with SNs near the line and obstacles around it."""
    rng = np.random.default_rng(seed)
    length = 20.0 * n_slots
    sensors = [
        {
            "id": f"sn{k}",
            "position": [float(length * (k + 1) / (n_sensors + 1)), float(rng.uniform(-60, 60)), 0.0],
            "tx_power_mw": 500.0,
            "data_bits": 50000,
        }
        for k in range(n_sensors)
    ]
    obstacles: list[dict[str, Any]] = []
    while len(obstacles) < n_obstacles:
        x, y = float(rng.uniform(0.05, 0.95) * length), float(rng.uniform(-150, 150))
        if abs(y) < 45.0:
            continue  # keep the straight reference line itself clear
        obstacles.append({"id": f"o{len(obstacles)}", "center": [x, y], "radius_m": 15.0, "height_m": 80.0})
    base = load_mission(MISSION).model_dump(mode="json")
    base.update(
        name=f"synthetic-{n_slots}-{n_sensors}-{n_obstacles}",
        goal=[length, 0.0, 30.0],
        sensors=sensors,
        obstacles=obstacles,
        sim=None,
    )
    return parse_mission(base)


def scaling(runs: int, sizes: tuple[int, ...], seed: int = 11) -> list[dict[str, Any]]:
    rows = []
    for n in sizes:
        for k in (1, 4, 8):
            for mo in (5, 20):
                m = synthetic_mission(n, k, mo, seed)
                ctx = context_for(m, None)
                state = VehicleState.at_rest(m.start)
                s = np.linspace(0.0, 1.0, n + 1)[:, None]
                p = np.asarray(m.start) + s * (np.asarray(m.goal) - np.asarray(m.start))
                bits = np.array([x.data_bits for x in m.sensors], dtype=float)
                problem = ScaProblem.build(m, ctx.channel, state, n, ctx.jammers_xyh, bits)
                kappa = np.zeros((k, n + 1), dtype=bool)
                for i, sn in enumerate(m.sensors):
                    kappa[i] = np.abs(p[:, 0] - sn.position[0]) < 60.0
                kappa[:, 0] = False
                _, lxy, lz = update_masks(problem, p, None, None)
                lin = linearize(problem, p, kappa, lxy, lz, problem.config.prox_data)
                t0 = time.perf_counter()
                solver = SparsePiqpSolver(problem)
                build_ms = (time.perf_counter() - t0) * 1e3
                try:
                    solver.solve(problem, lin)  # first solve includes the solver's setup
                    stats = timed(partial(solver.solve, problem, lin), runs)
                except SolverFailed as exc:
                    rows.append(
                        {
                            "N": n,
                            "sensors": k,
                            "obstacles": mo,
                            "build_ms": build_ms,
                            "failed": str(exc),
                            "variables": solver.layout.n_var,
                            "rows": solver.n_rows + solver.n_eq,
                        }
                    )
                    continue
                cond: dict[str, Any] = {}
                if n <= DENSE_MAX_SLOTS:
                    dense = DenseDaqpSolver(problem)
                    try:
                        cond["condensed_cold_ms"] = timed(partial(_cold_solve, dense, problem, lin), runs)["median_ms"]
                        cond["condensed_warm_ms"] = timed(partial(dense.solve, problem, lin), runs)["median_ms"]
                    except SolverFailed as exc:
                        cond["condensed_failed"] = str(exc)
                rows.append(
                    {
                        **cond,
                        "N": n,
                        "sensors": k,
                        "obstacles": mo,
                        "build_ms": build_ms,
                        "solve_median_ms": stats["median_ms"],
                        "solve_p95_ms": stats["p95_ms"],
                        "ipm_iterations": solver.last_iterations,
                        "variables": solver.layout.n_var,
                        "rows": solver.n_rows + solver.n_eq,
                    }
                )
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=30)
    ap.add_argument("--quick", action="store_true", help="fewer runs and a smaller scaling table")
    ap.add_argument("--record", action="store_true", help="fly every mission again before replaying")
    ap.add_argument("--speedup", type=float, default=1.0, help="speed-up of the flights flown (default 1)")
    ap.add_argument("--closed-loop-only", action="store_true", help="only the replay of the recorded flights")
    ap.add_argument("--from-records", type=Path, default=None, metavar="DIR",
                    help="store the PX4 flights of a bench.closed_loop run (DIR/<mission>-px4) first")
    args = ap.parse_args(argv)
    if args.from_records is not None:
        keep_closed_loop_flights(args.from_records)
    runs = 5 if args.quick else max(args.runs, 1)
    cpu = cpu_model()
    print(f"CPU: {cpu}")
    flights = [stored_flight(p, record=args.record, speedup=args.speedup)
               for p in sorted(MISSIONS_DIR.glob("*.json"))]
    loop = closed_loop(flights, [replay_flight(f) for f in flights])
    _print_closed_loop(loop)
    doc: dict[str, Any] = {"cpu": cpu, "replan_closed_loop": loop}
    if not args.closed_loop_only:
        doc.update(single_step(runs, quick=args.quick))
    elif OUT.exists():
        # The replay alone: the detail measurements of the last full run stay, marked as such.
        kept = {k: v for k, v in json.loads(OUT.read_text()).items() if k not in doc}
        doc.update(kept, details_from_an_earlier_run=bool(kept))
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(doc, indent=1) + "\n")
    print(f"-> {OUT.relative_to(ROOT)}")
    return 0


def single_step(runs: int, *, quick: bool) -> dict[str, Any]:
    """The detail measurements (a)-(d) and the scaling table on paper-dynamic-jamming."""
    m = load_mission(MISSION)
    cold = timed(lambda: plan_mission(m), runs)
    warm, parts = warm_replan(m, runs)
    problem, lin, p0, kappa0 = first_subproblem(m)
    iteration = sca_iterations(problem, lin, p0, kappa0, runs)
    fast = iteration["condensed_per_sca_iteration"]
    ref = timed(lambda: ReferenceCvxpySolver().solve(problem, lin), runs)
    spline = bspline_eval(m, runs)
    sizes = (50, 100) if quick else (50, 100, 200, 400)
    table = scaling(3 if quick else 5, sizes)
    ratio = ref["median_ms"] / fast["median_ms"]
    doc = {
        "mission": m.name,
        "horizon_slots": problem.n_slots,
        "cold_plan": cold,
        "warm_replan_single_step": warm,
        "warm_replan_breakdown": parts,
        "sca_iteration_fast": fast,
        "sca_iteration_fast_detail": iteration,
        "sca_iteration_cvxpy": ref,
        "fast_vs_cvxpy": ratio,
        "fast_cold_vs_cvxpy": ref["median_ms"] / iteration["condensed_cold"]["median_ms"],
        "piqp_vs_cvxpy": ref["median_ms"] / iteration["sparse_piqp"]["median_ms"],
        "bspline_evaluate": spline,
        "scaling": table,
        "targets": TARGETS,
        "met": {
            "warm_replan_ms": warm["median_ms"] <= TARGETS["warm_replan_ms"],
            "cold_plan_ms": cold["median_ms"] <= TARGETS["cold_plan_ms"],
            "fast_vs_cvxpy": ratio >= TARGETS["fast_vs_cvxpy"],
        },
    }
    print(f"mission {m.name}, N = {problem.n_slots} slots, {runs} runs")
    print(f"{'measurement':<34}{'median ms':>12}{'p95 ms':>12}{'target':>12}")
    for label, st, target in (
        ("(a) cold plan", cold, f"<= {TARGETS['cold_plan_ms']:g}"),
        ("(b) warm replan, one step", warm, f"<= {TARGETS['warm_replan_ms']:g}"),
        ("(c) SCA iteration, fast (DAQP)", fast, ""),
        ("(c) subproblem, DAQP cold start", iteration["condensed_cold"], ""),
        ("(c) subproblem, sparse PIQP", iteration["sparse_piqp"], ""),
        ("(c) SCA iteration, CVXPY+Clarabel", ref, ""),
        ("(d) B-spline evaluate", spline, ""),
    ):
        print(f"{label:<34}{st['median_ms']:>12.3f}{st['p95_ms']:>12.3f}{target:>12}")
    print(f"fast vs CVXPY per iteration: {ratio:.1f}x (target >= {TARGETS['fast_vs_cvxpy']:g}x)")
    print(
        "warm replan breakdown: "
        + ", ".join(f"{k}={v:.2f}" if isinstance(v, float) else f"{k}={v}" for k, v in parts.items())
    )
    print(
        f"{'N':>5}{'SNs':>5}{'obst':>6}{'vars':>7}{'rows':>7}{'build ms':>10}{'PIQP ms':>10}{'p95':>9}{'IPM it':>8}"
        f"{'DAQP cold':>11}{'DAQP warm':>11}"
    )
    for r in table:
        if "failed" in r:
            print(f"{r['N']:>5}{r['sensors']:>5}{r['obstacles']:>6}{r['variables']:>7}{r['rows']:>7}  {r['failed']}")
            continue
        print(
            f"{r['N']:>5}{r['sensors']:>5}{r['obstacles']:>6}{r['variables']:>7}{r['rows']:>7}{r['build_ms']:>10.2f}"
            f"{r['solve_median_ms']:>10.2f}{r['solve_p95_ms']:>9.2f}{r['ipm_iterations']:>8}"
            f"{r.get('condensed_cold_ms', float('nan')):>11.2f}{r.get('condensed_warm_ms', float('nan')):>11.2f}"
        )
    return doc


if __name__ == "__main__":
    raise SystemExit(main())
