"""One flight as a Dask task: what the client ships, what the worker does with it, what comes back.

The task carries the mission as JSON text, not a path: a worker needs the installed package and
nothing else. It writes the record under the task's ``out`` (a path *on the worker*: on a shared
file system the client sees it, otherwise it stays on that worker, and the row says which host),
and returns the row's fields: the summary (or why there is none), the wall time and where the
record is.

A task is run at most once per submission (``attempt``): when a worker that holds a finished
task's result dies before the client fetched it, the scheduler runs the task again; the fields kept
beside the record (:data:`ROW_FILE`) are returned instead of a second flight, which would cost a
flight and replace the record the row was made from.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bench.campaign.probe import identity
from bench.flight import FlightRecord, fly_process

__all__ = ["ROW_FILE", "FinishFn", "FlightTask", "FlyFn", "fly_task", "record_fields", "run_task"]

ROW_FILE = "task-row.json"  # in the record directory: the fields of the submission that flew it


@dataclass(frozen=True, slots=True)
class FlightTask:
    """Everything a worker needs to fly one job (picklable; the mission travels as its JSON)."""

    key: str
    mission_json: str
    out: str  # the record directory, a path on the worker
    speedup: float
    autopilot: str
    setpoint_hz: float
    meta: Mapping[str, Any] = field(default_factory=dict)
    # Builds the row's fields from the record on the worker (where the record is); None: record_fields.
    finish: FinishFn | None = None
    finish_args: Mapping[str, Any] = field(default_factory=dict)
    attempt: str = ""  # one submission; "" (a direct call): always fly


FlyFn = Callable[[FlightTask], FlightRecord]
FinishFn = Callable[[FlightTask, FlightRecord], dict[str, Any]]


def fly_task(task: FlightTask) -> FlightRecord:
    """The real flight: ``companion simulate`` in a child process of the worker."""
    return fly_process(task.mission_json, Path(task.out), speedup=task.speedup, autopilot=task.autopilot)


def record_fields(task: FlightTask, rec: FlightRecord) -> dict[str, Any]:
    """The row fields every benchmark keeps of a flight."""
    return {"summary": rec.summary, "error": rec.error, "wall_s": rec.wall_s, "out": str(rec.out)}


def run_task(task: FlightTask, fly: FlyFn | None = None) -> dict[str, Any]:
    """On the worker: fly ``task`` and return its row fields, with the worker's identity.

    ``fly`` is a seam for tests only (a fake flight); the benchmarks always fly for real.
    """
    kept = _kept_row(task)
    if kept is not None:
        return kept
    rec = (fly or fly_task)(task)
    fields = (task.finish or record_fields)(task, rec)
    me = identity()
    row = {**fields, "speedup": task.speedup, "setpoint_hz": task.setpoint_hz,
           "worker": {"host": me["host"], "pid": os.getpid(), "code": me["code"]}}
    if task.attempt:
        _keep_row(task, row)
    return row


def _kept_row(task: FlightTask) -> dict[str, Any] | None:
    """The fields this very submission already returned (a recomputation), else None."""
    if not task.attempt:
        return None
    try:
        kept = json.loads((Path(task.out) / ROW_FILE).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(kept, dict) or kept.get("attempt") != task.attempt:
        return None
    row: dict[str, Any] = kept["row"]
    return row


def _keep_row(task: FlightTask, row: Mapping[str, Any]) -> None:
    path = Path(task.out) / ROW_FILE
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")  # written whole, then renamed: a worker dying mid-write leaves no half row
    tmp.write_text(json.dumps({"attempt": task.attempt, "row": row}, allow_nan=False, default=str), encoding="utf-8")
    tmp.replace(path)
