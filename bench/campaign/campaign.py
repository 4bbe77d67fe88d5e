"""A benchmark campaign on Dask: every flight one task, every row in the raw log as soon as it ends.

:class:`Campaign` submits one :func:`bench.campaign.task.run_task` per job and collects the rows as
flights end, in whatever order, appending each to the :class:`bench.runlog.RunLog` at once (so an
interrupted campaign continues with ``--resume``). Nothing is ever lost:

* a task that raises (the worker could not fly it at all) is submitted once more, then recorded as
  a failure row with both errors (:attr:`TaskFailure.TASK_ERROR`);
* a worker that dies while flying (killed, out of memory) makes the scheduler run the flight once
  more on another worker; a second death is recorded as a failure row (:attr:`TaskFailure.WORKER_DIED`);
* a flight whose row the benchmark wants flown again (``again``: no summary, a starved machine) is
  flown once more; the first row is kept in the new one's ``previous``.

Worker processes are single-threaded, so one worker flies one flight at a time; a flight picks its
own free ports on its worker (``companion simulate`` binds port 0), so flights side by side never
share one.
"""

from __future__ import annotations

import dataclasses
import enum
import time
import uuid
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from bench.campaign.cluster import NoWorkers, WorkerMismatch
from bench.campaign.probe import identity
from bench.campaign.progress import Progress
from bench.campaign.task import FinishFn, FlightTask, FlyFn, record_fields, run_task
from bench.flight import FlightRecord
from bench.runlog import Job, RunLog

if TYPE_CHECKING:
    from distributed import Client, Future, as_completed

__all__ = ["Campaign", "TaskFailure"]

RowFn = Callable[[Mapping[str, Any]], Any]
POLL_S = 0.2  # how often ended flights are collected (a flight takes tens of seconds)
TICK_S = 1.0  # how often the progress bar moves and the workers are counted while no flight ends
NO_WORKER_TIMEOUT_S = 120.0  # a cluster without any worker this long cannot finish the campaign


class TaskFailure(enum.StrEnum):
    """Why a row has no flight in it: the task, not the flight, failed."""

    TASK_ERROR = "task error"
    WORKER_DIED = "worker died"


@dataclass(slots=True)
class _Pending:
    job: Job
    task: FlightTask
    submitted_s: float
    errors: list[str]


