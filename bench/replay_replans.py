"""Closed-loop replan replay: ``python -m bench.replay_replans (--log planner.jsonl | --fly mission.json)``.

Replays the replans of a recorded flight (``<out>/planner.jsonl`` of ``companion
simulate``; the mission is ``<out>/mission.json`` next to it unless ``--mission``)
in sequence through ONE :class:`~companion.planning.replanner.Replanner`, as the
runtime's planner worker does. Per logged replan it takes the logged start time,
jammer estimates and data still missing (SNs the runtime had marked unservable
are zeroed, as the runtime does before it asks). The start state is taken on the
replay's own previous feasible plan at that time (the B-spline the setpoint
stream flies, as the runtime takes it), or, when there is none or it is more than
``--reanchor-m`` from the logged start, the logged start position with velocity
and acceleration from the finite differences of the logged path.

Prints p50/p95/max solve ms, how often the warm start was used and accepted,
feasibility, and a cProfile summary of where the time goes. ``--fly`` first runs
``companion simulate MISSION --speedup 5 --no-report`` into a temporary folder.
A benchmark, not a test: the numbers depend on the machine and its load.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import json
import pstats
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from companion.planning.bspline import UniformBSpline
from companion.planning.replanner import HORIZON_SLOTS, Replanner
from companion.planning.types import JammerEstimate, PlanResult, VehicleState
from companion.runtime.replan_loop import AHEAD_BUDGET_MS
from uavdc.mission import Mission, load_mission

# The runtime takes an SN back only after this many replans in a row found a corridor for it.
SERVABLE_AGAIN_REPLANS = 3


@dataclass(frozen=True, slots=True)
class LoggedReplan:
    """The inputs of one logged replan."""

    t_s: float
    p0: np.ndarray  # (3,) logged start position
    path: np.ndarray  # (M, 3) logged plan positions (may be just the start)
    slot_s: float
    jammers: list[JammerEstimate]
    bits_remaining: np.ndarray
    unservable_ids: frozenset[str]  # SNs this replan reported without a corridor
    logged_ms: float
    ahead: bool = False  # the flight's first plan, the whole mission from the hover (``kind`` "ahead")


def read_log(path: Path, mission: Mission) -> list[LoggedReplan]:
    index = {j.id: i for i, j in enumerate(mission.jammers)}
    out: list[LoggedReplan] = []
    for line in path.read_text().splitlines():
        if not line.strip():
            continue
        doc = json.loads(line)
        rows = np.asarray(doc.get("path") or [], dtype=float).reshape(-1, 4)
        if rows.shape[0] == 0:
            continue  # a failed replan logs no start position
        jams = [
            JammerEstimate(
                index=index[j["id"]],
                position=np.asarray(j["position"], dtype=float),
                velocity=np.asarray(j.get("velocity", [0.0, 0.0]), dtype=float),
                height_m=mission.jammers[index[j["id"]]].height_m,
                radius_m=float(j.get("radius_m", 0.0)),
            )
            for j in doc.get("jammers", [])
            if j["id"] in index
        ]
        slot = float(rows[1, 0] - rows[0, 0]) if rows.shape[0] > 1 else mission.planner.slot_s
        out.append(
            LoggedReplan(
                t_s=float(doc["t_s"]),
                p0=rows[0, 1:],
                path=rows[:, 1:],
                slot_s=slot,
                jammers=jams,
                bits_remaining=np.asarray(doc["bits_remaining"], dtype=float),
                unservable_ids=frozenset(c["sensor_id"] for c in doc.get("corridors", []) if "unservable" in c),
                logged_ms=float(doc.get("solve_ms", float("nan"))),
                ahead=doc.get("kind") == "ahead",
            )
        )
    return out


# The replay reads the start and the next two slots of a logged path (start state, slot length).
REPLAY_PATH_ROWS = 3
# Of a logged jammer estimate, what the planner was given (the covariance and the tracker's own
# estimate are for the review).
JAMMER_FIELDS = ("id", "position", "velocity", "radius_m")


def trim_record(doc: dict[str, Any]) -> dict[str, Any]:
    """A ``planner.jsonl`` record with only what :func:`read_log` needs of its bulky fields.

    The path keeps its first ``REPLAY_PATH_ROWS`` rows (and says how many it had in
    ``path_slots``, unless the record already says), corridors keep their sensor ids and
    unservable reasons but not their polygons, jammer estimates keep what the planner was given
    (``JAMMER_FIELDS``); every other field is kept as logged. A trimmed log replays exactly as the
    full one, and trimming again changes nothing.
    """
    out = dict(doc)
    path = doc.get("path")
    if isinstance(path, list):
        out["path"] = path[:REPLAY_PATH_ROWS]
        out.setdefault("path_slots", max(len(path) - 1, 0))
    corridors = doc.get("corridors")
    if isinstance(corridors, list):
        out["corridors"] = [{k: v for k, v in c.items() if k != "polygon"} for c in corridors if isinstance(c, dict)]
    jammers = doc.get("jammers")
    if isinstance(jammers, list):
        out["jammers"] = [{k: v for k, v in j.items() if k in JAMMER_FIELDS} for j in jammers if isinstance(j, dict)]
    return out


def finite_difference_state(rec: LoggedReplan) -> VehicleState:
    """Start state from the logged path alone: v and a by forward differences of the slot positions."""
    p = rec.path
    d = rec.slot_s
    v = (p[1] - p[0]) / d if p.shape[0] > 1 else np.zeros(3)
    a = (p[2] - 2.0 * p[1] + p[0]) / (d * d) if p.shape[0] > 2 else np.zeros(3)
    return VehicleState(t_s=rec.t_s, p=rec.p0.copy(), v=v, a=a)


def state_on(plan: PlanResult, start: VehicleState, t_s: float) -> VehicleState | None:
    """The commanded state at t_s on the B-spline of ``plan`` (started from ``start``), as the runtime takes it."""
    tr = plan.trajectory
    if tr.p.shape[0] < 2 or t_s > float(tr.t_s[-1]):
        return None
    spline = UniformBSpline.from_states(tr.p, tr.v, tr.a, float(tr.t_s[0]), tr.slot_s, (start.p, start.v, start.a))
    p, v, a = spline.evaluate(t_s)
    return VehicleState(t_s=t_s, p=np.array(p), v=np.array(v), a=np.array(a))


@dataclass(frozen=True, slots=True)
class ReplayRow:
    t_s: float
    ms: float  # wall clock
    cpu_ms: float  # process CPU time (less sensitive to other load on the machine)
    logged_ms: float
    warm_offered: bool
    path_kind: str  # the replanner's attempts, e.g. "warm+ok", "warm+cold+ok", "cold+ok+compress"
    feasible: bool
    iterations: int
    n_slots: int
    reason: str
    status: str = ""  # the plan's solve status ("budget": the time budget ended it)


def replay(
    mission: Mission,
    records: list[LoggedReplan],
    *,
    reanchor_m: float,
    limit: int | None = None,
    horizon_slots: int | None = HORIZON_SLOTS,
    budget_ms: float | None = None,
) -> Iterator[ReplayRow]:
    rp = Replanner(mission, horizon_slots=horizon_slots)
    ids = [s.id for s in mission.sensors]
    unservable: set[str] = set()
    streak: dict[str, int] = {}
    last: tuple[PlanResult, VehicleState] | None = None
    for i, rec in enumerate(records):
        if limit is not None and i >= limit:
            break
        state: VehicleState | None = None
        if last is not None:
            state = state_on(last[0], last[1], rec.t_s)
            if state is not None and float(np.linalg.norm(state.p - rec.p0)) > reanchor_m:
                state = None
        if state is None:
            state = finite_difference_state(rec)
        bits = rec.bits_remaining.copy()
        for k, sid in enumerate(ids):
            if sid in unservable:
                bits[k] = 0.0
        warm_offered = rp.warm_start(state) is not None
        t0, c0 = time.perf_counter(), time.process_time()
        if rec.ahead:
            res = rp.plan_ahead(state, rec.jammers, bits, budget_ms=AHEAD_BUDGET_MS)
        elif budget_ms is None:
            res = rp.replan(state, rec.jammers, bits)
        else:
            res = rp.replan(state, rec.jammers, bits, budget_ms=budget_ms)
        ms = (time.perf_counter() - t0) * 1e3
        cpu_ms = (time.process_time() - c0) * 1e3
        if res.feasible:
            last = (res, state)
        # The runtime's unservable bookkeeping (skip at once, take back after a streak).
        for k, sid in enumerate(ids):
            if sid in rec.unservable_ids and rec.bits_remaining[k] > 0:
                unservable.add(sid)
                streak[sid] = 0
            elif sid in unservable:
                streak[sid] = streak.get(sid, 0) + 1
                if streak[sid] >= SERVABLE_AGAIN_REPLANS:
                    unservable.discard(sid)
        yield ReplayRow(
            t_s=rec.t_s,
            ms=ms,
            cpu_ms=cpu_ms,
            logged_ms=rec.logged_ms,
            warm_offered=warm_offered,
            path_kind="+".join(getattr(rp, "last_trace", ())) or "?",
            feasible=res.feasible,
            iterations=res.stats.iterations,
            n_slots=res.trajectory.n_slots,
            reason=res.reasons[0] if res.reasons else "",
            status=res.stats.status,
        )


def fly(mission_path: Path, out: Path, speedup: float) -> Path:
    cmd = ["companion", "simulate", str(mission_path), "--out", str(out), "--speedup", str(speedup), "--no-report"]
    cmd.append("--quiet")
    print("flying:", " ".join(cmd), flush=True)
    subprocess.run(cmd, check=True)
    return out / "planner.jsonl"


def classify(trace: str) -> str:
    """The replanner's attempts in short: which attempt gave the answer, and helpers used."""
    words = [w for w in trace.split("+") if w and not w.startswith("!")]
    attempts = [w for w in words if w in ("warm", "rewarm", "cold")]
    if not attempts:
        return trace or "?"
    kind = attempts[0] if len(attempts) == 1 else f"{attempts[0]}->{attempts[-1]}"
    if attempts[0] == "warm" and any(w.startswith("head") for w in words):
        kind = kind.replace("warm", "warm(head)", 1)
    if "fallback" in words:
        kind += "+cvxpy"
    if "compress" in words:
        kind += "+compress"
    return kind


