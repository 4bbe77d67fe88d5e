"""The companion process: one flight of one mission, closed loop over MAVLink.

``async with Companion(mission, config) as c: outcome = await c.fly()``.

The process only wires small services into one TaskGroup of named tasks:

* ``link`` — the MAVLink connection (its own receive / heartbeat / tlog tasks);
* ``clock-sync`` — :class:`~companion.runtime.telemetry_view.TelemetryView` (vehicle clock, track history);
* ``bearings`` — :class:`~companion.runtime.jammers.JammerService` (JAMMER_BEARING into the tracker);
* ``sensors`` — :class:`~companion.runtime.sensors.SensorService` (SENSOR_LINK bits; skip / give-up policy);
* ``progress`` — :class:`~companion.runtime.status.StatusReporter`'s status line;

and, once preflight found the vehicle (:meth:`Companion._start_flight`):

* ``setpoints`` — the setpoint stream at ``planner.setpoint_hz`` (never waits for anything);
* ``watchdog`` — :class:`~companion.runtime.failsafes.Failsafes`;
* ``replan`` — :class:`~companion.runtime.replan_loop.ReplanLoop`, in a worker process (warmed up by one plan
  before take-off).

The mission sequence itself runs in :meth:`Companion.fly`
(:class:`~companion.runtime.sequencer.Sequencer`); the phase and who commands the vehicle
are one machine (:class:`~companion.runtime.control.FlightControl`). Every phase change and
failsafe is an event (logged, sent as STATUSTEXT so it is in the tlog, and offered to the
ground link).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import Callable, Coroutine, Sequence
from dataclasses import dataclass
from typing import Any

from companion.estimation.tracker import JammerTracker
from companion.link.clock import LinkClock
from companion.link.connection import MavConnection
from companion.runtime.capability import PLAN_SHARE, SpeedVerdict, TopSpeedWatch
from companion.runtime.clock import VehicleClock
from companion.runtime.commands import OperatorCommands
from companion.runtime.config import RuntimeConfig
from companion.runtime.control import FlightControl
from companion.runtime.envelope import FlightEnvelope
from companion.runtime.failsafes import Failsafes
from companion.runtime.guard import SetpointGuard
from companion.runtime.jammers import JammerService
from companion.runtime.outcome import FlightOutcome, flight_outcome
from companion.runtime.phases import Event, EventLog
from companion.runtime.planner_log import PlannerLog
from companion.runtime.planner_worker import PlannerWorker
from companion.runtime.replan_loop import ReplanLoop
from companion.runtime.sensors import SensorService
from companion.runtime.sequencer import Sequencer
from companion.runtime.setpoints import SetpointStreamer
from companion.runtime.status import FlightStatus, StatusReporter
from companion.runtime.telemetry_view import AUTOPILOT_COMPONENT, TelemetryView
from companion.runtime.vehicle import Flight, Vehicle
from uavdc.dialect import uavdc as mavlink
from uavdc.errors import LinkError, UavdcError
from uavdc.mission import Mission

__all__ = ["Companion"]

log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class _Services:
    """What exists while the companion is entered (the link is open)."""

    view: TelemetryView
    jammers: JammerService
    planner_log: PlannerLog
    status: StatusReporter
    sequencer: Sequencer


class Companion:
    """One flight of ``mission``: enter to open the link and start the services, then :meth:`fly`.

    While flying, :meth:`request` takes operator commands and :meth:`status` reads the flight
    (both synchronous, for the ground link); ``events`` is the flight's record.
    """

    def __init__(self, mission: Mission, config: RuntimeConfig,
                 *, on_event: Callable[[Event], None] | None = None) -> None:
        self.mission = mission
        self.config = config
        self.clock = VehicleClock(time_scale=config.time_scale)
        self.events = EventLog(self.clock.now)
        if on_event is not None:
            self.events.subscribe(on_event)
        self.events.subscribe(self._log_event)
        self.control = FlightControl(self.events)
        self.sensors = SensorService(mission, self.events)
        self.guard = SetpointGuard.from_mission(mission)
        self.conn: MavConnection | None = None
        self.streamer: SetpointStreamer | None = None
        self._services: _Services | None = None
        self._flight: Flight | None = None
        self._worker: PlannerWorker | None = None
        self._envelope: FlightEnvelope | None = None  # the vehicle's, lowered to what it demonstrably flies
        self._commands = OperatorCommands(self.control, self._spawn)
        self._group: asyncio.TaskGroup | None = None
        self._tasks: list[asyncio.Task[Any]] = []
        self._stack = contextlib.AsyncExitStack()

    # ------------------------------------------------------------------ lifecycle

    async def __aenter__(self) -> Companion:
        try:
            return await self._enter()
        except BaseException:
            await self._stack.aclose()  # undo whatever was opened before the failure
            raise

    async def _enter(self) -> Companion:
        cfg, out = self.config, self.config.out_dir
        log_stream = None
        if out is not None:
            out.mkdir(parents=True, exist_ok=True)
            (out / "mission.json").write_text(self.mission.model_dump_json(indent=2))
            log_stream = self._stack.enter_context((out / "planner.jsonl").open("w", buffering=1))
        conn = await self._stack.enter_async_context(MavConnection(
            list(cfg.connect), system_id=cfg.target_system, tlog=(out / "flight.tlog") if out else None,
            clock=LinkClock(monotonic_s=self.clock.local_s), link_timeout_s=max(cfg.telemetry_timeout_s * 2, 3.0),
            heartbeat_period_s=1.0 / cfg.time_scale, signing=cfg.signing,
        ))
        view = TelemetryView(conn, self.clock, system=cfg.target_system, timeout_s=cfg.telemetry_timeout_s)
        jammers = JammerService(self.mission, view, self.clock.now)
        status = StatusReporter(self.mission, clock=self.clock.now, control=self.control, view=view,
                                sensors=self.sensors, jammers=jammers,
                                last_solve_ms=lambda: self._flight.replan.last_solve_ms if self._flight else None,
                                plan_age_s=lambda: self._flight.replan.plan_age_s() if self._flight else None,
                                verified_until_s=lambda: self._flight.replan.verified_until_s if self._flight else None)
        sequencer = Sequencer(self.mission, cfg, clock=self.clock, control=self.control, link=conn, view=view,
                              sensors=self.sensors, start_flight=self._start_flight)
        self._services = _Services(view, jammers, PlannerLog(self.mission, log_stream), status, sequencer)
        self.conn = conn  # from here on the supervisor asks for the status
        self._group = await self._stack.enter_async_context(asyncio.TaskGroup())
        self._spawn(view.run_clock_sync(), "clock-sync")
        self._spawn(jammers.run(conn, self.clock.wall_s), "bearings")
        self._spawn(self.sensors.run(conn, self.clock.wall_s), "sensors")
        if cfg.progress is not None:
            self._spawn(status.run_progress(cfg.progress, cfg.progress_period_s), "progress")
        return self

    async def __aexit__(self, *exc: object) -> None:
        for t in list(self._tasks):
            t.cancel()
        await self._stack.__aexit__(*exc)  # type: ignore[arg-type]

    def _spawn(self, coro: Coroutine[Any, Any, None], name: str) -> asyncio.Task[Any]:
        assert self._group is not None
        task = self._group.create_task(coro, name=name)
        self._tasks.append(task)
        # Finished tasks are dropped: a long flight spawns re-engages, replans-now, ... without bound.
        task.add_done_callback(lambda t: self._tasks.remove(t) if t in self._tasks else None)
        return task

    async def _start_flight(self, vehicle: Vehicle) -> Flight:
        """The vehicle is found: start the planner (within the flight envelope its parameters allow), the
        setpoint stream, the watchdog and the replan loop."""
        svc = self._require()
        cfg = self.config
        planned = vehicle.envelope.apply(self.mission)
        worker = self._worker = await self._stack.enter_async_context(PlannerWorker(
            planned, in_process=cfg.planner_in_process, on_event=lambda text: self.events.emit("planner", text)))
        replan: ReplanLoop
        # The guard's refusals go to the replan loop (bound below: the loop needs the streamer first).
        streamer = SetpointStreamer(
            vehicle.link, (cfg.target_system, AUTOPILOT_COMPONENT), self.guard, vehicle.frame_map,
            clock=self.clock.now, boot_ms=self.clock.boot_ms, rate_hz=self.mission.planner.setpoint_hz,
            time_scale=cfg.time_scale, on_guard=lambda reason: replan.on_guard(reason),
            vehicle_position=vehicle.view.vehicle_xyh, resync=self.clock,
        )
        replan = ReplanLoop(planned, clock=self.clock, control=self.control, view=vehicle.view,
                            sensors=self.sensors, jammers=svc.jammers, worker=worker,
                            streamer=streamer, planner_log=svc.planner_log)
        flight = self._flight = Flight(vehicle, streamer, replan, planned)
        self._envelope = vehicle.envelope
        self.streamer = streamer
        watch = TopSpeedWatch(clock=self.clock, control=self.control, view=vehicle.view, stream=streamer,
                              on_verdict=lambda verdict: self._slower(flight, verdict))
        failsafes = Failsafes(planned, cfg, clock=self.clock, control=self.control, flight=flight,
                              spawn=self._spawn, parameters=lambda: vehicle.params)
        self._spawn(streamer.run(), "setpoints")
        self._spawn(failsafes.run(), "watchdog")
        self._spawn(replan.run(), "replan")
        self._spawn(watch.run(), "top-speed")
        # The first replan after take-off must be a warm one. Starting the worker (its interpreter, the
        # imports, the solver structures) takes seconds on a small board, and the climb can be shorter
        # than that (at a speed-up, or a low take-off height): so it plans once on the ground, before arming.
        try:
            async with asyncio.timeout(cfg.ready_timeout_s):
                await replan.warm_up()
        except TimeoutError:
            self.events.emit("planner", f"the planner did not answer within {cfg.ready_timeout_s:g} s; "
                                        "taking off with a cold planner")
        return flight

    def _slower(self, flight: Flight, verdict: SpeedVerdict) -> None:
        """The vehicle flies slower than it is asked to: plan within what it flew from now on (an event; the
        record's envelope says it)."""
        if self._envelope is None:
            return
        lowered = self._envelope.slower(verdict.plan_mps, f"demonstrated {verdict.flown_mps:.1f} m/s × {PLAN_SHARE:g}")
        if lowered is self._envelope:
            return
        self._envelope = lowered
        self.events.emit("limits", f"{verdict.describe()}: planning within {lowered.v_xy_mps:.1f} m/s from now")
        self._spawn(flight.replan.retarget(lowered.apply(self.mission)), "retarget")

    def _require(self) -> _Services:
        if self._services is None:
            raise UavdcError("the companion is not running (use it as 'async with Companion(...)')")
        return self._services

    # ------------------------------------------------------------------ events

    def _log_event(self, ev: Event) -> None:
        log.info("[%s] %s: %s", ev.phase, ev.kind, ev.text)
        if self.conn is not None:
            text = f"uavdc {ev.kind}: {ev.text}"[:50]
            msg = self.conn.mav.statustext_encode(mavlink.MAV_SEVERITY_INFO, text.encode())
            # Fire and forget: an event must never block the flight.
            with contextlib.suppress(RuntimeError):
                asyncio.get_running_loop().create_task(self._send_quiet(msg))

    async def _send_quiet(self, msg: Any) -> None:
        if self.conn is not None:
            with contextlib.suppress(LinkError):
                await self.conn.send(msg)

    # ------------------------------------------------------------------ the public interface

    async def fly(self) -> FlightOutcome:
        """Fly the mission; returns the outcome (never raises for flight events)."""
        return await self._require().sequencer.fly()

    async def check(self) -> Vehicle:
        """Connect and run PREFLIGHT only: the vehicle, its flight envelope and its payloads (nothing flies)."""
        return await self._require().sequencer.check()

    def request(self, command: str) -> str | None:
        """An operator command while flying: 'abort' (hold here), 'rtl', 'land'. None = accepted, else why not."""
        return self._commands.request(command, self._flight)

    def status(self) -> FlightStatus:
        """The flight now, for the ground link (never waits)."""
        return self._require().status.status()

    def outcome(self, completed: bool, reason: str) -> FlightOutcome:
        """The outcome as things stand (e.g. for a flight cancelled before take-off)."""
        return flight_outcome(completed, reason, self.events, self.sensors)

    @property
    def planner_worker(self) -> PlannerWorker | None:
        """The supervised planner process (its pid, its restarts); None until the vehicle is found."""
        return self._worker

    @property
    def envelope(self) -> FlightEnvelope | None:
        """The limits the flight is planned within (the mission's cut to the autopilot's); None before PREFLIGHT."""
        return self._envelope

    @property
    def tracker(self) -> JammerTracker | None:
        return None if self._services is None else self._services.jammers.tracker

    @property
    def replans(self) -> int:
        return 0 if self._flight is None else self._flight.replan.replans

    @property
    def replans_failed(self) -> int:
        return 0 if self._flight is None else self._flight.replan.replans_failed

    @property
    def solve_ms(self) -> Sequence[float]:
        """Recent replan solve times (the planner log has them all)."""
        return () if self._flight is None else self._flight.replan.solve_ms
