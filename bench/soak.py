"""Fault soak: ``python -m bench.soak [--flights N] [--speedup K] [--resume]``.

Flies N seeded closed-loop SITL flights, each with the faults of
:func:`bench.faultplan.make_plan` (packet loss each way, latency, 2 s telemetry
dropouts, a 20 m GPS glitch, a jammer crossing the path), and classifies every
flight from its summary (and the end of its tlog) as

* ``completed`` — landed at the goal (the mission's own end);
* ``safe`` — ended in a documented safe state (HOLD, RTL, LAND, ABORT with the vehicle
  landed, landing, returning or holding by itself), the state and the reason noted;
* ``unsafe`` — anything else: no summary (crash), clearance < 0 (eq. 44, on the true track:
  the reported one less the GPS glitch's offset while it is on), or the vehicle
  still airborne in the companion's control mode with nobody commanding it.

Every flight is a Dask task (:mod:`bench.campaign`: ``--workers N`` locally, ``--scheduler URL``
on a cluster); the classification runs on the worker, next to the record. One JSON line per
flight goes to ``OUT/soak.jsonl`` as it lands (``--resume`` skips the seeds already there;
``--table-only`` flies nothing), then the table to ``OUT/soak.json`` and ``soak.md``
(``--out bench/results`` rewrites the committed ones). A flight the cluster could not fly (its task
failed twice, its worker died twice) is an ``error`` row, not a verdict on the companion; one that
did not complete while its setpoint stream shows a starved machine is flown once more (the link
faults are on purpose here, so only the setpoint timing counts as starvation). Records of
completed flights are deleted unless ``--keep-all``; every other record stays in ``--records``
(on the worker that flew it), and its mission is written to ``OUT/soak-missions/seed-NNN.json``, so
``companion simulate OUT/soak-missions/seed-NNN.json --out NEW --speedup K --autopilot A``
replays it.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import platform
import re
import shutil
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

from bench.faultplan import FaultPlan, apply_plan, make_plan
from bench.flight import FlightRecord
from bench.judge import flight_timing, starvation_signs
from bench.runlog import RUNS, Job, RunLog
from bench.steps import Step, record_steps

__all__ = ["EndState", "Verdict", "classify", "end_state", "main", "render_markdown", "soak_table", "true_clearance_m"]

ROOT = Path(__file__).resolve().parent.parent
RESULTS = RUNS / "soak"
SAFE_PHASES = ("HOLD", "RTL", "LAND", "ABORT")
# Modes in which the autopilot flies (or lands) by itself: safe for a vehicle nobody commands.
AUTONOMOUS_SAFE_MODES = frozenset({"AUTO.LAND", "AUTO.RTL", "AUTO.LOITER", "LAND", "RTL", "LOITER", "BRAKE",
                                   "POSHOLD"})
_PHASE_EVENT = re.compile(r"^(\w+) -> (\w+)")
MAV_LANDED_STATE_ON_GROUND = 1
GLITCH_EDGE_S = 0.15


@dataclass(frozen=True, slots=True)
class EndState:
    """The vehicle at the end of the record (last autopilot HEARTBEAT / EXTENDED_SYS_STATE / position)."""

    mode: str
    ours: bool  # the companion's control mode (OFFBOARD / GUIDED)
    armed: bool
    on_ground: bool
    h_m: float

    @property
    def airborne(self) -> bool:
        return self.armed and not self.on_ground and self.h_m > 0.5


@dataclass(frozen=True, slots=True)
class Verdict:
    kind: str  # "completed" | "safe" | "unsafe"
    state: str  # the final state: DONE, a safe phase (and the vehicle's mode), or what went wrong
    reason: str


def _phase_path(events: Iterable[dict[str, Any]]) -> list[str]:
    out = []
    for e in events:
        if e.get("kind") == "phase":
            m = _PHASE_EVENT.match(str(e.get("text", "")))
            if m:
                out.append(m.group(2))
    return out


def failsafe_counts(events: Sequence[dict[str, Any]]) -> dict[str, int]:
    """How often the flight held, re-engaged, returned, or refused a setpoint (from the summary's events)."""
    path = _phase_path(events)
    return {
        "hold": path.count("HOLD"),
        "rtl": path.count("RTL"),
        "reengage": sum(1 for e in events if e.get("kind") == "failsafe" and "re-engaging" in str(e.get("text"))),
        "guard": sum(1 for e in events if e.get("kind") == "guard"),
    }


def classify(summary: dict[str, Any] | None, error: str | None, end: EndState | None) -> Verdict:
    """completed / safe (which state) / unsafe (why), from one flight's summary and end state."""
    if summary is None:
        return Verdict("unsafe", "crashed", f"no summary: {error or 'unknown error'}")
    clearance = summary.get("min_clearance_m")
    if clearance is None or not isinstance(clearance, int | float) or math.isnan(clearance):
        return Verdict("unsafe", "no track", "no flown track to measure clearance on")
    if clearance < 0:
        return Verdict("unsafe", "obstacle", f"clearance {clearance:.2f} m < 0 (eq. 44 violated)")
    outcome = str(summary.get("outcome", ""))
    if summary.get("completed"):
        return Verdict("completed", "DONE", outcome)
    final = str(summary.get("final_phase", ""))
    path = _phase_path(summary.get("events") or [])
    safe_seen = [p for p in path if p in SAFE_PHASES]
    if final in SAFE_PHASES:
        state = final
    elif final == "DONE" and safe_seen:
        state = f"{safe_seen[-1]} (landed)"
    else:
        return Verdict("unsafe", final or "unknown", f"not completed and not in a safe state: {outcome}")
    if end is not None and end.airborne:
        if end.ours or end.mode not in AUTONOMOUS_SAFE_MODES:
            return Verdict("unsafe", f"{state}, airborne in {end.mode}",
                           f"airborne at {end.h_m:.0f} m in {end.mode} with nobody commanding: {outcome}")
        state = f"{state}, vehicle {end.mode} at {end.h_m:.0f} m"
    elif end is not None:
        state = f"{state}, on the ground"
    return Verdict("safe", state, outcome)


def end_state(out: Path) -> EndState | None:
    """The vehicle's last reported state in ``out/flight.tlog`` (None if the log holds no autopilot heartbeat)."""
    from companion.review.tlog_reader import read_tlog
    from companion.runtime.autopilot import adapter_for
    from uavdc.dialect import uavdc as mavlink

    path = out / "flight.tlog"
    if not path.exists():
        return None
    data = read_tlog(path, ["HEARTBEAT", "EXTENDED_SYS_STATE", "LOCAL_POSITION_NED"])
    hb = data.get("HEARTBEAT")
    if hb is None:
        return None
    hb = hb[(hb["_sys"] == 1) & (hb["_comp"] == 1)]
    if len(hb) == 0:
        return None
    last = hb[-1]
    msg = SimpleNamespace(autopilot=int(last["autopilot"]), base_mode=int(last["base_mode"]),
                          custom_mode=int(last["custom_mode"]))
    mode = adapter_for(msg, (1, 1)).decode_mode(msg)
    ext = data.get("EXTENDED_SYS_STATE")
    on_ground = ext is not None and int(ext[-1]["landed_state"]) == MAV_LANDED_STATE_ON_GROUND
    lp = data.get("LOCAL_POSITION_NED")
    h = -float(lp[-1]["z"]) if lp is not None else math.nan
    return EndState(mode=mode.name, ours=mode.ours, armed=bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED),
                    on_ground=on_ground, h_m=h)


