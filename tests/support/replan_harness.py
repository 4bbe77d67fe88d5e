"""A :class:`~companion.runtime.replan_loop.ReplanLoop` against fakes: a clock the test sets, a scripted planner,
a measured state the test moves, and a streamer that only holds its source (no sockets, no processes).

``h = ReplanHarness()``; ``h.clock.t = 10.0``; ``h.measured = state``; ``h.worker.plans.append(fn)`` where
``fn(start) -> PlanResult`` answers the next replan (and may advance ``h.clock.t`` to make it late);
``await h.loop.replan_once()``; ``h.streamer.source`` is what the stream would send; ``h.events()`` their texts.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from companion.planning.bspline import UniformBSpline
from companion.planning.dynamics import rollout
from companion.planning.types import PlanResult, SolveStats, Trajectory, VehicleState
from companion.runtime.control import Authority, FlightControl
from companion.runtime.phases import EventLog, Phase
from companion.runtime.planner_worker import ReplanOutcome
from companion.runtime.replan_loop import ReplanLoop
from companion.runtime.sources import SetpointSource, SplineSource
from uavdc.mission import Mission, load_mission

__all__ = ["MISSION", "ReplanHarness", "jerk_plan", "plan_result", "spline_source"]

MISSION = load_mission(Path(__file__).resolve().parents[2] / "missions" / "paper-static-jamming.json")


class FakeClock:
    """Vehicle time the test sets (``t``); time_scale 1."""

    def __init__(self, t: float = 0.0) -> None:
        self.t = t
        self.time_scale = 1.0
        self.rate = 1.0  # vehicle s per wall s
        self.settled = True  # no freeze being judged (companion.runtime.clock)

    def now(self) -> float:
        return self.t

    def wall_s(self, vehicle_s: float) -> float:
        return vehicle_s


@dataclass
class FakeStreamer:
    enabled: bool = True
    source: SetpointSource | None = None

    def set_source(self, source: SetpointSource) -> None:
        self.source = source


@dataclass
class FakeWorker:
    """Answers each replan with the next scripted plan function (start state -> PlanResult)."""

    plans: list[Callable[[VehicleState], PlanResult]] = field(default_factory=list)
    starts: list[VehicleState] = field(default_factory=list)

    ahead: list[VehicleState] = field(default_factory=list)  # the starts asked of plan_ahead
    forgets: list[bool] = field(default_factory=list)  # forget_newest of every request
    budgets: list[float | None] = field(default_factory=list)  # budget_ms of every request
    delay_s: float = 0.0  # wall time each answer takes

    async def replan(self, state: VehicleState, jammers: Any, bits: Any, **kwargs: Any) -> ReplanOutcome:
        self.starts.append(state)
        self.forgets.append(bool(kwargs.get("forget_newest", False)))
        self.budgets.append(kwargs.get("budget_ms"))
        if self.delay_s:
            await asyncio.sleep(self.delay_s)
        return ReplanOutcome(self.plans.pop(0)(state), 1.0)

    async def plan_ahead(self, state: VehicleState, jammers: Any, bits: Any, **kwargs: Any) -> ReplanOutcome:
        self.ahead.append(state)
        return await self.replan(state, jammers, bits, **kwargs)


def jerk_plan(start: VehicleState, jerks: ArrayLike, slot_s: float = 1.0) -> Trajectory:
    """The jerk-model trajectory (12)-(14) from ``start`` with the jerks (N, 3) per slot."""
    j = np.asarray(jerks, dtype=float).reshape(-1, 3)
    p, v, a = rollout(start.p, start.v, start.a, j, slot_s)
    t = start.t_s + slot_s * np.arange(j.shape[0] + 1)
    return Trajectory(t_s=t, p=p, v=v, a=a, j=j)


def plan_result(tr: Trajectory, *, verified_until_s: float | None = None) -> PlanResult:
    """A feasible plan of ``tr``, verified to ``verified_until_s`` (default: its whole length)."""
    verified = float(tr.t_s[-1]) if verified_until_s is None else verified_until_s
    return PlanResult(trajectory=tr, feasible=True, why=(), sensors=(), corridors=(), min_clearance_m=10.0,
                      stats=SolveStats(ms=1.0, iterations=1, status="converged", objective=0.0, initializer="cfc"),
                      verified_until_s=verified)


def spline_source(tr: Trajectory) -> SplineSource:
    return SplineSource(UniformBSpline.from_states(tr.p, tr.v, tr.a, float(tr.t_s[0]), tr.slot_s))


class ReplanHarness:
    def __init__(self, mission: Mission = MISSION, *, t0_s: float = 10.0, phase: Phase = Phase.TRANSIT) -> None:
        self.mission = mission
        self.clock = FakeClock(t0_s)
        self.control = FlightControl(EventLog(self.clock.now))
        for step in (Phase.PREFLIGHT, Phase.TAKEOFF, Phase.TRANSIT)[: 2 if phase is Phase.TAKEOFF else 3]:
            self.control.enter(step)
        self.control.authority = Authority.IN_CONTROL
        self.measured: VehicleState | None = None
        self.streamer = FakeStreamer()
        self.worker = FakeWorker()
        # The measurement's own stamp: as fresh as the clock unless a test sets ``measured_age_s``.
        self.measured_age_s = 0.0
        view = SimpleNamespace(measured_state=self._measured, latest=lambda name: SimpleNamespace(
            time_boot_ms=round((self.clock.t - self.measured_age_s) * 1000.0)))
        sensors = SimpleNamespace(planner_bits=lambda: np.zeros(len(mission.sensors)),
                                  bits_remaining=lambda: np.zeros(len(mission.sensors)),
                                  note_corridors=lambda corridors: False)
        jammers = SimpleNamespace(planner_estimates=lambda t_s: [], tracked_now=lambda: (0.0, {}))
        self.logged: list[dict[str, Any]] = []  # the keyword arguments of every planner-log record
        log = SimpleNamespace(record=lambda *args, **kwargs: self.logged.append(kwargs))
        self.loop = ReplanLoop(mission, clock=self.clock, control=self.control, view=view,  # type: ignore[arg-type]
                               sensors=sensors, jammers=jammers, worker=self.worker,  # type: ignore[arg-type]
                               streamer=self.streamer, planner_log=log)  # type: ignore[arg-type]

    def _measured(self) -> VehicleState | None:
        m = self.measured
        # As TelemetryView gives it: stamped with the clock's time, not the message's.
        return None if m is None else VehicleState(t_s=self.clock.t, p=m.p, v=m.v, a=m.a)

    def events(self, kind: str = "replan") -> list[str]:
        return [e.text for e in self.control.events.history if e.kind == kind]
