"""The supervised planner worker as a real process: killed, stopped or looping, it is replaced."""

from __future__ import annotations

import asyncio
import os
import signal
from pathlib import Path

import numpy as np

from companion.planning.types import VehicleState
from companion.runtime.autopilot import sleep_until
from companion.runtime.planner_worker import (
    WORKER_NICE,
    HangLimits,
    PlannerWorker,
    ReplanFailure,
    ReplanOutcome,
    WorkerFault,
)
from uavdc.mission import load_mission

MISSION = load_mission(Path(__file__).resolve().parents[2] / "missions" / "paper-no-jamming.json")
BITS = np.array([s.data_bits for s in MISSION.sensors], dtype=float)
HOVER = VehicleState.at_rest(MISSION.start, t_s=5.0)


def _state_of(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except FileNotFoundError:
        return "gone"


async def test_a_killed_worker_is_replaced_and_the_next_replan_is_answered() -> None:
    events: list[str] = []
    async with PlannerWorker(MISSION, on_event=events.append) as worker:
        first = await worker.replan(HOVER, [], BITS)
        assert isinstance(first, ReplanOutcome) and first.result.feasible
        old = worker.pid
        assert old is not None
        assert os.getpriority(os.PRIO_PROCESS, old) >= os.getpriority(os.PRIO_PROCESS, 0) + min(WORKER_NICE, 1)
        os.kill(old, signal.SIGKILL)
        await sleep_until(lambda: worker.restarts, 10.0)  # noticed while idle, without a replan to fail
        again = await worker.replan(HOVER, [], BITS)
        assert isinstance(again, ReplanOutcome) and again.result.feasible
        assert worker.pid not in (None, old)
        (restart,) = worker.restarts
        assert restart.fault is WorkerFault.DIED and restart.pid == old and "SIGKILL" in restart.detail
    assert any(f"planner worker died (pid {old}: killed by SIGKILL)" in e for e in events), events
    assert any("cold one" in e for e in events)


async def test_a_worker_killed_during_a_replan_fails_that_replan_and_answers_the_next() -> None:
    async with PlannerWorker(MISSION) as worker:
        assert isinstance(await worker.replan(HOVER, [], BITS), ReplanOutcome)
        old = worker.pid
        assert old is not None
        pending = asyncio.create_task(worker.replan(HOVER, [], BITS, remember=False))
        await asyncio.sleep(0)  # sent
        os.kill(old, signal.SIGKILL)
        out = await pending
        if isinstance(out, ReplanFailure):  # killed before it answered (nearly always)
            assert out.fault is WorkerFault.DIED
        assert isinstance(await worker.replan(HOVER, [], BITS), ReplanOutcome)


async def test_a_stopped_worker_is_killed_as_hung_and_replaced() -> None:
    events: list[str] = []
    limits = HangLimits(silent_s=1.0, cpu_s=10.0, wall_s=120.0)
    async with PlannerWorker(MISSION, limits=limits, on_event=events.append) as worker:
        assert isinstance(await worker.replan(HOVER, [], BITS), ReplanOutcome)
        old = worker.pid
        assert old is not None
        os.kill(old, signal.SIGSTOP)
        out = await worker.replan(HOVER, [], BITS)
        assert isinstance(out, ReplanFailure) and out.fault is WorkerFault.HUNG and "stopped" in out.reason
        assert isinstance(await worker.replan(HOVER, [], BITS), ReplanOutcome)  # the new one, cold
        assert _state_of(old) in ("gone", "Z")  # SIGKILL ends a stopped process too
    assert any(f"planner worker hung (pid {old}: stopped" in e and "process state T" in e for e in events), events


class _Spinning(list):  # type: ignore[type-arg]
    """Jammers the planner can never finish reading: a planner stuck in a Python loop (it pickles by
    reference, so the worker imports this module and spins in it)."""

    def __reduce__(self) -> tuple[type, tuple[()]]:
        return (_Spinning, ())  # pickled empty: only the worker reads it

    def _spin(self) -> None:
        while True:
            pass

    def __iter__(self):  # type: ignore[no-untyped-def]
        self._spin()

    def __len__(self) -> int:
        self._spin()
        return 0

    def __bool__(self) -> bool:
        self._spin()
        return False


async def test_a_looping_replan_is_killed_past_its_cpu_limit_and_the_limit_then_grows() -> None:
    """A loop: the worker keeps beating (from a thread of its own) while one replan burns CPU."""
    limits = HangLimits(silent_s=5.0, cpu_s=1.0, wall_s=120.0)
    async with PlannerWorker(MISSION, limits=limits) as worker:
        assert isinstance(await worker.replan(HOVER, [], BITS), ReplanOutcome)
        old = worker.pid
        out = await worker.replan(HOVER, _Spinning(), BITS)
        assert isinstance(out, ReplanFailure) and out.fault is WorkerFault.HUNG and "of CPU" in out.reason, out
        assert worker.limits.cpu_s == 2 * limits.cpu_s  # a planner just slow here is not killed for ever
        assert isinstance(await worker.replan(HOVER, [], BITS), ReplanOutcome)
        assert worker.limits.cpu_s == limits.cpu_s  # an answer: back to the normal limit
        assert worker.pid != old


def _top_speed_mps(out: ReplanOutcome | ReplanFailure) -> float:
    assert isinstance(out, ReplanOutcome) and out.result.feasible, out
    return float(np.max(np.linalg.norm(out.result.trajectory.v[:, :2], axis=1)))


async def test_a_retargeted_worker_and_its_successor_plan_within_the_new_limits() -> None:
    """The vehicle flies slower than its envelope: the worker plans the lowered limits from then on, and so
    does the worker that replaces it."""
    slow = MISSION.model_copy(update={"vehicle": MISSION.vehicle.model_copy(update={"v_max_mps": 5.0})})
    async with PlannerWorker(MISSION) as worker:
        assert _top_speed_mps(await worker.replan(HOVER, [], BITS, remember=False)) > 6.0
        assert await worker.retarget(slow) is None
        assert _top_speed_mps(await worker.replan(HOVER, [], BITS)) <= 5.0 + 1e-6
        old = worker.pid
        assert old is not None
        os.kill(old, signal.SIGKILL)
        await sleep_until(lambda: worker.restarts, 10.0)
        assert _top_speed_mps(await worker.replan(HOVER, [], BITS)) <= 5.0 + 1e-6
        assert worker.pid not in (None, old)


async def test_a_retarget_in_process_takes_effect_too() -> None:
    slow = MISSION.model_copy(update={"vehicle": MISSION.vehicle.model_copy(update={"v_max_mps": 5.0})})
    async with PlannerWorker(MISSION, in_process=True) as worker:
        assert _top_speed_mps(await worker.replan(HOVER, [], BITS, remember=False)) > 6.0
        assert await worker.retarget(slow) is None
        assert _top_speed_mps(await worker.replan(HOVER, [], BITS)) <= 5.0 + 1e-6