def true_clearance_m(out: Path) -> float | None:
    """Smallest eq. (44) margin of the *true* track: the reported one with the GPS glitch's offset taken out.

    The summary's ``min_clearance_m`` is over reported positions, so a glitch shows as a jump of its offset;
    the SITL knows the offset and when it was on (vehicle time), so the true track is recoverable.
    """
    from companion.review.metrics import clearance_margin_m
    from companion.review.record import load_record
    from uavdc.mission import load_mission

    mission = load_mission(out / "mission.json")
    if not mission.obstacles:
        return None
    track = load_record(out, mission=mission).track
    if track is None or len(track.t_s) == 0:
        return None
    g = mission.sim.faults.gps_glitch if mission.sim is not None else None
    p = track.p if g is None else unglitch(track.t_s, track.p, g.start_s, g.duration_s, g.offset_m)
    return float(np.min(clearance_margin_m(p, mission)))


def clearance_detail(out: Path) -> str:
    """Where and when the true track came closest, and the largest setpoint step in the 5 s before.

    A setpoint step of tens of metres there means the vehicle was chasing a jump in its commands.
    """
    from companion.planning.obstacles import point_margins_m
    from companion.review.record import load_record
    from companion.review.tlog_reader import read_tlog
    from uavdc.mission import load_mission

    mission = load_mission(out / "mission.json")
    track = load_record(out, mission=mission).track
    if track is None or not mission.obstacles or len(track.t_s) == 0:
        return ""
    g = mission.sim.faults.gps_glitch if mission.sim is not None else None
    p = track.p if g is None else unglitch(track.t_s, track.p, g.start_s, g.duration_s, g.offset_m)
    margins = point_margins_m(p, mission)
    i = int(np.argmin(margins.min(axis=1)))
    t, ob = float(track.t_s[i]), mission.obstacles[int(np.argmin(margins[i]))].id
    text = f"closest at t = {t:.1f} s to {ob}"
    sp = read_tlog(out / "flight.tlog", ["SET_POSITION_TARGET_LOCAL_NED"]).get("SET_POSITION_TARGET_LOCAL_NED")
    if sp is not None:
        ts = sp["time_boot_ms"] / 1e3
        sel = (ts >= t - 5.0) & (ts <= t)
        if int(np.sum(sel)) > 1:
            xy = np.column_stack([sp["x"][sel], sp["y"][sel]]).astype(float)
            step = float(np.max(np.linalg.norm(np.diff(xy, axis=0), axis=1)))
            text += f", largest setpoint step in the 5 s before {step:.0f} m"
    if g is not None:
        text += f" (GPS glitch {g.start_s:.0f}-{g.start_s + g.duration_s:.0f} s)"
    return text


