"""The sensor service on its own: SENSOR_LINK bits, the goal wait, the time limit and the outcome rows."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from companion.planning.types import Unservable
from companion.runtime.phases import EventLog
from companion.runtime.sensors import UNSERVABLE_WAIT_S, SensorService
from uavdc.mission import load_mission

MISSION = load_mission(Path(__file__).resolve().parents[2] / "missions" / "multi-sensor.json")


def _service() -> tuple[SensorService, EventLog]:
    events = EventLog(lambda: 0.0)
    return SensorService(MISSION, events), events


@pytest.mark.parametrize(("sensor_id", "bits"), [(-1, 10.0), (4, 10.0), (255, 10.0), (0, math.nan), (0, -1.0),
                                                 (0, math.inf)])
def test_absurd_reports_are_ignored(sensor_id: int, bits: float) -> None:
    s, _ = _service()
    s.receive(sensor_id, bits)
    assert s.bits_received.tolist() == [0.0] * 4


def test_bits_never_go_backwards_and_are_capped_at_the_wire_range() -> None:
    s, _ = _service()
    s.receive(1, 5000.0)
    s.receive(1, 4000.0)
    assert s.bits_received[1] == 5000.0
    s.receive(2, 1e12)
    assert s.bits_received[2] == 2.0**32
    assert s.bits_remaining()[1] == MISSION.sensors[1].data_bits - 5000.0 and s.bits_remaining()[2] == 0.0


def test_skipped_sensors_are_not_asked_for() -> None:
    s, events = _service()
    assert s.note_corridors([Unservable(3, "sn4", "jammer on it")])
    assert not s.note_corridors([Unservable(3, "sn4", "jammer on it")])  # no change, no second event
    assert s.planner_bits()[3] == 0.0 and s.bits_remaining()[3] == MISSION.sensors[3].data_bits
    assert [e.text for e in events.history] == ["sn4 unservable: jammer on it; skipping it for now"]


def test_at_the_goal_unservable_sensors_are_waited_for_then_given_up() -> None:
    s, events = _service()
    for i in (0, 1, 2):
        s.receive(i, 1e9)
    s.note_corridors([Unservable(3, "sn4", "jammer on it")])
    assert not s.settle_at_goal(False, 0.0)
    assert not s.settle_at_goal(True, 10.0)
    assert not s.settle_at_goal(True, 10.0 + UNSERVABLE_WAIT_S - 1.0)
    assert s.settle_at_goal(True, 10.0 + UNSERVABLE_WAIT_S)
    texts = [e.text for e in events.history]
    assert f"at the goal; waiting up to {UNSERVABLE_WAIT_S:.0f} s for sn4" in texts
    assert texts[-1] == "giving up on sn4: still unservable"


def test_a_sensor_that_can_still_be_served_is_not_waited_for_at_the_goal() -> None:
    s, _ = _service()
    assert not s.settle_at_goal(True, 0.0)  # every SN still missing data and servable: fly on
    for i in range(4):
        s.receive(i, 1e9)
    assert s.settle_at_goal(True, 0.0)


def test_the_time_limit_gives_up_what_is_missing_and_the_outcome_says_why() -> None:
    s, _ = _service()
    s.receive(0, 1e9)
    s.receive(1, 100.0)
    s.give_up_missing("mission time limit (300 s)")
    rows = s.outcome_rows()
    assert rows[0] == {"id": "sn1", "servable": True, "reason": None,
                       "bits_required": MISSION.sensors[0].data_bits, "bits_collected": 1e9}
    assert rows[1]["servable"] is False and rows[1]["reason"] == "given up: mission time limit (300 s)"
    assert rows[1]["bits_collected"] == 100.0
    assert all(s.given_up(i) for i in (1, 2, 3)) and not s.given_up(0)


def test_shortfalls_say_why_and_only_the_radio_model_verifies_one() -> None:
    """Regression: a flight whose data radio never reported counted as completed with every SN 'unservable'."""
    from companion.runtime.sensors import ShortfallKind

    s, _ = _service()
    for i in range(len(MISSION.sensors)):
        s.receive(i, 0.0)  # the radio reports on all four
    s.receive(0, float(MISSION.sensors[0].data_bits))  # sn1 in full
    s.note_corridors([Unservable(1, "sn2", "jammer j2 too close")])  # sn2: no corridor at the end
    s.give_up(2, "mission time limit (600 s)")  # sn3: out of time with its corridor open
    got = {sf.sensor_id: sf for sf in s.shortfalls()}
    assert set(got) == {"sn2", "sn3", "sn4"}
    assert got["sn2"].kind is ShortfallKind.UNSERVABLE and got["sn2"].kind.verified
    assert got["sn3"].kind is ShortfallKind.TIME_LIMIT and not got["sn3"].kind.verified
    assert got["sn4"].kind is ShortfallKind.TIME_LIMIT  # the flight just ended short of it
    assert "kbit short" in got["sn2"].describe() and "jammer j2" in got["sn2"].describe()
    silent, _ = _service()
    assert not silent.heard_any
    assert {sf.kind for sf in silent.shortfalls()} == {ShortfallKind.NO_READINGS}
    assert not ShortfallKind.NO_READINGS.verified


def test_an_sn_without_a_corridor_when_the_time_runs_out_is_short_for_the_time_limit() -> None:
    """Regression: a replan that found no corridor for the SN just before the mission time limit (a jammer
    estimate still settling) made the time-limited flight count as completed, its SN "unservable"."""
    from companion.runtime.sensors import ShortfallKind

    s, _ = _service()
    for i in range(len(MISSION.sensors)):
        s.receive(i, float(MISSION.sensors[i].data_bits) if i else 0.0)  # only sn1 is missing data
    s.note_corridors([Unservable(0, "sn1", "jammer j1 within 40 m of the sensor")])
    s.give_up_missing("mission time limit (12 s)")
    (sf,) = s.shortfalls()
    assert sf.sensor_id == "sn1" and sf.kind is ShortfallKind.TIME_LIMIT and not sf.kind.verified
