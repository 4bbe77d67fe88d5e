"""The watchdog on its own, against a scripted vehicle: telemetry loss, the autopilot's fall-back, a pilot."""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

from companion.planning.types import VehicleState
from companion.runtime.autopilot import ArduPilotCopter, Autopilot, Px4, VehicleMode, sleep_until
from companion.runtime.clock import VehicleClock
from companion.runtime.config import RuntimeConfig
from companion.runtime.control import Authority, ControlEvent, FlightControl
from companion.runtime.failsafes import (
    GAP_FRACTION,
    PILOT_CONFIRM_S,
    Failsafes,
    LossEvidence,
    ModeVerdict,
    judge_mode_change,
)
from companion.runtime.phases import EventLog, Phase
from companion.runtime.setpoints import Commanded, HoldSource, StreamGap
from uavdc.errors import VehicleError
from uavdc.mission import load_mission

MISSION = load_mission(Path(__file__).resolve().parents[2] / "missions" / "paper-no-jamming.json")
OURS = VehicleMode("OFFBOARD", ours=True, armed=True)
HOLD = VehicleMode("AUTO.LOITER", ours=False, armed=True)  # our SITL's fall-back (COM_OBL_RC_ACT = 5)
POSCTL = VehicleMode("POSCTL", ours=False, armed=True)  # PX4's default fall-back, and a pilot's favourite
RTL = VehicleMode("AUTO.RTL", ours=False, armed=True)
PX4_RULE = Px4((1, 1)).offboard_loss_rule({})
PLAN = HoldSource((100.0, 5.0, 30.0))  # stands for the trajectory being flown


