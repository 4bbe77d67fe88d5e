"""Replanning off the event loop, in a supervised worker process.

The setpoint stream must never wait for the planner (it runs at 50 Hz; a replan
takes milliseconds to seconds of CPU). A separate process keeps the solver's
Python work from holding the event loop's GIL. The worker builds its
``Replanner`` once from the mission (its solver structures persist across
replans) and answers one request at a time.

The worker is supervised, and replaced when it fails; the flight goes on meanwhile on its
last trajectory (the replan comes back as a :class:`ReplanFailure`) and every replacement is an
event (``on_event``) and a :class:`WorkerRestart` in :attr:`PlannerWorker.restarts`:

* **dead** (killed, crashed, out of memory): its pipe reaches end-of-file; it is replaced at once;
* **hung**: it sends a heartbeat every :data:`HEARTBEAT_S` from a thread of its own, with its CPU
  time and the CPU time the current replan has used. Stopped (SIGSTOP; Linux tells from /proc)
  and silent for ``silent_s``, or silent for ``silent_max_s`` whatever its state, or one replan
  past ``cpu_s`` of CPU (a loop), or past :data:`HUNG_WALL_FACTOR` times that in wall time
  (blocked, e.g. a deadlock), or its planner not built after ``startup_cpu_s`` of CPU or
  ``startup_wall_s``: it is killed (SIGKILL, which also ends a stopped process) and replaced
  (:class:`HangLimits`). A worker that is silent but running is in C code that holds the GIL (a
  solver), or starved of CPU on a loaded machine: on Linux its CPU is then read from /proc, and it
  is judged on that like any replan, not on its silence.

The hang limit is a generous multiple of the caller's budget (:data:`HUNG_FACTOR` times the
replan period, at least :data:`HUNG_MIN_CPU_S` of CPU). It counts the worker's own CPU time, not
the wall clock, so a worker that is merely starved of CPU on a loaded machine is not taken for a
hung one. It doubles after each hang in a row (a planner that is just slow on this mission is
not killed for ever), and is back to 1x after an answer. A new worker has no warm start: its first
replan is a cold one.

The worker lowers its own CPU priority (``os.nice(WORKER_NICE)``) so the companion's main
process, which streams the setpoints, and on a simulated flight the SITL, win the CPU from it:
a late replan is absorbed by the last trajectory, a late setpoint is an offboard loss. It dies
with the companion (:mod:`companion.runtime.lifetime`). The companion starts every worker from the
event loop's thread: on Linux the worker's death signal is tied to the thread that started it.

A request that raises, is late or cannot be answered comes back as a failed outcome
(:class:`ReplanFailure`), never as an exception into the flight loop.
"""

from __future__ import annotations

import asyncio
import collections
import concurrent.futures
import contextlib
import dataclasses
import enum
import itertools
import logging
import multiprocessing
import multiprocessing.connection
import os
import signal
import threading
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from companion.planning.budget import DEFAULT_BUDGET_MS
from companion.planning.types import JammerEstimate, PlanResult, VehicleState
from companion.runtime.lifetime import die_with_parent, watch_parent
from uavdc.mission import Mission, parse_mission_bytes

__all__ = [
    "HEARTBEAT_S",
    "HUNG_FACTOR",
    "HUNG_MIN_CPU_S",
    "HUNG_WALL_FACTOR",
    "SILENT_AFTER_S",
    "WORKER_NICE",
    "HangLimits",
    "PlannerWorker",
    "ReplanFailure",
    "ReplanOutcome",
    "WorkerFault",
    "WorkerRestart",
    "hang_verdict",
]

log = logging.getLogger(__name__)