class Campaign:
    """Fly jobs on a connected Dask client (see the module docstring).

    ``describe(row)`` is the progress text of a row, ``failed(row)`` whether it counts among the
    failures, ``again(row)`` whether it is flown once more (truthy; a string says why); ``finish``
    builds a row's fields on the worker (default: summary, error, wall time, record). ``fly`` is a seam for tests only.
    """

    def __init__(self, client: Client, *, speedup: float, progress: Progress | None = None,
                 describe: RowFn | None = None, failed: RowFn | None = None, again: RowFn | None = None,
                 finish: FinishFn | None = None, fly: FlyFn | None = None, retries: int = 1,
                 no_worker_timeout_s: float = NO_WORKER_TIMEOUT_S) -> None:
        self._client = client
        self._speedup = speedup
        self._progress = progress
        self._describe = describe or (lambda r: "ok" if r.get("summary") else f"error: {r.get('error')}")
        self._failed = failed or (lambda r: not (r.get("summary") or {}).get("completed"))
        self._again = again
        self._finish = finish
        self._fly = fly
        self._retries = retries
        self._no_worker_timeout_s = no_worker_timeout_s
        self._code = identity()["code"]
        self._flown: set[str] = set()

    def task_of(self, job: Job) -> FlightTask:
        # Absolute: on another machine a relative path would land wherever the worker was started.
        return FlightTask(key=job.key, mission_json=job.mission.model_dump_json(indent=2),
                          out=str(Path(job.out).absolute()), speedup=self._speedup, autopilot=job.autopilot,
                          setpoint_hz=float(job.mission.planner.setpoint_hz), meta=dict(job.meta),
                          finish=self._finish, finish_args=dict(job.finish_args))

    def run(self, jobs: Sequence[Job], log: RunLog, *,
            before: Mapping[str, Mapping[str, Any]] | None = None) -> list[dict[str, Any]]:
        """Fly ``jobs``, appending each row to ``log`` as it ends; the new rows, in the order they ended.

        ``before``: rows already logged under these keys (a resumed run flying them again): each new
        row keeps them in ``previous``.
        """
        from distributed import as_completed

        before = before or {}
        pending: dict[Future, _Pending] = {}
        reflown: dict[str, dict[str, Any]] = {}
        rows: list[dict[str, Any]] = []
        # with_results: a row is fetched as soon as its flight ends, not when the loop gets to it (a worker
        # that dies meanwhile would lose it); a task's error comes back as its result, not raised.
        ended = as_completed([], loop=self._client.loop, with_results=True, raise_errors=False)
        for job in jobs:
            self._submit(ended, pending, job, self.task_of(job), [])
        if self._progress is not None:
            self._progress.start()
        no_workers_since: float | None = None
        last_tick = time.monotonic()
        try:
            while pending:
                done = ended.next_batch(block=False)
                if not done:
                    time.sleep(POLL_S)
                    if time.monotonic() - last_tick >= TICK_S:
                        last_tick = time.monotonic()
                        no_workers_since = self._watch_workers(no_workers_since)
                        if self._progress is not None:
                            self._progress.tick()
                    continue
                for fut, result in done:
                    p = pending.pop(fut)
                    row = self._row_of(ended, fut, result, p, pending)
                    if row is None:
                        continue  # submitted again
                    key = p.job.key
                    # A failure row was retried already; flying it again would only repeat the failure.
                    why = self._again(row) if self._again is not None and key not in reflown and "failure" not in row \
                        else None
                    if why:
                        reflown[key] = row
                        if self._progress is not None:
                            self._progress.reflown += 1
                            reason = why if isinstance(why, str) else self._describe(row)
                            self._progress.note(f"{key}: flying again ({reason})")
                        self._submit(ended, pending, p.job, p.task, [])
                        continue
                    earlier = ([*before[key].get("previous", []), {k: v for k, v in before[key].items()
                                                                     if k != "previous"}] if key in before else [])
                    if key in reflown:
                        earlier.append(reflown.pop(key))
                    if earlier:
                        row["previous"] = earlier
                    log.append(row)
                    rows.append(row)
                    if self._progress is not None:
                        self._progress.flight(f"{key}: {self._describe(row)}", failed=bool(self._failed(row)))
        except BaseException:
            self._client.cancel(list(pending))
            raise
        finally:
            if self._progress is not None:
                self._progress.close()
        return rows

    def _submit(self, ended: as_completed, pending: dict[Future, _Pending], job: Job, task: FlightTask,
                errors: list[str]) -> None:
        # A flight flown again goes before the ones not flown yet, so its row is not the campaign's last.
        again = bool(errors) or job.key in self._flown
        self._flown.add(job.key)
        attempt = uuid.uuid4().hex[:8]
        fut = self._client.submit(run_task, dataclasses.replace(task, attempt=attempt), self._fly,
                                  key=f"flight-{attempt}-{job.key}", pure=False, retries=0, priority=1 if again else 0)
        pending[fut] = _Pending(job, task, time.monotonic(), errors)
        ended.add(fut)

    def _row_of(self, ended: as_completed, fut: Future, result: Any, p: _Pending,
                pending: dict[Future, _Pending]) -> dict[str, Any] | None:
        """The row of an ended task, or None when it failed and was submitted again.

        ``result`` is the task's fields, or, for a failed task, its ``(type, exception, traceback)``
        (a cancelled one: the CancelledError).
        """
        from distributed.scheduler import KilledWorker

        base: dict[str, Any] = {"key": p.job.key, "meta": dict(p.job.meta)}
        if isinstance(result, dict):
            code = (result.get("worker") or {}).get("code")
            if code != self._code:
                raise WorkerMismatch(f"the worker that flew {p.job.key} on {result['worker'].get('host')} runs other "
                                     f"code ({code}, here {self._code}); install this checkout on every worker")
            return {**base, **result, **({"task_errors": p.errors} if p.errors else {})}
        exc = result[1] if isinstance(result, tuple) and len(result) == 3 else result
        if isinstance(exc, KilledWorker):
            return self._failure_row(base, p, TaskFailure.WORKER_DIED, [*p.errors, f"worker died while flying ({exc})"])
        what = f"{type(exc).__name__}: {exc}" if isinstance(exc, BaseException) else f"task {fut.status}"
        errors = [*p.errors, what]
        if len(errors) <= self._retries:
            self._submit(ended, pending, p.job, p.task, errors)
            return None
        return self._failure_row(base, p, TaskFailure.TASK_ERROR, errors)

    def _failure_row(self, base: dict[str, Any], p: _Pending, kind: TaskFailure, errors: list[str]) -> dict[str, Any]:
        rec = FlightRecord(Path(p.task.out), None, f"{kind}: {errors[-1]}", time.monotonic() - p.submitted_s)
        fields = (p.task.finish or record_fields)(p.task, rec)
        return {**base, **fields, "speedup": p.task.speedup, "setpoint_hz": p.task.setpoint_hz,
                "failure": str(kind), "task_errors": errors}

    def _watch_workers(self, since: float | None) -> float | None:
        """When the cluster has had no worker for NO_WORKER_TIMEOUT_S, raise :class:`NoWorkers`."""
        if self._client.nthreads():
            return None
        now = time.monotonic()
        if since is not None and now - since > self._no_worker_timeout_s:
            raise NoWorkers(f"the cluster has had no worker for {self._no_worker_timeout_s:g} s; "
                            "the rows so far are logged (--resume continues)")
        return since if since is not None else now
