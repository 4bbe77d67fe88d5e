"""The watchdog: what the companion does when the link or the vehicle stops doing what it should.

* telemetry lost for ``telemetry_timeout_s`` → hold the last commanded point (HOLD); back
  within ``rtl_after_s`` → resume (mid-climb: climb on), else RTL, repeated until confirmed;
* the vehicle leaving OFFBOARD / GUIDED for its **own** offboard-loss fall-back → take it back,
  every time it happens until the mission ends (mid-climb: climb on);
* any other mode change while we are in control → stop commanding (ABORT): never fight the pilot.

Whose mode change it was (:func:`judge_mode_change`). The vehicle's own fall-back lands in the
mode its :class:`~companion.runtime.autopilot.OffboardLossRule` names (PX4 ``COM_OBL_RC_ACT``:
Position by default, Hold with 5, which our SITL does; both are taken while the parameter is
unknown), and comes with one of:

* the timing: a gap in our own setpoint stream of about the autopilot's offboard-loss timeout
  (``COM_OF_LOSS_T``, 1 s; at least :data:`GAP_FRACTION` of it, since the vehicle sees our gap
  plus the link's jitter and its own scheduling), ended at most :data:`RECENT_S` ago or still going on;
  or a hole as long in the vehicle's own telemetry, in its own clock (``time_boot_ms`` of
  LOCAL_POSITION_NED jumping): the link was out, or the vehicle itself stalled (a starved SITL on
  a loaded machine), so it missed our setpoints though we sent them;
* its words: a failsafe STATUSTEXT from the autopilot (PX4: "Failsafe activated",
  ``commander/failsafe/framework.cpp`` ``notifyUser``) in the same window;

both counted only since we last had the vehicle in our mode, so a pilot's switch right after a
re-engage is not excused by the fall-back before it. A mode change with neither, in a healthy
stream, is a pilot or a GCS; we wait :data:`PILOT_CONFIRM_S` first, since the autopilot's text can
trail the HEARTBEAT that shows its new mode. A companion computer is often a loaded little
board: its own stalls must never look like a pilot taking over. ArduPilot GUIDED does not change
mode when our setpoints stop (it holds), so there every mode change is someone else's.

Taking it back: keep streaming and wait up to :data:`AUTO_RETURN_S` for the autopilot to return
by itself (PX4 does, as soon as it hears us again and the user's intention is still OFFBOARD:
the fall-back clears ``WhenConditionClears``); otherwise hold where the vehicle is (mid-climb:
climb on) and ask for OFFBOARD / GUIDED again. There is no limit on fall-backs; only
``max_reengage`` failed attempts in a row (the autopilot keeps refusing) give up, with an RTL,
since an airborne vehicle is never left uncommanded. A fall-back to RTL or Land (PX4
``COM_OBL_RC_ACT`` 3 or 4), or any failsafe of its own that takes it home (its text or a gap
before an RTL or a Land), is the vehicle's way home: we hand it over.

The mode is judged only while the control machine says we are in control
(:attr:`FlightControl.in_control`). Our own stalls of about the timeout are events too.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import enum
from collections.abc import Callable, Coroutine, Mapping
from dataclasses import dataclass
from typing import Any

from companion.runtime.autopilot import OffboardLossRule, VehicleMode, is_failsafe_text, sleep_until
from companion.runtime.clock import VehicleClock
from companion.runtime.config import RuntimeConfig
from companion.runtime.control import FLYING, ControlEvent, FlightControl
from companion.runtime.phases import Phase
from companion.runtime.setpoints import FREEZE_WALL_S, HoldSource, SplineSource
from companion.runtime.vehicle import Flight
from uavdc.errors import LinkError, UavdcError
from uavdc.mission import Mission

__all__ = [
    "AUTO_RETURN_S",
    "GAP_FRACTION",
    "PILOT_CONFIRM_S",
    "RECENT_S",
    "WATCHDOG_PERIOD_S",
    "Failsafes",
    "LossEvidence",
    "ModeJudgement",
    "ModeVerdict",
    "judge_mode_change",
]

WATCHDOG_PERIOD_S = 0.1  # vehicle s between checks
# Vehicle s to wait for PX4 to return to OFFBOARD by itself: a HEARTBEAT period (1 s) after it hears
# us again; also the >= 1 s of setpoints PX4 wants before we ask for OFFBOARD ourselves.
AUTO_RETURN_S = 1.5
BLIND_RTL_RETRY_S = 2.0  # vehicle s between RTL requests while telemetry is lost
GAP_FRACTION = 0.5  # a gap of ours this long, in units of the offboard-loss timeout, explains a fall-back
# Vehicle s back from the judgement in which a gap or a failsafe text counts: the fall-back shows at the
# next HEARTBEAT (PX4: 1 Hz) after the timeout ran out, plus the link's delay.
RECENT_S = 3.0
PILOT_CONFIRM_S = 1.0  # vehicle s an unexplained mode change waits for the autopilot's text before it is a pilot's
TEXTS_KEPT = 32

Spawn = Callable[[Coroutine[Any, Any, None], str], object]
Parameters = Callable[[], Mapping[str, float]]
_RESUMABLE = (Phase.COLLECT, Phase.TRANSIT, Phase.TAKEOFF)


class ModeVerdict(enum.Enum):
    FELL_BACK = "fell back"  # the autopilot's own offboard-loss hold: take the vehicle back
    GOING_HOME = "going home"  # its own fall-back is its configured RTL / Land: hand it over
    UNDECIDED = "undecided"  # not explained yet: wait for the autopilot's text
    PILOT = "pilot"  # someone else: stop commanding


@dataclass(frozen=True, slots=True)
class LossEvidence:
    """What says the autopilot lost our setpoints: our longest recent gap, the longest recent hole in its
    telemetry (vehicle s) and its failsafe text."""

    gap_s: float
    failsafe_text: str | None
    telemetry_hole_s: float = 0.0


@dataclass(frozen=True, slots=True)
class ModeJudgement:
    verdict: ModeVerdict
    why: str


def judge_mode_change(mode: VehicleMode, rule: OffboardLossRule, evidence: LossEvidence, *,
                      unexplained_for_s: float) -> ModeJudgement:
    """Whose change to ``mode`` (not ours) it was; ``unexplained_for_s``: how long it has been seen."""
    reasons = []
    if evidence.gap_s >= GAP_FRACTION * rule.timeout_s:
        reasons.append(f"our setpoints stopped for {evidence.gap_s:.1f} s")
    if evidence.telemetry_hole_s >= GAP_FRACTION * rule.timeout_s:
        reasons.append(f"its telemetry skipped {evidence.telemetry_hole_s:.1f} s")
    if evidence.failsafe_text is not None:
        reasons.append(f"the autopilot said {evidence.failsafe_text.strip()!r}")
    if mode.name in rule.fallback_modes and reasons:
        verdict = ModeVerdict.FELL_BACK if rule.reengage else ModeVerdict.GOING_HOME
        return ModeJudgement(verdict, " and ".join(reasons))
    if mode.name in rule.home_modes and reasons:
        # Its own failsafe (this or another: a low battery, a lost RC) takes it home: leave it to that.
        return ModeJudgement(ModeVerdict.GOING_HOME, " and ".join(reasons))
    if mode.name not in rule.fallback_modes:
        return ModeJudgement(ModeVerdict.PILOT, f"{mode.name} is not the autopilot's offboard-loss fall-back "
                                                f"({rule.source})")
    if unexplained_for_s < PILOT_CONFIRM_S:
        return ModeJudgement(ModeVerdict.UNDECIDED, "no failsafe text and no gap of ours yet")
    return ModeJudgement(ModeVerdict.PILOT, "our setpoint stream was healthy and the autopilot announced no failsafe")


class Failsafes:
    """Runs :meth:`run` as the ``watchdog`` task; its re-engages and blind RTLs go to ``spawn``.

    ``parameters``: the autopilot's parameters as far as they are known (its offboard-loss rule
    follows them; read at every judgement, so values read later apply from then on).
    """

    def __init__(self, mission: Mission, config: RuntimeConfig, *, clock: VehicleClock, control: FlightControl,
                 flight: Flight, spawn: Spawn, parameters: Parameters | None = None) -> None:
        self._mission = mission
        self._config = config
        self._clock = clock
        self._control = control
        self._events = control.events
        self._flight = flight
        self._spawn = spawn
        self._parameters: Parameters = parameters if parameters is not None else dict
        self._lost_since: float | None = None
        self._resume_phase: Phase | None = None
        self._ours_since: float | None = None  # the vehicle in our mode, in our control, since (vehicle s)
        self._unexplained_since: float | None = None  # a mode change not judged yet, seen since
        self._unexplained_mode = ""
        self._texts: collections.deque[tuple[float, str]] = collections.deque(maxlen=TEXTS_KEPT)
        self._holes: collections.deque[tuple[float, float]] = collections.deque(maxlen=TEXTS_KEPT)  # (t, length)
        self._boot_s: float | None = None  # the vehicle's clock in its latest LOCAL_POSITION_NED, last tick
        self._stalls_seen_t = -float("inf")
        self._pending: str | None = None  # the fall-back mode we are taking the vehicle back from
        self.fallbacks = 0  # the vehicle's own fall-backs this flight
        self._failed_in_row = 0  # re-engage attempts in a row that the autopilot refused

    @property
    def rule(self) -> OffboardLossRule:
        return self._flight.vehicle.autopilot.offboard_loss_rule(self._parameters())

    async def run(self) -> None:
        async with asyncio.TaskGroup() as tg:
            tg.create_task(self._follow_statustext(), name="watchdog-statustext")
            await self._watch()

    async def _watch(self) -> None:
        view = self._flight.vehicle.view
        loop = asyncio.get_running_loop()
        while True:
            period_wall_s = self._clock.wall_s(WATCHDOG_PERIOD_S)
            due = loop.time() + period_wall_s
            await asyncio.sleep(period_wall_s)
            self._note_stalls()
            self._note_telemetry_hole()
            if loop.time() - due > FREEZE_WALL_S:
                # Back from a freeze of this process: what the vehicle sent meanwhile is still unread in the
                # socket, so the telemetry's age says nothing yet. Judged at the next tick, once read.
                continue
            age = view.telemetry_age_s()
            if self._control.phase in (Phase.DONE, Phase.ABORT):
                continue
            if age > self._config.telemetry_timeout_s:
                self._telemetry_lost(age)
                continue
            if self._lost_since is not None:
                self._telemetry_back()
            self._judge_mode()

    async def _follow_statustext(self) -> None:
        """Keep the autopilot's failsafe announcements (with our receive time) for :meth:`_judge_mode`."""
        vehicle = self._flight.vehicle
        system, component = vehicle.autopilot.target
        while True:
            try:
                async for msg in vehicle.link.messages("STATUSTEXT", system=system, component=component or None):
                    text = str(msg.text)
                    if is_failsafe_text(text):
                        self._texts.append((self._clock.now(), text))
            except LinkError:  # silence (LinkLost), or the link closing under us at the end of the flight
                await asyncio.sleep(self._clock.wall_s(0.5))

    def _note_stalls(self) -> None:
        """Our own stalls of about the offboard-loss timeout are events (a loaded board says so)."""
        streamer = self._flight.streamer
        timeout = self.rule.timeout_s
        # Each gap once, by its end: not by the clock's time now, which steps back after a pause of the vehicle's
        # clock (companion.runtime.clock), when the gaps just seen would be seen again.
        gaps = [g for g in streamer.gaps_since(self._stalls_seen_t) if g.end_t_s > self._stalls_seen_t]
        for gap in gaps:
            if gap.length_s >= GAP_FRACTION * timeout:
                self._events.emit("setpoints", f"our setpoint stream stalled for {gap.length_s:.2f} s (the "
                                               f"autopilot gives up after {timeout:g} s)")
        self._stalls_seen_t = max([self._stalls_seen_t, *(g.end_t_s for g in gaps)])

    def _note_telemetry_hole(self) -> None:
        """A jump of the vehicle's clock between two ticks' latest positions is a hole in what it told us."""
        lp = self._flight.vehicle.view.latest("LOCAL_POSITION_NED")
        if lp is None:
            return
        boot_s = int(lp.time_boot_ms) / 1000.0
        if self._boot_s is not None and boot_s - self._boot_s > GAP_FRACTION * self.rule.timeout_s:
            self._holes.append((self._clock.now(), boot_s - self._boot_s))
        self._boot_s = boot_s

    # -- telemetry ------------------------------------------------------------------------------------------

    def _telemetry_lost(self, age: float) -> None:
        streamer = self._flight.streamer
        phase = self._control.phase
        if self._lost_since is None:
            self._lost_since = self._clock.now() - age
            self._resume_phase = phase if phase in _RESUMABLE else None
            c = streamer.commanded
            if c is not None and streamer.enabled:
                streamer.set_source(HoldSource(c.p, near_ground_ok=phase == Phase.TAKEOFF))
            if phase in _RESUMABLE:
                self._control.enter(Phase.HOLD, f"telemetry lost for {age:.1f} s; holding position")
        lost_for = self._clock.now() - self._lost_since
        if lost_for > self._config.rtl_after_s and self._control.phase == Phase.HOLD:
            self._control.hand_over(Phase.RTL, f"telemetry lost for {lost_for:.0f} s; return to launch")
            streamer.enabled = False
            self._spawn(self._blind_rtl(), "blind-rtl")

    def _telemetry_back(self) -> None:
        self._events.emit("link", "telemetry back")
        self._lost_since = None
        if self._control.phase != Phase.HOLD or self._resume_phase is None:
            return
        if self._resume_phase is Phase.TAKEOFF:
            st = self._flight.vehicle.view.measured_state()
            if st is not None and self._flight.streamer.enabled:
                # The take-off is still waiting for its height: climb on from here.
                self._flight.streamer.set_source(SplineSource(self._flight.takeoff_climb(st), near_ground_ok=True))
            self._control.enter(Phase.TAKEOFF, "resuming the climb after telemetry loss")
        else:
            self._control.enter(self._resume_phase, "resuming after telemetry loss")
            self._flight.replan.request_now()

    # -- the mode -------------------------------------------------------------------------------------------

    def _judge_mode(self) -> None:
        mode = self._flight.vehicle.mode()
        if mode is None or not self._control.in_control:
            return
        now = self._clock.now()
        if mode.ours:
            if self._ours_since is None:
                self._ours_since = now
            if self._unexplained_since is not None:
                self._events.emit("failsafe", f"vehicle was in {self._unexplained_mode} for "
                                              f"{now - self._unexplained_since:.1f} s and came back to our mode "
                                              "by itself")
            self._unexplained_since = None
            self._pending = None
            self._failed_in_row = 0
            return
        if self._control.phase not in FLYING:
            return
        if self._pending is not None:
            self._retry(mode)
            return
        if self._unexplained_since is None:
            self._unexplained_since, self._unexplained_mode = now, mode.name
        since = max(now - RECENT_S, self._ours_since if self._ours_since is not None else now - RECENT_S)
        rule = self.rule
        evidence = LossEvidence(gap_s=self._flight.streamer.longest_gap_s(since, now),
                                failsafe_text=next((t for at, t in reversed(self._texts) if at >= since), None),
                                telemetry_hole_s=max((n for at, n in self._holes if at >= since), default=0.0))
        judgement = judge_mode_change(mode, rule, evidence, unexplained_for_s=now - self._unexplained_since)
        if judgement.verdict is ModeVerdict.UNDECIDED:
            return
        self._unexplained_since = None
        self._ours_since = None
        if judgement.verdict is ModeVerdict.FELL_BACK:
            self.fallbacks += 1
            self._pending = mode.name
            self._events.emit("failsafe", f"vehicle fell back to {mode.name} ({judgement.why}): its own "
                                          f"offboard-loss fall-back #{self.fallbacks}; re-engaging")
            self._control.apply(ControlEvent.FELL_BACK)
            self._spawn(self._reengage(mode.name), f"reengage-{self.fallbacks}")
        elif judgement.verdict is ModeVerdict.GOING_HOME:
            phase = Phase.LAND if "LAND" in mode.name else Phase.RTL
            self._flight.streamer.enabled = False
            self._control.hand_over(phase, f"vehicle went to {mode.name} on its own ({judgement.why}); leaving "
                                           "it to the autopilot")
        else:
            self._stop_commanding(mode, judgement.why)

    def _retry(self, mode: VehicleMode) -> None:
        """In control again after a failed re-engage: try once more, unless someone switched meanwhile."""
        if mode.name != self._pending:
            self._stop_commanding(mode, f"it left the fall-back {self._pending} while we were taking it back")
            return
        if self._failed_in_row >= self._config.max_reengage:
            self._pending = None
            self._flight.streamer.enabled = False
            self._control.hand_over(Phase.RTL, f"the autopilot refused OFFBOARD/GUIDED {self._failed_in_row} times "
                                               "in a row; return to launch")
            self._spawn(self._blind_rtl(), "rtl-after-reengage")
            return
        self._events.emit("failsafe", f"still in {mode.name}: re-engaging again")
        self._control.apply(ControlEvent.FELL_BACK)
        self._spawn(self._reengage(mode.name), f"reengage-{self.fallbacks}-retry-{self._failed_in_row}")

    def _stop_commanding(self, mode: VehicleMode, why: str) -> None:
        self._pending = None
        self._flight.streamer.enabled = False
        self._control.taken_over(mode.name, f"vehicle switched to {mode.name} by someone else ({why}); "
                                            "stopped commanding")

    async def _reengage(self, fallback_mode: str) -> None:
        streamer = self._flight.streamer
        vehicle = self._flight.vehicle
        st = vehicle.view.measured_state()
        streamer.enabled = True
        if streamer.source is None and st is not None:
            streamer.set_source(HoldSource((float(st.p[0]), float(st.p[1]), float(st.p[2])),
                                           near_ground_ok=self._control.phase == Phase.TAKEOFF))
        # PX4 goes back to OFFBOARD by itself once it hears us again: give it the chance, on the setpoints
        # it would then follow (our plan), before commanding anything.
        with contextlib.suppress(UavdcError):
            await sleep_until(lambda: (m := vehicle.mode()) is not None and (m.ours or m.name != fallback_mode),
                              self._clock.wall_s(AUTO_RETURN_S), poll_s=0.02, what="the autopilot's own return")
        mode = vehicle.mode()
        if mode is not None and mode.ours:
            if self._control.apply(ControlEvent.RESUMED):
                self._back_in_control(f"the autopilot left {fallback_mode} for our mode by itself")
            return
        if mode is not None and mode.name != fallback_mode:
            self._stop_commanding(mode, f"it left the fall-back {fallback_mode} while we waited")
            return
        st = vehicle.view.measured_state()
        if st is not None:
            if self._control.phase == Phase.TAKEOFF:
                # Lost mid-climb: climb on from here (a plain hold below h_min is refused by the guard,
                # and the take-off would wait for a height it is never sent to).
                streamer.set_source(SplineSource(self._flight.takeoff_climb(st), near_ground_ok=True))
            else:
                streamer.set_source(HoldSource((float(st.p[0]), float(st.p[1]), float(st.p[2]))))
        try:
            await vehicle.engage(self._control)
        except UavdcError as exc:
            # A failed attempt leaves the machine in control: the watchdog sees the fall-back again and retries.
            self._failed_in_row += 1
            self._events.emit("failsafe", f"could not re-engage ({self._failed_in_row} in a row): {exc}")
            return
        self._back_in_control("re-engaged")

    def _back_in_control(self, how: str) -> None:
        # From now on a fall-back needs evidence of its own: a pilot's switch right after this is a pilot's.
        self._ours_since = self._clock.now()
        self._pending = None
        self._failed_in_row = 0
        self._events.emit("failsafe", f"back in control ({how})")
        self._flight.replan.request_now()

    async def _blind_rtl(self) -> None:
        vehicle = self._flight.vehicle
        while self._control.phase == Phase.RTL:
            try:
                await vehicle.autopilot.rtl(vehicle.link)
                self._events.emit("failsafe", "RTL accepted")
                return
            except UavdcError as exc:
                self._events.emit("failsafe", f"RTL not confirmed ({exc}); retrying")
            await asyncio.sleep(self._clock.wall_s(BLIND_RTL_RETRY_S))