HEARTBEAT_S = 0.25  # wall s between the worker's heartbeats
SILENT_AFTER_S = 5.0  # wall s without a word from a stopped worker: hung (20 heartbeats missed)
SILENT_MAX_S = 60.0  # wall s without a word from a worker in any state (or where its state is unknown)
STARTUP_CPU_S = 60.0  # CPU s a new worker may spend importing and building its planner (a few s, cold)
STARTUP_WALL_S = 300.0  # ... and wall s, however starved of CPU it is
HUNG_FACTOR = 10.0  # one replan may use this many replan periods of CPU before the worker counts as hung
HUNG_MIN_CPU_S = 10.0  # ... and at least this much CPU (the worst replans seen took a few s)
HUNG_WALL_FACTOR = 12.0  # ... or this many times that in wall time, whatever its CPU (blocked, deadlocked)
HUNG_ESCALATION_MAX = 8.0  # the limit doubles after each hang in a row, up to this factor
RESTART_BACKOFF_S = (0.0, 0.5, 1.0, 2.0, 5.0, 10.0)  # wall s before a new worker, by failures in a row
UNREADY_GIVE_UP = 3  # workers in a row lost before their planner was built: this machine cannot run one
SUPERVISE_S = 0.1  # wall s between supervision checks
EOF_GRACE_S = 1.0  # wall s a worker whose pipe closed may take to exit before it is killed
WORKER_NICE = 5  # niceness the worker adds to its own: the setpoint stream wins the CPU from it

_replanner: Any = None


# ---------------------------------------------------------------------------------------------- the worker side


def _init_worker(mission_json: str) -> None:
    global _replanner
    from companion.planning.factory import make_replanner

    # The mission's planner.initializer picks cfc (the paper's), astar or dwa.
    _replanner = make_replanner(parse_mission_bytes(mission_json))


def _replan_in_worker(
    state: VehicleState, jammers: list[JammerEstimate], bits_remaining: np.ndarray, remember: bool = True,
    budget_ms: float = DEFAULT_BUDGET_MS, ahead: bool = False, forget_newest: bool = False,
) -> tuple[PlanResult | None, str | None, float]:
    t0 = time.perf_counter()
    if forget_newest and hasattr(_replanner, "forget_newest"):
        _replanner.forget_newest()  # the caller did not fly it: it must not be the next warm start
    # A plan that will not be flown (the warm-up) must not become the next replan's warm start:
    # shifted by the time it was never flown, it falls short and is padded into a long hover.
    kept = getattr(_replanner, "last", None)
    try:
        if ahead:
            result = _replanner.plan_ahead(state, jammers, bits_remaining, budget_ms=budget_ms)
        else:
            result = _replanner.replan(state, jammers, bits_remaining, budget_ms=budget_ms)
        if not remember and hasattr(_replanner, "last"):
            _replanner.last = kept
    except Exception as exc:  # the worker must answer, whatever the planner did; the reason goes to the log
        tail = traceback.format_exc(limit=3).strip().splitlines()[-1]
        return None, f"planner raised {type(exc).__name__}: {tail}", (time.perf_counter() - t0) * 1e3
    return result, None, (time.perf_counter() - t0) * 1e3


def _retarget_in_worker(mission_json: str) -> tuple[None, str | None, float]:
    """The planner built anew for ``mission_json`` (the same mission within other limits); its kept plans go."""
    t0 = time.perf_counter()
    try:
        _init_worker(mission_json)
    except Exception as exc:  # the old planner stays: better the old limits than none
        return None, f"planner not rebuilt: {type(exc).__name__}: {exc}", (time.perf_counter() - t0) * 1e3
    return None, None, (time.perf_counter() - t0) * 1e3


class _WorkerSide:
    """The worker's end of the pipe: one lock for the answers and the heartbeat thread's beats."""

    def __init__(self, conn: multiprocessing.connection.Connection) -> None:
        self._conn = conn
        self._lock = threading.Lock()
        self.busy: int | None = None  # the request being computed
        self.busy_cpu0 = 0.0  # process CPU time when it started

    def send(self, msg: tuple[Any, ...]) -> None:
        try:
            with self._lock:
                self._conn.send(msg)
        except (OSError, EOFError):
            os._exit(0)  # the companion closed its end: nobody is left to answer

    def beat_forever(self) -> None:
        while True:
            busy = self.busy
            now = time.process_time()
            self.send(("beat", busy, now - self.busy_cpu0 if busy is not None else 0.0, now))
            time.sleep(HEARTBEAT_S)