class _Streamer:
    """The streamer as the watchdog sees it: its source, and the gaps of its own it reports."""

    def __init__(self) -> None:
        self.enabled = True
        self.source: Any = PLAN
        self.commanded = Commanded(0.0, (100.0, 5.0, 30.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0)
        self.gap_s = 0.0  # our longest recent gap, as the streamer would measure it
        self.gaps: list[StreamGap] = []

    def set_source(self, source: Any) -> None:
        self.source = source

    def longest_gap_s(self, since_t_s: float, now_t_s: float) -> float:
        return self.gap_s

    def gaps_since(self, t_s: float) -> list[StreamGap]:
        return [g for g in self.gaps if g.end_t_s >= t_s]


class _Link:
    """STATUSTEXT from the autopilot on demand; every command acknowledged."""

    def __init__(self) -> None:
        self.texts: asyncio.Queue[Any] = asyncio.Queue()
        self.commands: list[int] = []

    def say(self, text: str) -> None:
        self.texts.put_nowait(SimpleNamespace(text=text, severity=2))

    def messages(self, *types: str, system: int | None = None, component: int | None = None) -> AsyncIterator[Any]:
        async def stream() -> AsyncIterator[Any]:
            while True:
                yield await self.texts.get()
        return stream()

    async def command_long(self, target: tuple[int, int], command: int, params: Any = (), *,
                           timeout_s: float = 1.0, retries: int = 3) -> Any:
        self.commands.append(command)
        return SimpleNamespace(result=0)

    def latest(self, msg_type: str, **kw: Any) -> Any:
        return None


class _Vehicle:
    """A scripted vehicle: its mode is what the test sets; OFFBOARD is granted unless ``refuse``."""

    def __init__(self, autopilot: Autopilot, view: Any, link: _Link) -> None:
        self.autopilot = autopilot
        self.view = view
        self.link = link
        self.now = OURS
        self.refuse = False
        self.engages = 0

    def mode(self) -> VehicleMode:
        return self.now

    async def engage(self, control: FlightControl) -> None:
        if not control.apply(ControlEvent.ENGAGE):
            raise VehicleError(f"not engaging: the vehicle is {control.authority}")
        self.engages += 1
        if self.refuse:
            control.apply(ControlEvent.ENGAGE_FAILED)
            raise VehicleError("switch to OFFBOARD: TEMPORARILY_REJECTED")
        self.now = OURS
        control.apply(ControlEvent.ENGAGED)


class _Harness:
    def __init__(self, *, autopilot: Autopilot | None = None, max_reengage: int = 5,
                 parameters: dict[str, float] | None = None, time_scale: float = 10.0) -> None:
        self.clock = VehicleClock(time_scale=time_scale)  # at 10 the watchdog's 0.1 s period is 10 ms of wall time
        self.control = FlightControl(EventLog(self.clock.now))
        for p in (Phase.PREFLIGHT, Phase.TAKEOFF, Phase.TRANSIT):
            self.control.enter(p)
        self.control.authority = Authority.IN_CONTROL
        self.age_s = 0.0
        self.replans = 0
        self.spawned: list[str] = []
        self.tasks: list[asyncio.Task[Any]] = []
        st = VehicleState(t_s=0.0, p=np.array([100.0, 5.0, 30.0]), v=np.zeros(3), a=np.zeros(3))
        self.position: Any = None  # the latest LOCAL_POSITION_NED (time_boot_ms is what the watchdog reads)
        view = SimpleNamespace(telemetry_age_s=lambda: self.age_s, measured_state=lambda: st,
                               latest=lambda name: self.position if name == "LOCAL_POSITION_NED" else None)
        self.link = _Link()
        self.vehicle = _Vehicle(autopilot or Px4((1, 1)), view, self.link)
        self.streamer = _Streamer()
        flight = SimpleNamespace(vehicle=self.vehicle, streamer=self.streamer,
                                 replan=SimpleNamespace(request_now=self._replan))
        config = RuntimeConfig(connect=("mem",), telemetry_timeout_s=1.5, rtl_after_s=10.0,
                               max_reengage=max_reengage)
        self.failsafes = Failsafes(MISSION, config, clock=self.clock, control=self.control, flight=flight,
                                   spawn=self._spawn, parameters=(lambda: parameters or {}))  # type: ignore[arg-type]
        self.watchdog: asyncio.Task[None] | None = None

    def _replan(self) -> None:
        self.replans += 1

    def _spawn(self, coro: Any, name: str) -> None:
        self.spawned.append(name)
        self.tasks.append(asyncio.create_task(coro, name=name))

    def texts(self, kind: str | None = None) -> list[str]:
        return [e.text for e in self.control.events.history if kind is None or e.kind == kind]

    async def __aenter__(self) -> _Harness:
        self.watchdog = asyncio.create_task(self.failsafes.run())
        return self

    async def __aexit__(self, *exc: object) -> None:
        for t in [*self.tasks, *([self.watchdog] if self.watchdog else [])]:
            t.cancel()
        await asyncio.gather(*self.tasks, *([self.watchdog] if self.watchdog else []), return_exceptions=True)

    async def until(self, what: Any, timeout_s: float = 5.0) -> None:
        await sleep_until(what, timeout_s, poll_s=0.002)

    async def settle(self) -> None:
        """Let the watchdog see the vehicle in our mode again (a few of its periods)."""
        await self.until(lambda: self.control.in_control and not self.tasks_running())
        await asyncio.sleep(self.clock.wall_s(0.5))

    def tasks_running(self) -> bool:
        return any(not t.done() for t in self.tasks)

    async def fall_back(self, mode: VehicleMode = HOLD, *, text: str | None = "Failsafe activated\t") -> None:
        """The autopilot's own fall-back: its text first (PX4 sends it at once), then its new mode."""
        if text is not None:
            self.link.say(text)
            await asyncio.sleep(0.005)
        self.vehicle.now = mode


# ---------------------------------------------------------------------------------------------- telemetry


async def test_lost_telemetry_holds_the_last_commanded_point_and_resumes_when_it_is_back() -> None:
    async with _Harness() as h:
        h.age_s = 2.0
        await h.until(lambda: h.control.phase is Phase.HOLD)
        assert isinstance(h.streamer.source, HoldSource) and h.streamer.source.at(0.0)[0] == (100.0, 5.0, 30.0)
        h.age_s = 0.1
        await h.until(lambda: h.control.phase is Phase.TRANSIT)
    assert h.replans == 1 and h.control.in_control
    assert h.texts()[-2:] == ["telemetry back", "HOLD -> TRANSIT: resuming after telemetry loss"]


async def test_telemetry_lost_for_long_returns_to_launch_blind() -> None:
    async with _Harness() as h:
        h.age_s = 12.0  # lost since 12 vehicle s: beyond rtl_after_s at once
        await h.until(lambda: h.control.phase is Phase.RTL)
        await h.until(lambda: "RTL accepted" in h.texts())
    assert h.spawned == ["blind-rtl"] and not h.streamer.enabled and h.control.authority is Authority.RELEASED


# ---------------------------------------------------------------------------------------------- whose mode change


def test_a_fall_back_needs_its_mode_and_either_our_gap_or_the_autopilots_text() -> None:
    quiet = LossEvidence(gap_s=0.05, failsafe_text=None, telemetry_hole_s=0.2)
    gap = LossEvidence(gap_s=GAP_FRACTION * PX4_RULE.timeout_s + 0.01, failsafe_text=None)
    hole = LossEvidence(gap_s=0.05, failsafe_text=None, telemetry_hole_s=GAP_FRACTION * PX4_RULE.timeout_s + 0.01)
    said = LossEvidence(gap_s=0.05, failsafe_text="Failsafe activated\t")
    for mode in (POSCTL, HOLD):  # COM_OBL_RC_ACT unknown: Position (PX4's default) and Hold both count
        assert judge_mode_change(mode, PX4_RULE, gap, unexplained_for_s=0.0).verdict is ModeVerdict.FELL_BACK
        assert judge_mode_change(mode, PX4_RULE, hole, unexplained_for_s=0.0).verdict is ModeVerdict.FELL_BACK
        assert judge_mode_change(mode, PX4_RULE, said, unexplained_for_s=0.0).verdict is ModeVerdict.FELL_BACK
        assert judge_mode_change(mode, PX4_RULE, quiet, unexplained_for_s=0.0).verdict is ModeVerdict.UNDECIDED
        assert judge_mode_change(mode, PX4_RULE, quiet, unexplained_for_s=PILOT_CONFIRM_S).verdict is ModeVerdict.PILOT
    acro = VehicleMode("ACRO", ours=False, armed=True)
    assert judge_mode_change(acro, PX4_RULE, said, unexplained_for_s=0.0).verdict is ModeVerdict.PILOT
    # Its own failsafe (a battery's, or no RC on PX4 main) taking it home is left to it; a plain RTL is a pilot's.
    assert judge_mode_change(RTL, PX4_RULE, said, unexplained_for_s=0.0).verdict is ModeVerdict.GOING_HOME
    assert judge_mode_change(RTL, PX4_RULE, quiet, unexplained_for_s=0.0).verdict is ModeVerdict.PILOT


def test_the_rule_follows_the_autopilots_parameters_once_known() -> None:
    px4 = Px4((1, 1))
    hold_only = px4.offboard_loss_rule({"COM_OBL_RC_ACT": 5.0, "COM_OF_LOSS_T": 2.0})
    assert hold_only.fallback_modes == {"AUTO.LOITER"} and hold_only.reengage and hold_only.timeout_s == 2.0
    said = LossEvidence(gap_s=0.0, failsafe_text="Failsafe activated")
    assert judge_mode_change(POSCTL, hold_only, said, unexplained_for_s=0.0).verdict is ModeVerdict.PILOT
    # A gap of ours counts against the timeout the vehicle has: 1.2 s is not half of 3 s.
    slow = px4.offboard_loss_rule({"COM_OF_LOSS_T": 3.0})
    assert judge_mode_change(POSCTL, slow, LossEvidence(1.2, None), unexplained_for_s=5.0).verdict is ModeVerdict.PILOT
    rtl = px4.offboard_loss_rule({"COM_OBL_RC_ACT": 3.0})
    assert judge_mode_change(RTL, rtl, said, unexplained_for_s=0.0).verdict is ModeVerdict.GOING_HOME
    # ArduPilot GUIDED holds on setpoint loss without changing mode: any change is someone else's.
    ap = ArduPilotCopter((1, 1)).offboard_loss_rule({})
    loiter = VehicleMode("LOITER", ours=False, armed=True)
    assert ap.fallback_modes == frozenset() and ap.timeout_s == 3.0
    assert judge_mode_change(loiter, ap, LossEvidence(5.0, "x"), unexplained_for_s=0.0).verdict is ModeVerdict.PILOT


async def test_the_autopilots_fall_back_announced_by_its_text_is_re_engaged() -> None:
    async with _Harness() as h:
        await h.fall_back(HOLD)
        await h.until(lambda: h.vehicle.engages == 1 and h.control.in_control)
    assert h.control.phase is Phase.TRANSIT and h.failsafes.fallbacks == 1 and h.replans == 1
    assert any("fell back to AUTO.LOITER" in t and "Failsafe activated" in t for t in h.texts("failsafe"))
    assert "back in control (re-engaged)" in h.texts("failsafe")
    assert isinstance(h.streamer.source, HoldSource)  # held where it was, then replanned


async def test_a_fall_back_right_after_our_own_stall_is_ours_without_any_text() -> None:
    """The observed failure: a loaded board stalled the stream; PX4 fell back to Position mode. Not a pilot."""
    async with _Harness() as h:
        h.streamer.gap_s = 1.3
        await h.fall_back(POSCTL, text=None)
        await h.until(lambda: h.vehicle.engages == 1 and h.control.in_control)
    assert h.control.pilot is None and any("our setpoints stopped for 1.3 s" in t for t in h.texts("failsafe"))


async def test_a_fall_back_after_a_hole_in_the_vehicles_own_telemetry_is_its_own() -> None:
    """Seen on a loaded machine: the SITL stalled 1.5 s of its own time, missed our setpoints that we sent on
    time, and fell back; its text was lost in the burst that followed. Its clock jumped: not a pilot."""
    async with _Harness(time_scale=2.0) as h:  # slow enough not to race the wall clock
        h.position = SimpleNamespace(time_boot_ms=40_000)
        await asyncio.sleep(h.clock.wall_s(0.5))
        h.position = SimpleNamespace(time_boot_ms=41_500)
        await h.fall_back(HOLD, text=None)
        await h.until(lambda: h.vehicle.engages == 1 and h.control.in_control)
    assert h.control.pilot is None and any("its telemetry skipped 1.5 s" in t for t in h.texts("failsafe"))


async def test_every_fall_back_is_re_engaged_the_third_and_the_tenth_too() -> None:
    async with _Harness(max_reengage=1) as h:
        for n in range(1, 11):
            await h.fall_back(HOLD if n % 2 else POSCTL)
            await h.until(lambda n=n: h.vehicle.engages == n and h.control.in_control)
            await h.settle()
            assert h.control.phase is Phase.TRANSIT and h.failsafes.fallbacks == n, h.texts()[-4:]
    assert h.control.pilot is None and h.texts("failsafe").count("back in control (re-engaged)") == 10
    assert any("fall-back #3" in t for t in h.texts()) and any("fall-back #10" in t for t in h.texts())


async def test_px4_back_in_offboard_by_itself_is_not_commanded_and_keeps_the_plan() -> None:
    """PX4 returns to OFFBOARD once it hears us again (the fall-back clears when its condition does)."""
    async with _Harness(time_scale=2.0) as h:  # slow enough not to race the wall clock
        await h.fall_back(POSCTL)
        await h.until(lambda: h.control.authority is Authority.FELL_BACK)
        h.vehicle.now = OURS  # our stream resumed: PX4 went back by itself
        await h.until(lambda: h.control.in_control)
    assert h.vehicle.engages == 0 and h.streamer.source is PLAN and h.replans == 1
    assert any("by itself" in t for t in h.texts("failsafe"))


async def test_a_blip_out_of_our_mode_that_ends_by_itself_is_only_reported() -> None:
    """PX4 back in OFFBOARD before anything explained the change (its text lost, say): nothing to do."""
    async with _Harness(time_scale=2.0) as h:  # slower: the blip must end well within the wait (0.5 s of wall)
        h.vehicle.now = POSCTL
        await asyncio.sleep(h.clock.wall_s(0.2))  # < PILOT_CONFIRM_S
        h.vehicle.now = OURS
        await h.until(lambda: any("came back to our mode by itself" in t for t in h.texts("failsafe")))
        await asyncio.sleep(h.clock.wall_s(PILOT_CONFIRM_S))
    assert h.control.in_control and h.control.phase is Phase.TRANSIT and h.vehicle.engages == 0


async def test_a_pilot_switching_modes_stops_the_companion_commanding() -> None:
    async with _Harness() as h:
        h.vehicle.now = POSCTL
        t_switch = h.clock.now()
        await h.until(lambda: h.control.phase is Phase.ABORT)
    assert h.control.authority is Authority.PILOT and h.control.pilot == "POSCTL" and not h.streamer.enabled
    assert h.vehicle.engages == 0 and not h.spawned
    # It waited for a failsafe text that might trail the HEARTBEAT before calling it a pilot's.
    abort = next(e for e in h.control.events.history if "-> ABORT" in e.text)
    assert abort.t_s - t_switch >= PILOT_CONFIRM_S and "someone else" in abort.text


async def test_a_pilot_right_after_a_re_engage_is_a_pilot_whatever_came_before() -> None:
    async with _Harness() as h:
        await h.fall_back(HOLD)
        await h.until(lambda: h.vehicle.engages == 1 and h.control.in_control)
        h.vehicle.now = POSCTL  # no new text, the stream healthy: the old "Failsafe activated" does not count
        await h.until(lambda: h.control.phase is Phase.ABORT)
    assert h.control.pilot == "POSCTL" and h.vehicle.engages == 1 and h.failsafes.fallbacks == 1


async def test_a_pilot_switch_while_we_wait_to_take_the_vehicle_back_is_not_fought() -> None:
    async with _Harness(time_scale=2.0) as h:  # slow enough not to race the wall clock
        await h.fall_back(HOLD)
        await h.until(lambda: h.control.authority is Authority.FELL_BACK)
        h.vehicle.now = RTL
        await h.until(lambda: h.control.phase is Phase.ABORT)
    assert h.control.authority is Authority.PILOT and h.vehicle.engages == 0 and not h.streamer.enabled


async def test_a_failsafe_taking_the_vehicle_home_is_left_to_the_autopilot() -> None:
    async with _Harness() as h:
        await h.fall_back(RTL, text="Failsafe activated: low battery")
        await h.until(lambda: h.control.phase is Phase.RTL)
    assert h.control.authority is Authority.RELEASED and h.control.pilot is None and h.vehicle.engages == 0


async def test_a_configured_hold_only_fall_back_makes_position_mode_a_pilots() -> None:
    async with _Harness(parameters={"COM_OBL_RC_ACT": 5.0}) as h:
        await h.fall_back(POSCTL)
        await h.until(lambda: h.control.phase is Phase.ABORT)
    assert h.control.pilot == "POSCTL"


async def test_on_ardupilot_every_mode_change_is_someone_elses() -> None:
    async with _Harness(autopilot=ArduPilotCopter((1, 1))) as h:
        await h.fall_back(VehicleMode("LOITER", ours=False, armed=True))
        await h.until(lambda: h.control.phase is Phase.ABORT)
    assert h.control.pilot == "LOITER" and h.vehicle.engages == 0


async def test_an_autopilot_that_keeps_refusing_offboard_gets_an_rtl_after_max_reengage_tries() -> None:
    async with _Harness(max_reengage=2) as h:
        h.vehicle.refuse = True
        await h.fall_back(HOLD)
        await h.until(lambda: h.control.phase is Phase.RTL, timeout_s=10.0)
        await h.until(lambda: "RTL accepted" in h.texts())
    assert h.vehicle.engages == 2 and h.control.authority is Authority.RELEASED and h.control.pilot is None
    assert sum("could not re-engage" in t for t in h.texts()) == 2


async def test_our_own_stalls_of_about_the_timeout_are_events() -> None:
    async with _Harness() as h:
        h.streamer.gaps = [StreamGap(end_t_s=h.clock.now() + 0.05, length_s=0.3),
                           StreamGap(end_t_s=h.clock.now() + 0.05, length_s=0.8)]
        await h.until(lambda: h.texts("setpoints"))
        await asyncio.sleep(h.clock.wall_s(0.5))
    assert h.texts("setpoints") == ["our setpoint stream stalled for 0.80 s (the autopilot gives up after 1 s)"]


async def test_a_mode_is_not_judged_while_the_vehicle_is_handed_over() -> None:
    async with _Harness() as h:
        h.control.hand_over(Phase.LAND, "at the goal")
        h.vehicle.now = POSCTL
        await asyncio.sleep(h.clock.wall_s(3.0))
    assert h.control.phase is Phase.LAND and h.control.pilot is None


async def test_a_stall_is_one_event_even_when_the_clock_steps_back_behind_its_end() -> None:
    # A gap stamped by a clock that then stepped back (a pause of the vehicle's clock judged after a freeze) ends
    # in what is now the future: it was reported at every watchdog tick until the clock had passed it again.
    async with _Harness() as h:
        h.streamer.gaps = [StreamGap(end_t_s=h.clock.now() + 2.0, length_s=1.5)]
        await h.until(lambda: h.texts("setpoints"))
        await asyncio.sleep(h.clock.wall_s(0.5))
    assert h.texts("setpoints") == ["our setpoint stream stalled for 1.50 s (the autopilot gives up after 1 s)"]