def unglitch(t_s: np.ndarray, p: np.ndarray, start_s: float, duration_s: float,
             offset_m: Sequence[float]) -> np.ndarray:
    """Reported positions less a glitch offset where it was on.

    A sample stamped within GLITCH_EDGE_S of the window's edges may fall either side (the stamp and the
    SITL's fault clock are rounded differently); it gets whichever reading continues the track before it.
    """
    off = np.asarray(offset_m, dtype=float)
    out = np.array(p, dtype=float, copy=True)
    end = start_s + duration_s
    inside = (t_s >= start_s + GLITCH_EDGE_S) & (t_s < end - GLITCH_EDGE_S)
    out[inside] -= off
    edge = np.flatnonzero(((t_s >= start_s - GLITCH_EDGE_S) & (t_s < start_s + GLITCH_EDGE_S))
                          | ((t_s >= end - GLITCH_EDGE_S) & (t_s < end + GLITCH_EDGE_S)))
    for i in edge:
        if i == 0:
            continue
        prev = out[i - 1]
        if np.linalg.norm(out[i] - off - prev) < np.linalg.norm(out[i] - prev):
            out[i] -= off
    return out


def companion_texts(out: Path, n: int = 3) -> list[str]:
    """The companion's last ``n`` STATUSTEXT events in the tlog (what it said before a crash)."""
    from companion.review.tlog_reader import read_tlog

    path = out / "flight.tlog"
    if not path.exists():
        return []
    st = read_tlog(path, ["STATUSTEXT"]).get("STATUSTEXT")
    if st is None:
        return []
    mine = st[st["_comp"] != 1]
    return [bytes(r["text"]).split(b"\0")[0].decode(errors="replace") for r in mine[-n:]]