def _worker_main(conn: multiprocessing.connection.Connection, parent_pid: int, nice: int) -> None:
    """The worker process: die with the parent, step aside on the CPU, then answer requests until EOF.

    The mission comes as the first message on the pipe, not as an argument: the arguments are
    written by ``Process.start`` on the event loop's thread, which would block until this process
    reads them if they outgrew the pipe's buffer (a large mission, a slow start on a busy machine).
    """
    die_with_parent(parent_pid)
    watch_parent(parent_pid)
    if nice:
        with contextlib.suppress(OSError):  # not allowed here: run at the companion's priority
            os.nice(nice)
    side = _WorkerSide(conn)
    threading.Thread(target=side.beat_forever, name="planner-heartbeat", daemon=True).start()
    try:
        _, mission_json = conn.recv()
    except (EOFError, OSError):
        return
    try:
        _init_worker(mission_json)
    except Exception as exc:  # a planner that cannot be built is the same in every new worker: say why once
        side.send(("init_failed", f"{type(exc).__name__}: {exc}"))
        return
    side.send(("ready", os.getpid()))
    while True:
        try:
            req_id, op, args = conn.recv()
        except (EOFError, OSError):
            return
        side.busy_cpu0 = time.process_time()
        side.busy = req_id
        out = _retarget_in_worker(*args) if op is _Op.MISSION else _replan_in_worker(*args)
        side.busy = None
        side.send(("result", req_id, out))


# ---------------------------------------------------------------------------------------------- outcomes


class _Op(enum.Enum):
    """What a request asks of the worker."""

    REPLAN = "replan"  # a replan or the plan ahead (:func:`_replan_in_worker`)
    MISSION = "mission"  # the planner built anew for a mission within other limits (:func:`_retarget_in_worker`)


class WorkerFault(enum.StrEnum):
    """Why a replan has no plan, when the worker (not the planner) is the reason."""

    LATE = "late"  # the caller's timeout passed; the worker is still computing it
    HUNG = "hung"  # the worker was killed as hung and replaced
    DIED = "died"  # the worker died and was replaced
    NOT_RUNNING = "not running"  # no worker (not entered, or its planner could not be built)


@dataclass(frozen=True, slots=True)
class ReplanFailure:
    reason: str
    wall_ms: float
    fault: WorkerFault | None = None  # None: the planner itself failed (it raised)


@dataclass(frozen=True, slots=True)
class ReplanOutcome:
    result: PlanResult
    wall_ms: float  # the worker process's own wall time for the request (the planner's solve and around it)


@dataclass(frozen=True, slots=True)
class WorkerRestart:
    """One replacement of the worker: which one, why, and (once started) its successor."""

    wall_s: float  # loop time of the decision
    pid: int | None
    fault: WorkerFault
    detail: str


# ---------------------------------------------------------------------------------------------- supervision logic


@dataclass(frozen=True, slots=True)
class HangLimits:
    """When a worker counts as hung (wall s and CPU s; see the module docstring)."""

    silent_s: float
    cpu_s: float
    wall_s: float
    startup_cpu_s: float = STARTUP_CPU_S
    startup_wall_s: float = STARTUP_WALL_S
    silent_max_s: float = SILENT_MAX_S

    @classmethod
    def for_budget(cls, budget_s: float, *, silent_s: float = SILENT_AFTER_S) -> HangLimits:
        """A generous multiple of the caller's ``budget_s`` for one replan (see the module docstring)."""
        cpu = max(HUNG_MIN_CPU_S, HUNG_FACTOR * budget_s)
        return cls(silent_s=silent_s, cpu_s=cpu, wall_s=HUNG_WALL_FACTOR * cpu)

    def escalated(self, factor: float) -> HangLimits:
        """The replan limits times ``factor`` (silence and start-up are about the process, not the planner)."""
        return dataclasses.replace(self, cpu_s=self.cpu_s * factor, wall_s=self.wall_s * factor)


