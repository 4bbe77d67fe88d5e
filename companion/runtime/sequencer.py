"""The mission sequence: PREFLIGHT → TAKEOFF → COLLECT / TRANSIT → LAND → DONE.

PREFLIGHT waits for the autopilot's heartbeat, its local-frame origin and a position;
TAKEOFF engages OFFBOARD / GUIDED, arms and climbs; the mission loop switches between
COLLECT and TRANSIT until Algorithm 5's stop (within ζ of the goal, at rest, no SN left
to serve), enforces the mission time limit (give up the SNs still missing data and fly
the planned way to the goal; if that overruns too, RTL) and lands. Any error while
airborne in our hands ends in RTL: an airborne vehicle is never left uncommanded.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import logging
import math
from collections.abc import Awaitable, Callable

import numpy as np

from companion.link.connection import MavConnection
from companion.link.params import ParamClient, ParamEncoding, ParamValue
from companion.link.streams import keep_streams
from companion.planning.types import Corridor, VehicleState
from companion.runtime.autopilot import Autopilot, adapter_for, sleep_until
from companion.runtime.climb import CLIMB_V_MPS
from companion.runtime.clock import VehicleClock
from companion.runtime.config import RuntimeConfig
from companion.runtime.control import FLYING, ControlEvent, FlightControl
from companion.runtime.envelope import FlightEnvelope, autopilot_limits, limit_params
from companion.runtime.origin import wait_origin
from companion.runtime.outcome import FlightOutcome, flight_outcome
from companion.runtime.phases import Phase
from companion.runtime.sensors import SensorService
from companion.runtime.setpoints import HoldSource, SplineSource
from companion.runtime.telemetry_view import AUTOPILOT_COMPONENT, TelemetryView
from companion.runtime.vehicle import Flight, Vehicle
from uavdc.dialect import uavdc as mavlink
from uavdc.errors import UavdcError, VehicleError
from uavdc.frames import FrameMap, Geodetic
from uavdc.mission import Mission

__all__ = ["GOAL_SPEED_MPS", "GOAL_ZETA_M", "Sequencer", "default_mission_limit_s", "time_to_goal_s"]

log = logging.getLogger(__name__)

# Arrival: Algorithm 5 stops replanning within ζ of the goal.
GOAL_ZETA_M = 1.5
GOAL_SPEED_MPS = 0.6
PRESTREAM_S = 1.2  # vehicle s of setpoints before OFFBOARD (PX4 wants > 2 Hz for >= 1 s)
LOOP_PERIOD_S = 0.1  # vehicle s between checks of the mission loop
PARAM_TIMEOUT_S, PARAM_RETRIES = 0.5, 1  # wall s per parameter request, and the retries
BEARING_PAYLOAD_COMPONENT = mavlink.MAV_COMP_ID_PERIPHERAL  # 158: the direction finder (docs/mavlink.md)


class Sequencer:
    """Flies one mission; ``start_flight`` is called once the vehicle is found and returns what flies it."""

    def __init__(self, mission: Mission, config: RuntimeConfig, *, clock: VehicleClock, control: FlightControl,
                 link: MavConnection, view: TelemetryView, sensors: SensorService,
                 start_flight: Callable[[Vehicle], Awaitable[Flight]]) -> None:
        self._mission = mission
        self._config = config
        self._clock = clock
        self._control = control
        self._events = control.events
        self._link = link
        self._view = view
        self._sensors = sensors
        self._start_flight = start_flight
        self._flight: Flight | None = None
        self._landed_at_goal = False

    async def fly(self) -> FlightOutcome:
        """Fly the mission; returns the outcome (never raises for flight events)."""
        try:
            flight = self._flight = await self._start_flight(await self._preflight())
            await self._takeoff(flight)
            self._begin_mission(flight)
            await self._mission_loop(flight)
        except Exception as exc:  # the process never crashes: an airborne vehicle is brought home
            reason = str(exc) or type(exc).__name__
            if not isinstance(exc, UavdcError | TimeoutError):
                log.exception("internal error while flying")
                reason = f"internal error {type(exc).__name__}: {reason}"
            self._events.emit("error", reason)
            if self._flight is not None and self._airborne_in_our_hands():
                # Never leave an airborne vehicle uncommanded in OFFBOARD/GUIDED: bring it home.
                await self._return_after_error(self._flight, reason)
            elif self._control.phase not in (Phase.DONE, Phase.ABORT, Phase.IDLE):
                with contextlib.suppress(Exception):
                    self._control.enter(Phase.ABORT, reason)
            return self._outcome(False, reason)
        pilot = self._control.pilot
        if self._landed_at_goal and pilot is None:
            unexplained = [sf for sf in self._sensors.shortfalls() if not sf.kind.verified]
            if unexplained:
                # Landed at the goal, but data is missing that the radio model does not explain.
                return self._outcome(False, "landed at the goal short of data without a verified reason: "
                                     + "; ".join(sf.describe() for sf in unexplained))
            return self._outcome(True, "mission complete")
        why = f"pilot took over in {pilot}" if pilot else f"ended in {self._control.phase} without landing at the goal"
        return self._outcome(False, why)

    async def check(self) -> Vehicle:
        """PREFLIGHT alone (``companion run --check``): find the vehicle, read its limits, hear the payloads;
        nothing is armed or commanded. Raises what the preflight of a flight would raise."""
        try:
            return await self._preflight()
        finally:
            with contextlib.suppress(Exception):
                self._control.enter(Phase.IDLE, "check finished: nothing was armed")

    def _begin_mission(self, flight: Flight) -> None:
        """After the climb: COLLECT/TRANSIT, unless a failsafe or the operator took the flight elsewhere meanwhile
        (an RTL during the climb stays an RTL; the mission loop waits for its landing)."""
        phase = self._control.phase
        if phase is not Phase.TAKEOFF:
            self._events.emit("flight", f"the climb ended in {phase}: the mission does not start")
            return
        self._control.enter(self._collect_phase(flight), "mission started")
        flight.replan.request_now()

    def _outcome(self, completed: bool, reason: str) -> FlightOutcome:
        return flight_outcome(completed, reason, self._events, self._sensors)

    # -- preflight and take-off ---------------------------------------------------------------------------

    async def _preflight(self) -> Vehicle:
        cfg = self._config
        target = (cfg.target_system, AUTOPILOT_COMPONENT)
        self._control.enter(Phase.PREFLIGHT, "waiting for the autopilot")
        peer = await self._link.wait_heartbeat(cfg.ready_timeout_s, system=cfg.target_system)
        autopilot = adapter_for(self._view.latest("HEARTBEAT"), target)
        self._streams = await keep_streams(self._link, target, peer.autopilot)  # ArduPilot sends nothing unasked
        self._events.emit("link", f"autopilot {peer.autopilot_name} ({autopilot.flavour}) found")
        origin = await wait_origin(self._link, self._view, target, cfg.ready_timeout_s)
        home = self._mission.home
        frame_map = FrameMap.between(Geodetic(home.lat_deg, home.lon_deg, home.alt_m), origin)
        self._view.frame_map = frame_map
        await sleep_until(lambda: self._view.measured_state() is not None and self._clock.synced,
                          cfg.ready_timeout_s, what="local position")
        st = self._view.measured_state()
        assert st is not None
        self._events.emit("link", f"vehicle at ({st.p[0]:.1f}, {st.p[1]:.1f}, {st.p[2]:.1f}) in the mission frame")
        envelope, params = await self._read_limits(autopilot, target, peer.autopilot)
        await self._expect_payloads()
        return Vehicle(autopilot, self._link, self._view, frame_map, envelope, params)

    async def _expect_payloads(self) -> None:
        """The payloads the mission needs must be heard before take-off: the data radio (SENSOR_LINK) when it
        has SNs, the direction finder (JAMMER_BEARING, or its HEARTBEAT as component 158) when it has jammers.
        A silent payload would fly the whole mission and collect nothing (VehicleError, on the ground)."""
        wait_s = self._config.payload_timeout_s
        if self._mission.sensors:
            try:
                await sleep_until(lambda: self._sensors.heard_any, wait_s, what="SENSOR_LINK")
            except VehicleError as exc:
                raise VehicleError(f"no SENSOR_LINK from the data radio within {wait_s:g} s: is its link "
                                   "connected (--connect) and is it on?") from exc
        if self._mission.jammers:
            def bearing_payload() -> bool:
                return (self._link.latest("JAMMER_BEARING") is not None
                        or self._link.latest("HEARTBEAT", component=BEARING_PAYLOAD_COMPONENT) is not None)

            try:
                await sleep_until(bearing_payload, wait_s, what="JAMMER_BEARING")
            except VehicleError as exc:
                raise VehicleError(f"no JAMMER_BEARING (nor a heartbeat of component {BEARING_PAYLOAD_COMPONENT}) "
                                   f"from the direction finder within {wait_s:g} s: is its link connected?") from exc

    async def _read_limits(self, autopilot: Autopilot, target: tuple[int, int],
                           autopilot_type: int) -> tuple[FlightEnvelope, dict[str, float]]:  # fmt: skip
        """The autopilot's limits and failsafe parameters, and the envelope the mission is planned within.

        An absurd limit raises :class:`~uavdc.errors.VehicleLimitsError` (naming the parameter) before
        take-off; one that does not answer stays at the firmware default, and the event says so.
        """
        client = ParamClient(self._link, target, ParamEncoding.for_autopilot(autopilot_type),
                             timeout_s=PARAM_TIMEOUT_S, retries=PARAM_RETRIES)
        names = [spec.name for spec in limit_params(autopilot.flavour)] + list(autopilot.failsafe_params)
        read = await client.read_many(names)
        limits = autopilot_limits(autopilot.flavour, read)
        envelope = FlightEnvelope.of(self._mission, limits)
        self._events.emit("limits", envelope.describe())
        missing = [name for name, got in read.items() if not isinstance(got, ParamValue)]
        if missing:
            self._events.emit("limits", "unreadable, firmware defaults assumed: " + ", ".join(missing))
        return envelope, {name: got.value for name, got in read.items() if isinstance(got, ParamValue)}

    async def _takeoff(self, flight: Flight) -> None:
        ap, streamer = flight.vehicle.autopilot, flight.streamer
        h = self._mission.takeoff_h_m
        st = self._view.measured_state()
        assert st is not None
        self._control.enter(Phase.TAKEOFF, f"climbing to {h:g} m")
        ground = (float(st.p[0]), float(st.p[1]), float(st.p[2]))
        if ap.needs_setpoint_prestream:
            streamer.set_source(HoldSource(ground, near_ground_ok=True))
            streamer.enabled = True
            await asyncio.sleep(self._clock.wall_s(PRESTREAM_S))
        await flight.vehicle.engage(self._control)
        await ap.arm(self._link)
        if ap.climbs_with_setpoints:
            st = self._view.measured_state()
            assert st is not None
            climb = flight.takeoff_climb(st)
            streamer.set_source(SplineSource(climb, near_ground_ok=True))
            flight.replan.expect_climb(climb)  # its first plan starts where the climb ends
        else:
            await ap.takeoff(self._link, h)
        climb_s = 60.0 + 3 * h + 2 * h / min(CLIMB_V_MPS, self._mission.vehicle.v_max_mps)
        climbing = (Phase.TAKEOFF, Phase.HOLD)
        try:
            await sleep_until(lambda: self._climbed(h, flight) or self._control.phase not in climbing,
                              self._clock.wall_s(climb_s), what=f"take-off to {h:g} m")
        finally:
            flight.replan.expect_climb(None)
        st = self._view.measured_state()
        assert st is not None
        if self._control.phase is not Phase.TAKEOFF:
            return  # a failsafe or the operator ended the climb (_begin_mission says so)
        if not ap.climbs_with_setpoints:
            streamer.set_source(HoldSource((float(st.p[0]), float(st.p[1]), h)))
            streamer.enabled = True
        self._events.emit("flight", f"at take-off height {st.p[2]:.1f} m")

    def _climbed(self, h: float, flight: Flight) -> bool:
        """At the take-off height and at rest, or flying on in the first plan the climb handed over to (which
        starts at the climb's end: the vehicle need not come to rest, nor stay at the take-off height)."""
        flown = flight.replan.flown
        if flown is not None and self._clock.now() >= flown.start_s:
            return True
        s = self._view.measured_state()
        return s is not None and s.p[2] >= h - 0.7 and float(np.linalg.norm(s.v)) < 1.0

    # -- the mission ----------------------------------------------------------------------------------------

    async def _mission_loop(self, flight: Flight) -> None:
        t_start = self._clock.now()
        limit = self._config.mission_timeout_s
        extended = False
        while True:
            await asyncio.sleep(self._clock.wall_s(LOOP_PERIOD_S))
            phase = self._control.phase
            if phase == Phase.ABORT:
                await self._wait_landed()
                return
            if phase in (Phase.RTL, Phase.LAND):
                await self._wait_landed()
                with contextlib.suppress(Exception):
                    self._control.enter(Phase.DONE, f"landed after {phase}")
                return
            if phase == Phase.HOLD and self._control.operator_hold:
                continue  # holding on the operator's word until rtl/land
            if phase in (Phase.COLLECT, Phase.TRANSIT):
                if self._arrived():
                    break
                self._control.enter(self._collect_phase(flight))
            if limit is None:
                limit = default_mission_limit_s(self._mission)
            if self._clock.now() - t_start > limit:
                if extended:
                    raise VehicleError(f"mission not finished after {limit:.0f} s")
                # Out of time: give up the SNs still missing data and fly the planned way to the goal
                # (obstacle-aware, unlike a straight-line RTL); only if that overruns too, return to launch.
                extended = True
                self._sensors.give_up_missing(f"mission time limit ({limit:.0f} s)")
                flight.replan.request_now()
                grace = self._config.goal_grace_s
                limit += grace if grace is not None else time_to_goal_s(self._mission, self._view.measured_state())
        self._control.hand_over(Phase.LAND, "at the goal")
        await flight.vehicle.autopilot.land(self._link)
        flight.streamer.enabled = False
        await self._wait_landed()
        self._landed_at_goal = True
        self._control.enter(Phase.DONE, "landed and disarmed")

    def _collect_phase(self, flight: Flight) -> Phase:
        """COLLECT while inside the corridor of an SN that still needs data, else TRANSIT."""
        st = self._view.measured_state()
        plan = flight.replan.last_plan
        if st is None or plan is None:
            return Phase.TRANSIT
        rem = self._sensors.bits_remaining()
        for c in plan.corridors:
            if isinstance(c, Corridor) and rem[c.sensor_index] > 0 and bool(c.contains(st.p[:2])[0]):
                return Phase.COLLECT
        return Phase.TRANSIT

    def _arrived(self) -> bool:
        """Algorithm 5's stop: within ζ of the goal, at rest, and no SN left that could still be served."""
        st = self._view.measured_state()
        if st is None:
            return False
        goal = np.asarray(self._mission.goal)
        at_goal = (float(np.linalg.norm(st.p - goal)) <= GOAL_ZETA_M
                   and float(np.linalg.norm(st.v)) <= GOAL_SPEED_MPS)
        return self._sensors.settle_at_goal(at_goal, self._clock.now())

    # -- ending ---------------------------------------------------------------------------------------------

    def _airborne_in_our_hands(self) -> bool:
        """Flying (more than 1 m up), in our mode, nobody else took over: the companion must end it safely."""
        st = self._view.measured_state()
        flying = st is not None and float(st.p[2]) > 1.0
        return flying and self._control.pilot is None and self._control.phase in FLYING

    async def _return_after_error(self, flight: Flight, reason: str) -> None:
        """RTL after an error in flight (a documented safe state), then wait for the landing (bounded)."""
        with contextlib.suppress(Exception):
            self._control.enter(Phase.RTL, f"{reason}; return to launch")
        self._control.apply(ControlEvent.RELEASE)
        flight.streamer.enabled = False
        try:
            await flight.vehicle.autopilot.rtl(self._link)
            self._events.emit("failsafe", "RTL accepted")
            await self._wait_landed()
            self._control.enter(Phase.DONE, "landed after RTL")
        except (UavdcError, TimeoutError) as exc:
            self._events.emit("failsafe", f"RTL after the error: {exc}")

    async def _wait_landed(self) -> None:
        await sleep_until(self._view.landed, self._clock.wall_s(self._config.landing_timeout_s), poll_s=0.05,
                          what="landing")


def default_mission_limit_s(m: Mission) -> float:
    """Three times a generous mission length: the tour at half speed plus every dwell at r_th."""
    pts = [m.start[:2], *[s.position[:2] for s in m.sensors], m.goal[:2]]
    tour = sum(math.dist(a, b) for a, b in itertools.pairwise(pts))
    dwell = sum(s.data_bits for s in m.sensors) / m.radio.min_rate_bps
    return 3.0 * (tour / (0.5 * m.vehicle.v_max_mps) + dwell) + 120.0


def time_to_goal_s(m: Mission, here: VehicleState | None) -> float:
    """A generous time to fly from ``here`` (the start when unknown) to the goal: half speed over twice
    the distance, plus a minute."""
    pos = here.p if here is not None else np.asarray(m.start, dtype=float)
    dist = float(np.linalg.norm(np.asarray(m.goal) - pos))
    return 2.0 * dist / (0.5 * m.vehicle.v_max_mps) + 60.0