def _bits(summary: dict[str, Any]) -> str:
    sensors = summary.get("sensors") or []
    return ", ".join(f"{s.get('bits_collected', 0) / 1e3:.0f}/{s.get('bits_required', 0) / 1e3:.0f}" for s in sensors)


def jobs_of(seeds: Sequence[int], records: Path, *, keep_all: bool) -> list[Job]:
    """One job per seed: the plan's mission and autopilot, its record under ``records``."""
    jobs = []
    for seed in seeds:
        plan = make_plan(seed)
        jobs.append(Job(key=f"seed-{seed:03d}", mission=apply_plan(plan), out=records / f"seed-{seed:03d}",
                        meta={"seed": seed}, autopilot=plan.autopilot,
                        finish_args={"plan": plan, "keep_record": keep_all}))
    return jobs


def finish_row(task: Any, rec: FlightRecord) -> dict[str, Any]:
    """On the worker (where the record is): the soak row of a flown task; the record of a completed
    flight is deleted unless the task says to keep it.

    The plan travels with the task: making it again here would read the mission files, which a worker
    does not have.
    """
    row = soak_row(task.finish_args["plan"], rec, speedup=task.speedup, setpoint_hz=task.setpoint_hz)
    if row["verdict"] == "completed" and not task.finish_args.get("keep_record"):
        shutil.rmtree(row["record"], ignore_errors=True)
    return dict(_finite(row))


def soak_row(plan: FaultPlan, rec: FlightRecord, *, speedup: float, setpoint_hz: float) -> dict[str, Any]:
    """The JSON row of the soak table from one flight's record (never raises for a failed flight)."""
    out = rec.out
    error = rec.error
    sitl_log = out / "sitl.log"
    if error is None and sitl_log.exists() and "Traceback" in sitl_log.read_text(errors="replace"):
        error = "SITL raised (see sitl.log)"
    end = None
    try:
        end = end_state(out)
    except Exception as exc:  # a damaged record is itself a finding; keep the flight's row
        error = error or f"end state unreadable: {type(exc).__name__}: {exc}"
    summary = rec.summary if error is None or rec.summary is not None else None
    reported = summary.get("min_clearance_m") if summary is not None else None
    if summary is not None:
        try:
            summary = {**summary, "min_clearance_m": true_clearance_m(out)}
        except Exception as exc:  # keep the reported value; the row says why
            error = error or f"true track unreadable: {type(exc).__name__}: {exc}"
    if summary is None:
        with contextlib.suppress(Exception):
            error = f"{error}; last events: {' / '.join(companion_texts(out))}"
    steps: list[Step] = []
    with contextlib.suppress(Exception):  # no readable tlog: the verdict says so already
        steps = record_steps(out)
    verdict = classify(summary, error, end)
    if verdict.state == "obstacle":
        with contextlib.suppress(Exception):
            verdict = Verdict(verdict.kind, verdict.state, f"{verdict.reason}; {clearance_detail(out)}")
    s = summary or {}
    timing = flight_timing(summary, setpoint_hz=setpoint_hz)
    row: dict[str, Any] = {
        "seed": plan.seed, "mission": plan.mission, "autopilot": plan.autopilot, "kinds": list(plan.kinds()),
        "plan": plan.to_json(), "verdict": verdict.kind, "state": verdict.state, "reason": verdict.reason,
        "completed": bool(s.get("completed")), "outcome": s.get("outcome"), "final_phase": s.get("final_phase"),
        "min_clearance_m": s.get("min_clearance_m"), "reported_min_clearance_m": reported,
        "mission_time_s": s.get("mission_time_s"),
        "bits": _bits(s), "failsafes": failsafe_counts(s.get("events") or []),
        "replans": s.get("replans_attempted"), "replans_failed": s.get("replans_failed"),
        "end_state": asdict(end) if end is not None else None, "error": error,
        "wall_s": round(rec.wall_s, 1), "record": str(out),
        # The link faults are the soak's own: only the setpoint timing says the machine starved.
        "starvation": starvation_signs(summary, setpoint_hz=setpoint_hz, link_faults=True),
        "timing": timing.as_dict() if timing is not None else None,
        # Setpoint steps above the continuity bar, each with the event that explains it (None: nothing does).
        "steps": [{"t_s": round(x.t_s, 2), "size_m": round(x.size_m, 3), "explained_by": x.explained_by}
                  for x in steps],
        "replay": (f"companion simulate {out / 'mission.json'} --out REPLAY --speedup {speedup:g} "
                   f"--autopilot {plan.autopilot}"),
    }
    return row