def hang_verdict(limits: HangLimits, *, now_s: float, started_s: float, ready: bool, heard_s: float | None,
                 request_sent_s: float | None, request_cpu_s: float, cpu_s: float = 0.0,
                 state: str = "") -> str | None:
    """Why the worker counts as hung now, or None. Times are wall s on one clock.

    ``heard_s``: its last message (None: none yet); ``request_sent_s``: when the replan it is
    computing was sent (None: idle); ``request_cpu_s``: the CPU that replan has used and
    ``cpu_s`` the worker's CPU in all (from its heartbeats, or /proc when that says more);
    ``state``: the kernel's one-letter state of the process ('' unknown).
    """
    if heard_s is None:
        if now_s - started_s > limits.startup_wall_s:
            return f"not up after {now_s - started_s:.0f} s"
        return None
    silent_for = now_s - heard_s
    if silent_for > limits.silent_s and state in ("T", "t"):
        return f"stopped and silent for {silent_for:.1f} s"
    if silent_for > limits.silent_max_s:
        return f"silent for {silent_for:.0f} s"
    if not ready:
        if cpu_s > limits.startup_cpu_s:
            return f"building its planner used {cpu_s:.0f} s of CPU"
        if now_s - started_s > limits.startup_wall_s:
            return f"planner not built after {now_s - started_s:.0f} s"
        return None
    if request_sent_s is None:
        return None
    if request_cpu_s > limits.cpu_s:
        return f"one replan used {request_cpu_s:.1f} s of CPU (limit {limits.cpu_s:.0f} s)"
    if now_s - request_sent_s > limits.wall_s:
        return f"one replan took {now_s - request_sent_s:.0f} s (limit {limits.wall_s:.0f} s)"
    return None


_CLOCK_TICKS = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100