def summary(rows: list[ReplayRow]) -> dict[str, Any]:
    ms = np.array([r.ms for r in rows])
    cpu = np.array([r.cpu_ms for r in rows])
    logged = np.array([r.logged_ms for r in rows])
    kinds: dict[str, int] = {}
    for r in rows:
        kind = classify(r.path_kind)
        kinds[kind] = kinds.get(kind, 0) + 1
    return {
        "replans": len(rows),
        "p50_ms": float(np.percentile(ms, 50)),
        "p95_ms": float(np.percentile(ms, 95)),
        "max_ms": float(np.max(ms)),
        "cpu_p50_ms": float(np.percentile(cpu, 50)),
        "cpu_p95_ms": float(np.percentile(cpu, 95)),
        "cpu_max_ms": float(np.max(cpu)),
        "logged_p50_ms": float(np.nanpercentile(logged, 50)),
        "logged_p95_ms": float(np.nanpercentile(logged, 95)),
        "warm_offered": sum(r.warm_offered for r in rows),
        "kinds": kinds,
        "feasible": sum(r.feasible for r in rows),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    src = ap.add_mutually_exclusive_group(required=True)
    src.add_argument("--log", type=Path, help="a recorded planner.jsonl")
    src.add_argument("--fly", type=Path, help="fly this mission first (companion simulate) and replay its log")
    ap.add_argument("--mission", type=Path, help="mission file (default: mission.json next to the log)")
    ap.add_argument("--speedup", type=float, default=5.0)
    ap.add_argument("--limit", type=int, default=None, help="replay only the first N replans")
    ap.add_argument("--reanchor-m", type=float, default=5.0, help="beyond this the logged start is used")
    ap.add_argument("--profile-lines", type=int, default=25)
    ap.add_argument("--horizon-slots", type=int, default=HORIZON_SLOTS, help="receding head (0 = whole horizon)")
    ap.add_argument("--budget-ms", type=float, default=None, help="time budget per replan (default: the replanner's)")
    ap.add_argument("--rows", action="store_true", help="print one line per replan")
    ap.add_argument("--json", type=Path, help="write the summary here")
    args = ap.parse_args(argv)
    if args.fly is not None:
        tmp = Path(tempfile.mkdtemp(prefix="replay-"))
        log = fly(args.fly, tmp, args.speedup)
        mission_path = args.mission or args.fly
    else:
        log = args.log
        mission_path = args.mission or log.parent / "mission.json"
    mission = load_mission(mission_path)
    records = read_log(log, mission)
    if not records:
        print(f"no replans with a start position in {log}", file=sys.stderr)
        return 1
    prof = cProfile.Profile()
    prof.enable()
    horizon = args.horizon_slots if args.horizon_slots > 0 else None
    opts = {"reanchor_m": args.reanchor_m, "limit": args.limit, "horizon_slots": horizon, "budget_ms": args.budget_ms}
    rows = list(replay(mission, records, **opts))
    prof.disable()
    if args.rows:
        print(
            f"{'t_s':>8}{'ms':>9}{'cpu':>9}{'logged':>9}  {'warm?':<6}{'kind':<22}{'feas':<6}{'it':>3}{'N':>5}  reason"
        )
        for r in rows:
            print(
                f"{r.t_s:>8.1f}{r.ms:>9.1f}{r.cpu_ms:>9.1f}{r.logged_ms:>9.1f}  {r.warm_offered!s:<6}{r.path_kind:<22}"
                f"{r.feasible!s:<6}{r.iterations:>3}{r.n_slots:>5}  {r.reason[:70]}"
            )
    doc = summary(rows)
    doc.update(mission=mission.name, log=str(log))
    print(
        f"{mission.name}: {doc['replans']} replans; solve ms p50 {doc['p50_ms']:.1f}, p95 {doc['p95_ms']:.1f}, "
        f"max {doc['max_ms']:.1f} (logged in flight: p50 {doc['logged_p50_ms']:.1f}, p95 {doc['logged_p95_ms']:.1f})"
    )
    print(f"CPU ms: p50 {doc['cpu_p50_ms']:.1f}, p95 {doc['cpu_p95_ms']:.1f}, max {doc['cpu_max_ms']:.1f}")
    print(
        f"warm start offered {doc['warm_offered']}/{doc['replans']}; plans by kind {doc['kinds']}; "
        f"feasible {doc['feasible']}/{doc['replans']}"
    )
    buf = io.StringIO()
    pstats.Stats(prof, stream=buf).sort_stats("cumulative").print_stats(args.profile_lines)
    print(buf.getvalue())
    if args.json is not None:
        args.json.write_text(json.dumps(doc, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