def needs_refly(row: Mapping[str, Any]) -> str | None:
    """Why to fly again, or None: the flight did not complete on a starved machine (a crash, no summary,
    is the soak's finding and kept; a completed flight stands)."""
    signs = row.get("starvation")
    if not signs or row.get("failure") or row.get("verdict") == "completed":
        return None
    return f"{row.get('verdict')} on a starved machine: {signs[-1]}"


def describe(row: Mapping[str, Any]) -> str:
    if row.get("failure"):
        return f"ERROR ({row['failure']}): {row.get('error')}"
    return (f"{row['mission']:<22} {row['autopilot']:<9} {row['verdict']:<9} {row['state']} "
            f"({row['wall_s']:.0f} s wall) {row['reason'][:80]}")


def _finite(x: Any) -> Any:
    """JSON-safe copy: non-finite floats (e.g. an unknown end height) become None."""
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_finite(v) for v in x]
    return x


def _read_rows(path: Path) -> list[dict[str, Any]]:
    if not path.exists():
        return []
    rows = []
    for line in path.read_text().splitlines():
        line = line.strip()
        if line:
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError:
                continue  # a line cut by an interrupted run; that seed is flown again
    return rows


def soak_table(rows: Sequence[dict[str, Any]], *, speedup: float) -> dict[str, Any]:
    """The soak result document: totals, fault coverage and one row per flight (by seed)."""
    rows = sorted(rows, key=lambda r: int(r["seed"]))
    kinds: Counter[str] = Counter()
    for r in rows:
        kinds.update(r["kinds"])
    clearances = [r["min_clearance_m"] for r in rows if isinstance(r.get("min_clearance_m"), int | float)]
    return {
        "benchmark": "fault soak", "speedup": speedup, "flights": len(rows),
        "machine": {"cpu": _cpu(), "python": platform.python_version()},
        # A row the cluster could not fly (its task failed, its worker died) is no verdict on the companion.
        "verdicts": dict(Counter("error" if r.get("failure") else r["verdict"] for r in rows)),
        "states": dict(Counter(r["state"].split(",")[0] for r in rows
                               if r["verdict"] != "completed" and not r.get("failure"))),
        "fault_kinds": dict(kinds),
        "min_clearance_m": min(clearances) if clearances else None,
        "wall_s_total": round(sum(float(r.get("wall_s") or 0.0) for r in rows), 1),
        "steps": {"over_bar": sum(len(r.get("steps") or []) for r in rows),
                  "unexplained": sum(1 for r in rows for x in r.get("steps") or [] if x["explained_by"] is None)},
        "rows": rows,
    }


def _cpu() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def _faults_cell(r: dict[str, Any]) -> str:
    p = r["plan"]
    parts = [f"loss {p['loss_up'] * 100:.0f}/{p['loss_down'] * 100:.0f} %",
             f"lat {p['latency_ms']:.0f}±{p['latency_jitter_ms']:.0f} ms"]
    if p["dropouts"]:
        parts.append("drop " + " ".join(f"{d['start_s']:.0f}s {d['direction']}" for d in p["dropouts"]))
    if p["gps_glitch"]:
        parts.append(f"glitch {p['gps_glitch']['start_s']:.0f}s")
    if p["jammer"]:
        parts.append(f"cross {p['jammer']['jammer_id']} {p['jammer']['cross_t_s']:.0f}s")
    if p["duplicate"]:
        parts.append(f"dup {p['duplicate'] * 100:.0f} %")
    return "; ".join(parts)