def _process_stat(pid: int) -> tuple[str, float | None]:
    """The kernel's one-letter state of ``pid`` and its CPU s (Linux /proc; '' and None elsewhere)."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            fields = f.read().rsplit(b")", 1)[1].split()
        return fields[0].decode(), (int(fields[11]) + int(fields[12])) / _CLOCK_TICKS  # utime + stime
    except (OSError, IndexError, ValueError):
        return "", None


def _exit_text(exitcode: int | None) -> str:
    if exitcode is None:
        return "exit code unknown"
    if exitcode < 0:
        with contextlib.suppress(ValueError):
            return f"killed by {signal.Signals(-exitcode).name}"
        return f"killed by signal {-exitcode}"
    return f"exit code {exitcode}"


# ---------------------------------------------------------------------------------------------- the companion side


@dataclass(eq=False)
class _Request:
    id: int
    args: tuple[Any, ...]
    future: asyncio.Future[tuple[PlanResult | None, str | None, float] | ReplanFailure]
    op: _Op = _Op.REPLAN
    sent_s: float | None = None
    sent_cpu_s: float | None = None  # the worker's CPU (/proc) when it was sent


@dataclass(eq=False)
class _Proc:
    """One worker process as the companion sees it."""

    process: multiprocessing.process.BaseProcess
    conn: multiprocessing.connection.Connection
    started_s: float
    pid: int | None = None
    ready: bool = False
    heard_s: float | None = None
    busy_cpu_s: float = 0.0
    cpu_s: float = 0.0
    dead: bool = False
    eof_s: float | None = None  # when its pipe closed
    eof_detail: str | None = None
    reader: threading.Thread | None = field(default=None, repr=False)


class PlannerWorker:
    """Async front of the planning process: ``async with PlannerWorker(mission) as w: await w.replan(...)``.

    ``budget_s``: the caller's time for one replan (wall s; default one replan period), from which
    the hang limits follow (``limits`` overrides them). ``on_event``: told (one line) whenever a
    worker starts or is replaced. ``in_process``: a thread instead of a process (tests and tiny
    machines; not supervised: a thread cannot be killed).
    """

    def __init__(self, mission: Mission, *, in_process: bool = False, budget_s: float | None = None,
                 limits: HangLimits | None = None, on_event: Callable[[str], object] | None = None,
                 nice: int = WORKER_NICE) -> None:
        self._mission_json = mission.model_dump_json()
        self._in_process = in_process
        budget = budget_s if budget_s is not None else 1.0 / mission.planner.replan_hz
        self._base_limits = limits if limits is not None else HangLimits.for_budget(budget)
        self._on_event = on_event
        self._nice = nice
        self._threads: concurrent.futures.ThreadPoolExecutor | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._proc: _Proc | None = None
        self._queue: collections.deque[_Request] = collections.deque()
        self._in_flight: _Request | None = None
        self._ids = itertools.count(1)
        self._supervisor: asyncio.Task[None] | None = None
        self._hangs_in_row = 0
        self._failures_in_row = 0
        self._unready_in_row = 0  # workers in a row that died or hung before their planner was built
        self._restart_at_s: float | None = None
        self._broken: str | None = None  # the planner cannot be built: no worker will ever answer
        self._zombies: list[multiprocessing.process.BaseProcess] = []
        self.restarts: list[WorkerRestart] = []

    # -- lifecycle -------------------------------------------------------------------------------------------

    async def __aenter__(self) -> PlannerWorker:
        if self._in_process:
            self._threads = concurrent.futures.ThreadPoolExecutor(
                max_workers=1, initializer=_init_worker, initargs=(self._mission_json,)
            )
            return self
        self._loop = asyncio.get_running_loop()
        self._start()
        self._supervisor = asyncio.create_task(self._supervise(), name="planner-supervisor")
        return self

    async def __aexit__(self, *exc: object) -> None:
        if self._threads is not None:
            self._threads.shutdown(wait=False, cancel_futures=True)
            self._threads = None
        if self._supervisor is not None:
            self._supervisor.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._supervisor
            self._supervisor = None
        for req in [*self._queue, *([self._in_flight] if self._in_flight else [])]:
            if not req.future.done():
                req.future.set_result(ReplanFailure("planner worker stopped", 0.0, WorkerFault.NOT_RUNNING))
        self._queue.clear()
        self._in_flight = None
        if self._proc is not None:
            self._kill(self._proc)
            self._proc = None
        for p in self._zombies:
            p.join(timeout=1.0)  # SIGKILLed: reaped at once
        self._zombies.clear()
        self._loop = None

    @property
    def pid(self) -> int | None:
        """The current worker's pid (None before it started, in-process, or between workers)."""
        p = self._proc
        return None if p is None or p.dead else p.process.pid

    @property
    def limits(self) -> HangLimits:
        """The hang limits in force: the replan limits double after each hang in a row."""
        return self._base_limits.escalated(min(HUNG_ESCALATION_MAX, 2.0 ** self._hangs_in_row))

    def _start(self, *, replacing: bool = False) -> None:
        """A new worker process. Called on the loop's thread only (see the module docstring)."""
        assert self._loop is not None
        ctx = multiprocessing.get_context("spawn")
        ours, theirs = ctx.Pipe(duplex=True)
        process = ctx.Process(target=_worker_main, name="uavdc-planner", daemon=True,
                              args=(theirs, os.getpid(), self._nice))
        process.start()
        theirs.close()  # the worker's end lives in the worker only: its death is our EOF
        proc = _Proc(process=process, conn=ours, started_s=self._loop.time(), pid=process.pid)
        proc.reader = threading.Thread(target=self._read, args=(proc, self._loop), name="planner-reader",
                                       daemon=True)
        proc.reader.start()
        self._proc = proc
        self._restart_at_s = None
        self._emit(f"planner worker started (pid {process.pid})"
                   + ("; its first replan is a cold one" if replacing else ""), warn=replacing)

    def _read(self, proc: _Proc, loop: asyncio.AbstractEventLoop) -> None:
        """Reader thread: the mission to ``proc`` (this write may wait for it to start), then every message
        of ``proc`` to the loop (unpickled here, off the loop), then EOF."""
        with contextlib.suppress(OSError, ValueError):  # gone before it read it: the EOF below says so
            proc.conn.send(("mission", self._mission_json))
        while True:
            try:
                msg = proc.conn.recv()
            except (EOFError, OSError, TypeError):  # TypeError: the conn was closed under us
                msg = ("eof",)
            except Exception as exc:  # an unreadable answer: the worker is of no more use
                msg = ("eof", f"unreadable answer: {exc}")
            try:
                loop.call_soon_threadsafe(self._on_message, proc, msg)
            except RuntimeError:  # the loop is closed: nobody is waiting any more
                return
            if msg[0] == "eof":
                return

    # -- messages from a worker (on the loop) ---------------------------------------------------------------------

    def _on_message(self, proc: _Proc, msg: tuple[Any, ...]) -> None:
        if proc is not self._proc or proc.dead:
            return  # an old worker's last words
        assert self._loop is not None
        kind = msg[0]
        if kind == "eof":
            # Its pipe is closed: it is dying. The supervisor replaces it once it has exited (for its exit
            # code) or soon after, without waiting on the loop here.
            proc.eof_s = self._loop.time()
            proc.eof_detail = msg[1] if len(msg) > 1 else None
            return
        proc.heard_s = self._loop.time()
        if kind == "beat":
            _, busy, cpu, total = msg
            proc.busy_cpu_s = float(cpu) if busy is not None else 0.0
            proc.cpu_s = float(total)
        elif kind == "ready":
            proc.ready = True
            self._pump()
        elif kind == "result":
            _, req_id, out = msg
            req = self._in_flight
            if req is not None and req.id == req_id:
                self._in_flight = None
                self._hangs_in_row = 0
                self._failures_in_row = 0
                if not req.future.done():
                    req.future.set_result(out)
            proc.busy_cpu_s = 0.0
            self._pump()
        elif kind == "init_failed":
            self._broken = f"the planner could not be built: {msg[1]}"
            self._emit(f"planner worker: {self._broken}; no replans this flight")
            self._fail_all(ReplanFailure(self._broken, 0.0, WorkerFault.NOT_RUNNING))
            self._kill(proc)
            self._proc = None

    # -- supervision ------------------------------------------------------------------------------------------

    async def _supervise(self) -> None:
        assert self._loop is not None
        while True:
            await asyncio.sleep(SUPERVISE_S)
            now = self._loop.time()
            self._zombies = [p for p in self._zombies if p.is_alive()]  # is_alive() reaps the dead
            proc = self._proc
            if proc is None:
                if self._restart_at_s is not None and now >= self._restart_at_s and self._broken is None:
                    self._start(replacing=True)
                continue
            if not proc.process.is_alive():
                self._replace(proc, WorkerFault.DIED, proc.eof_detail or _exit_text(proc.process.exitcode))
                continue
            if proc.eof_s is not None and now - proc.eof_s > EOF_GRACE_S:
                self._replace(proc, WorkerFault.DIED, proc.eof_detail or "closed its pipe")
                continue
            req = self._in_flight
            state, os_cpu = _process_stat(proc.process.pid or 0)
            request_cpu, total_cpu = proc.busy_cpu_s, proc.cpu_s
            if os_cpu is not None:  # it may be silent (in C code holding the GIL) and still burning CPU
                total_cpu = max(total_cpu, os_cpu)
                if req is not None and req.sent_cpu_s is not None:
                    request_cpu = max(request_cpu, os_cpu - req.sent_cpu_s)
            why = hang_verdict(self.limits, now_s=now, started_s=proc.started_s, ready=proc.ready,
                               heard_s=proc.heard_s, request_sent_s=req.sent_s if req else None,
                               request_cpu_s=request_cpu, cpu_s=total_cpu, state=state)
            if why is not None:
                self._replace(proc, WorkerFault.HUNG, why + (f"; process state {state}" if state else ""))


    def _replace(self, proc: _Proc, fault: WorkerFault, detail: str) -> None:
        """Kill ``proc`` (if it still runs), fail the replan it had, and schedule its successor."""
        assert self._loop is not None
        pid = proc.pid
        self._kill(proc)
        self._proc = None
        now = self._loop.time()
        self.restarts.append(WorkerRestart(wall_s=now, pid=pid, fault=fault, detail=detail))
        if fault is WorkerFault.HUNG:
            self._hangs_in_row += 1
        self._failures_in_row += 1
        self._unready_in_row = 0 if proc.ready else self._unready_in_row + 1
        req = self._in_flight
        self._in_flight = None
        if req is not None and not req.future.done():
            ms = (now - req.sent_s) * 1e3 if req.sent_s is not None else 0.0
            req.future.set_result(ReplanFailure(f"planner worker {fault}: {detail}", ms, fault))
        killed = "killed it; " if fault is WorkerFault.HUNG else ""
        if self._unready_in_row >= UNREADY_GIVE_UP:
            self._broken = f"the planner worker never came up ({self._unready_in_row} tries; last: {detail})"
            self._emit(f"planner worker {fault} (pid {pid}: {detail}); {killed}{self._broken}; no replans "
                       "this flight")
            self._fail_all(ReplanFailure(self._broken, 0.0, WorkerFault.NOT_RUNNING))
            return
        delay = RESTART_BACKOFF_S[min(self._failures_in_row - 1, len(RESTART_BACKOFF_S) - 1)]
        self._restart_at_s = now + delay
        self._emit(f"planner worker {fault} (pid {pid}: {detail}); {killed}starting a new one"
                   + (f" in {delay:g} s" if delay else "") + "; flying the last trajectory meanwhile")
        if delay == 0:
            self._start(replacing=True)

    def _kill(self, proc: _Proc) -> None:
        proc.dead = True
        if proc.process.is_alive():
            with contextlib.suppress(OSError):
                os.kill(proc.process.pid or 0, signal.SIGKILL)  # SIGKILL ends a stopped process too
            self._zombies.append(proc.process)
        with contextlib.suppress(OSError):
            proc.conn.close()

    def _fail_all(self, failure: ReplanFailure) -> None:
        for req in [*([self._in_flight] if self._in_flight else []), *self._queue]:
            if not req.future.done():
                req.future.set_result(failure)
        self._in_flight = None
        self._queue.clear()

    def _pump(self) -> None:
        """Send the next request when the worker is up and idle (one at a time: it answers in order)."""
        proc = self._proc
        if proc is None or proc.dead or not proc.ready or self._in_flight is not None:
            return
        assert self._loop is not None
        while self._queue:
            req = self._queue.popleft()
            if req.future.done():  # its caller gave up before it was sent
                continue
            try:
                # A request is a few kB and the worker is idle, reading: this write does not block.
                proc.conn.send((req.id, req.op, req.args))
            except (OSError, ValueError) as exc:
                self._queue.appendleft(req)
                self._replace(proc, WorkerFault.DIED, f"request not delivered ({exc})")
                return
            req.sent_s = self._loop.time()
            req.sent_cpu_s = _process_stat(proc.process.pid or 0)[1]
            proc.busy_cpu_s = 0.0
            self._in_flight = req
            return

    def _emit(self, text: str, *, warn: bool = True) -> None:
        log.log(logging.WARNING if warn else logging.INFO, "%s", text)
        if self._on_event is not None:
            self._on_event(text)

    # -- the interface ----------------------------------------------------------------------------------------

    async def replan(
        self,
        state: VehicleState,
        jammers: list[JammerEstimate],
        bits_remaining: np.ndarray,
        *,
        timeout_s: float | None = None,
        remember: bool = True,
        budget_ms: float = DEFAULT_BUDGET_MS,
        forget_newest: bool = False,
    ) -> ReplanOutcome | ReplanFailure:
        """One replan; ``timeout_s`` None waits as long as it takes (the caller judges lateness).

        ``budget_ms`` is the planner's own time budget (wall ms; it returns its best verified plan when it
        runs out, see :class:`~companion.planning.replanner.Replanner`).

        A worker that hangs or dies on it is replaced and this replan comes back as a
        :class:`ReplanFailure` with its :class:`WorkerFault`; a request made while a worker
        starts waits for it (its hang limits count from then).
        ``remember`` False: the result is not the next replan's warm start (a plan that is not flown).
        ``forget_newest``: the plan the last request returned was not flown after all (it came back too
        late to join the command); the planner drops it before this replan.
        """
        args = (state, jammers, np.asarray(bits_remaining, float), remember, budget_ms, False, forget_newest)
        return await self._request(args, timeout_s)

    async def plan_ahead(
        self, state: VehicleState, jammers: list[JammerEstimate], bits_remaining: np.ndarray, *,
        timeout_s: float | None = None, budget_ms: float = DEFAULT_BUDGET_MS, forget_newest: bool = False,
    ) -> ReplanOutcome | ReplanFailure:
        """The plan of the whole mission from the hover ``state``, compressed towards minimum time within
        ``budget_ms`` (:meth:`~companion.planning.replanner.Replanner.plan_ahead`): the first plan of a
        flight, for a vehicle at rest, which holds where it is meanwhile. ``forget_newest`` as for
        :meth:`replan`.
        """
        args = (state, jammers, np.asarray(bits_remaining, float), True, budget_ms, True, forget_newest)
        return await self._request(args, timeout_s)

    async def retarget(self, mission: Mission, *, timeout_s: float | None = None) -> ReplanFailure | None:
        """Plan ``mission`` from now on: the same mission within other limits (the vehicle flies slower than
        its envelope allowed). The planner is built anew, so the next replan is a cold one; a worker started
        later (a replacement) gets ``mission`` too, even when this request fails. None when it took effect.
        """
        self._mission_json = mission.model_dump_json()
        out = await self._ask(_Op.MISSION, (self._mission_json,), timeout_s)
        if isinstance(out, ReplanFailure):
            return out
        _, error, ms = out
        return None if error is None else ReplanFailure(error, ms)

    async def _ask(self, op: _Op, args: tuple[Any, ...],
                   timeout_s: float | None) -> tuple[PlanResult | None, str | None, float] | ReplanFailure:  # fmt: skip
        """One request to the worker process, answered in order (in-process: on the planner's thread)."""
        answer: asyncio.Future[tuple[PlanResult | None, str | None, float] | ReplanFailure]
        if self._threads is not None:
            fn = _retarget_in_worker if op is _Op.MISSION else _replan_in_worker
            answer = asyncio.get_running_loop().run_in_executor(self._threads, fn, *args)
        else:
            if self._loop is None:
                return ReplanFailure("planner worker not running", 0.0, WorkerFault.NOT_RUNNING)
            if self._broken is not None:
                return ReplanFailure(self._broken, 0.0, WorkerFault.NOT_RUNNING)
            req = _Request(next(self._ids), args, self._loop.create_future(), op)
            self._queue.append(req)
            self._pump()
            answer = req.future
        try:
            # On a timeout (or our cancellation) the awaited request future is cancelled: a request not yet
            # sent is skipped, one in flight is still computed (the worker answers in order) and dropped.
            # asyncio.timeout, not wait_for: Python 3.11's wait_for may swallow a cancellation (gh-86296).
            async with asyncio.timeout(timeout_s):
                return await answer
        except TimeoutError:
            late_ms = (timeout_s or 0.0) * 1e3
            return ReplanFailure(f"replan late (> {late_ms:.0f} ms)", late_ms, WorkerFault.LATE)

    async def _request(self, args: tuple[Any, ...], timeout_s: float | None) -> ReplanOutcome | ReplanFailure:
        out = await self._ask(_Op.REPLAN, args, timeout_s)
        if isinstance(out, ReplanFailure):
            return out
        result, error, ms = out
        if result is None:
            return ReplanFailure(error or "planner returned nothing", ms)
        return ReplanOutcome(result, ms)