def _steps_cell(r: Mapping[str, Any]) -> str:
    steps = r.get("steps")
    if steps is None:
        return "–"  # a row of an earlier version
    return f"{len(steps)} ({sum(1 for x in steps if x['explained_by'] is None)})"


def _num(x: Any, fmt: str) -> str:
    return format(x, fmt) if isinstance(x, int | float) and math.isfinite(x) else "–"


def render_markdown(doc: dict[str, Any]) -> str:
    v = doc["verdicts"]
    lines = [
        f"Fault soak, `python -m bench.soak --flights {doc['flights']} --speedup {doc['speedup']:g}` "
        f"({doc['flights']} seeded closed-loop SITL flights, {doc['machine']['cpu']}): "
        f"**{v.get('completed', 0)} completed, {v.get('safe', 0)} in a safe state, {v.get('unsafe', 0)} unsafe**"
        + (f" ({v['error']} not flown: cluster errors)" if v.get("error") else "") + "; "
        f"smallest clearance {_num(doc['min_clearance_m'], '.1f')} m. Faults per flight: loss 10–30 % each way "
        f"(up/down), latency 50–300 ms, 2 s dropouts, a 20 m GPS glitch, a jammer crossing the path "
        f"(fault kinds: " + ", ".join(f"{k} {n}" for k, n in sorted(doc["fault_kinds"].items())) + ").",
        "",
        "| seed | mission | autopilot | faults | verdict | state | time [s] | kbit | clearance [m] "
        "| hold / re-engage / RTL | steps > 0.3 m (unexplained) | wall [s] |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in doc["rows"]:
        f = r["failsafes"]
        lines.append(
            f"| {r['seed']} | {r['mission']} | {r['autopilot']} | {_faults_cell(r)} | {r['verdict']} | {r['state']} "
            f"| {_num(r['mission_time_s'], '.0f')} | {r['bits'] or '–'} | {_num(r['min_clearance_m'], '.1f')} "
            f"| {f['hold']} / {f['reengage']} / {f['rtl']} | {_steps_cell(r)} | {_num(r['wall_s'], '.0f')} |")
    steps = doc.get("steps")
    if steps is not None:
        lines += ["", f"Setpoint steps above the continuity bar (0.3 m): {steps['over_bar']}, of which "
                      f"{steps['unexplained']} with no guard stop, fall-back, hold or stream stall in the record "
                      "from 5 s before to 1 s after."]
        for r in doc["rows"]:
            for x in r.get("steps") or []:
                if x["explained_by"] is None:
                    lines.append(f"- seed {r['seed']}: {x['size_m']:.2f} m at t = {x['t_s']:.1f} s, unexplained")
    other = [r for r in doc["rows"] if r["verdict"] != "completed"]
    if other:
        lines += ["", "Flights that did not complete:", ""]
        for r in other:
            lines.append(f"- seed {r['seed']} ({r['mission']}, {r['autopilot']}): {r['verdict']}, {r['state']} — "
                         f"{r['reason']}. Replay: `{r['replay']}`")
    return "\n".join(lines) + "\n"


def _refresh(row: dict[str, Any]) -> dict[str, Any]:
    """A row of an earlier version: add what the companion said last when there is no summary."""
    out = Path(row["record"])
    err = row.get("error") or ""
    if err.startswith("companion crashed: ") and " (" in err:  # an older row kept the traceback's tail
        head, _, rest = err.partition(" (")
        row["error"] = head + (rest[rest.index("; last events"):] if "; last events" in rest else "")
        row["reason"] = f"no summary: {row['error']}"
    if row.get("verdict") == "unsafe" and row.get("state") == "obstacle" and "closest at" not in row["reason"]:
        with contextlib.suppress(Exception):
            row["reason"] = f"{row['reason']}; {clearance_detail(out)}"
    if row.get("error") and "last events" not in row["error"] and out.exists():
        with contextlib.suppress(Exception):
            row["error"] = f"{row['error']}; last events: {' / '.join(companion_texts(out))}"
            row["reason"] = f"no summary: {row['error']}"
    return row


def _keep_missions(rows: Sequence[dict[str, Any]], folder: Path) -> None:
    """Write the mission of every flight that did not complete next to the results, so it can be replayed.

    From the seed's plan (the same mission the flight was given), since the record may be on a worker.
    """
    for r in rows:
        if r["verdict"] == "completed":
            continue
        folder.mkdir(parents=True, exist_ok=True)
        dst = folder / f"seed-{int(r['seed']):03d}.json"
        dst.write_text(apply_plan(make_plan(int(r["seed"]))).model_dump_json(indent=2) + "\n")
        r["replay"] = (f"companion simulate {dst.relative_to(ROOT) if dst.is_relative_to(ROOT) else dst} "
                       f"--out REPLAY --speedup {r['replay'].split('--speedup ')[1]}")


def build_parser() -> argparse.ArgumentParser:
    from bench.campaign import add_cluster_options

    p = argparse.ArgumentParser(prog="python -m bench.soak", description=__doc__.splitlines()[0])
    p.add_argument("--flights", type=int, default=52, help="number of seeded flights (default %(default)s)")
    p.add_argument("--first-seed", type=int, default=0)
    p.add_argument("--speedup", type=float, default=5.0, help="SITL speedup (default %(default)s)")
    p.add_argument("--resume", action="store_true", help="keep the flights already in the JSON lines file")
    p.add_argument("--records", type=Path, default=Path(tempfile.gettempdir()) / "uavdc-soak",
                   help="where flight records go, on the workers (default %(default)s)")
    p.add_argument("--keep-all", action="store_true", help="keep the records of completed flights too")
    p.add_argument("--out", "--results", dest="results", type=Path, default=RESULTS,
                   help="results folder (default %(default)s; --out bench/results rewrites the committed table)")
    p.add_argument("--table-only", action="store_true", help="fly nothing: rebuild the table from the JSON lines")
    add_cluster_options(p)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    from bench.campaign import CampaignError, cluster_spec, fly_campaign

    args = build_parser().parse_args(argv)
    args.results.mkdir(parents=True, exist_ok=True)
    lines_path = args.results / "soak.jsonl"
    rows = _read_rows(lines_path) if args.resume or args.table_only else []
    if not (args.resume or args.table_only) and lines_path.exists():
        lines_path.unlink()
    done = {int(r["seed"]) for r in rows}
    t0 = time.perf_counter()
    if not args.table_only:
        seeds = [s for s in range(args.first_seed, args.first_seed + args.flights) if s not in done]
        try:
            fly_campaign(jobs_of(seeds, args.records.absolute(), keep_all=args.keep_all), RunLog(lines_path),
                         cluster_spec(args), speedup=args.speedup, describe=describe,
                         failed=lambda r: bool(r.get("failure")) or r.get("verdict") == "unsafe",
                         again=needs_refly, finish=finish_row)
        except CampaignError as exc:
            print(f"python -m bench.soak: {exc}", file=sys.stderr)
            return exc.exit_code
        except KeyboardInterrupt:
            print(f"interrupted; the rows so far are in {lines_path} (--resume continues)", file=sys.stderr)
            return 130
        rows = _read_rows(lines_path)
    else:
        rows = [_refresh(r) for r in rows]
    _keep_missions(rows, args.results / "soak-missions")
    doc = soak_table(rows, speedup=args.speedup)
    doc["wall_s_this_run"] = round(time.perf_counter() - t0, 1)
    (args.results / "soak.json").write_text(json.dumps(_finite(doc), indent=2, allow_nan=False, default=str) + "\n")
    (args.results / "soak.md").write_text(render_markdown(doc))
    print(render_markdown(doc))
    return 0 if doc["verdicts"].get("unsafe", 0) == 0 and doc["verdicts"].get("error", 0) == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
