"""The autopilot rules of both flavours, driven through MAVLink messages on a virtual timeline (no sockets).

Each test names the firmware rule it checks (docs/sitl-fidelity.md has the table with sources).
"""

from __future__ import annotations

import json
import math
import struct

import numpy as np
import pytest

from sitl.ardupilot import ArduPilotAutopilot, GuidedSubMode
from sitl.core import SimCore
from sitl.faults import FaultInjector
from sitl.flavours import (
    PX4_ALTCTL,
    PX4_AUTO_LAND,
    PX4_AUTO_LOITER,
    PX4_AUTO_RTL,
    PX4_OFFBOARD,
    PX4_POSCTL,
    px4_custom_mode,
)
from sitl.px4 import Px4Autopilot
from tests.support.sitl_driver import MISSION_PATH, POS_ONLY, POS_VEL_ACC, VEL_ONLY, Driver
from uavdc.dialect import uavdc as mavlink
from uavdc.mission import Faults, load_mission, parse_mission

NAN = math.nan
M = mavlink


# ------------------------------------------------------------------------------------------------ arming


def test_arming_refused_while_unhealthy_px4_temporarily_rejected_ardupilot_failed() -> None:
    d = Driver()
    assert d.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_TEMPORARILY_REJECTED
    d.run(1.2)
    assert d.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    a = Driver("ardupilot")
    a.ap.set_mode_external("LOITER")  # a mode that needs a position estimate
    assert a.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_FAILED
    a.run(0.1)
    assert any(t.startswith("PreArm:") for t in a.texts())
    b = Driver("ardupilot")  # STABILIZE arms without one
    assert b.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED


def test_px4_disarms_when_armed_without_taking_off() -> None:
    """COM_DISARM_PRFLT: armed on the ground and no take-off for 10 s."""
    d = Driver()
    d.run(1.2)
    assert d.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    d.run(9.5)
    assert d.ap.armed
    d.run(1.0)
    assert not d.ap.armed


# -------------------------------------------------------------------------------------- PX4 offboard


def test_offboard_needs_one_recent_setpoint_not_a_prestream() -> None:
    """offboardCheck: the last setpoint newer than COM_OF_LOSS_T is the whole requirement."""
    d = Driver()
    d.run(1.2)
    assert d.set_mode_px4(6) == M.MAV_RESULT_TEMPORARILY_REJECTED
    d.target(0, 0, -10)
    assert d.set_mode_px4(6) == M.MAV_RESULT_ACCEPTED
    assert d.ap.custom_mode == PX4_OFFBOARD
    d2 = Driver()
    d2.run(1.2)
    d2.target(0, 0, -10)
    d2.run(1.05)  # older than COM_OF_LOSS_T = 1 s
    assert d2.set_mode_px4(6) == M.MAV_RESULT_TEMPORARILY_REJECTED


def test_offboard_rejection_text_only_for_compid_190() -> None:
    d = Driver()
    d.run(1.2)
    d.send(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0), src=(255, 191))
    d.run(0.1)
    assert not d.texts()
    d.set_mode_px4(6)  # from 255/190
    d.run(0.1)
    assert d.texts() == ["Switching to Offboard is currently not possible"]


def test_setpoints_outside_offboard_feed_the_signal_but_are_not_flown() -> None:
    d = Driver()
    d.offboard_climb()
    d.ap.set_mode_external("HOLD")
    d.run(5.0, every=lambda t: d.target(40, 0, -20), hz=10.0)
    assert np.linalg.norm(d.pos[:2]) < 0.5
    assert d.set_mode_px4(6) == M.MAV_RESULT_ACCEPTED  # the signal was there all along
    d.run(15.0, every=lambda t: d.target(40, 0, -20), hz=10.0)
    assert np.linalg.norm(d.pos - [40, 0, -20]) < 0.5


@pytest.mark.parametrize(("action", "fallback"), [(0, PX4_POSCTL), (1, PX4_ALTCTL), (3, PX4_AUTO_RTL),
                                                   (4, PX4_AUTO_LAND), (5, PX4_AUTO_LOITER)])
def test_offboard_loss_falls_back_per_com_obl_rc_act(action: int, fallback: int) -> None:
    """failsafe.cpp: loss after COM_OF_LOSS_T -> COM_OBL_RC_ACT's mode, at once, with "Failsafe activated"."""
    d = Driver(params={"COM_OBL_RC_ACT": action})
    d.offboard_climb()
    sent: list[float] = []
    d.run(3.0, every=lambda t: (d.target(20, 10, -25), sent.append(t)), hz=20.0)
    left_at = None
    for _ in range(300):
        d.run(0.01)
        if d.ap.custom_mode != PX4_OFFBOARD and left_at is None:
            left_at = d.core.t_s
    assert left_at is not None and left_at - sent[-1] == pytest.approx(1.0, abs=0.03)
    assert d.ap.custom_mode == fallback and d.ap.intent == PX4_OFFBOARD
    assert "Failsafe activated" in d.texts()
    assert [o.msg.severity for o in d.out if o.msg.get_type() == "STATUSTEXT"][-1] == M.MAV_SEVERITY_CRITICAL


def test_offboard_loss_position_mode_holds_then_offboard_returns_by_itself() -> None:
    """ClearCondition::WhenConditionClears: the stream comes back, the intention is OFFBOARD -> OFFBOARD again."""
    d = Driver()
    d.offboard_climb()
    d.run(8.0, every=lambda t: d.target(20, 10, -25), hz=20.0)
    d.run(2.0)
    assert d.ap.custom_mode == PX4_POSCTL
    held = d.pos.copy()
    d.run(5.0)
    assert np.linalg.norm(d.pos - held) < 1.0  # Position mode with centred sticks holds
    d.target(0, 0, -20)
    d.run(0.05)
    assert d.ap.custom_mode == PX4_OFFBOARD
    d.run(15.0, every=lambda t: d.target(0, 0, -20), hz=20.0)
    assert np.linalg.norm(d.pos - [0, 0, -20]) < 0.5


def test_a_user_mode_change_during_the_failsafe_ends_the_return() -> None:
    d = Driver()
    d.offboard_climb()
    d.run(2.0)
    assert d.ap.custom_mode == PX4_POSCTL
    assert d.set_mode_px4(4, 3) == M.MAV_RESULT_ACCEPTED  # the user asks for Hold
    d.run(2.0, every=lambda t: d.target(0, 0, -20), hz=20.0)
    assert d.ap.custom_mode == PX4_AUTO_LOITER


def test_px4_masks_each_field_and_flies_nan_axes_free() -> None:
    """mavlink_receiver.cpp: an IGNORE bit makes that one component NaN (x/y position, z velocity here)."""
    d = Driver()
    d.offboard_climb()
    mask = (1 << 2) | (1 << 3) | (1 << 4) | 0b111000000 | (1 << 10) | (1 << 11)  # z pos, vx, vy, acc ignored
    d.run(15.0, every=lambda t: d.target(10, -5, 0, mask=mask, vel=(0, 0, -1.0)), hz=20.0)
    assert d.pos[:2] == pytest.approx([10, -5], abs=0.3)
    assert d.ap.body.velocity_ned[2] == pytest.approx(-1.0, abs=0.05)


def test_px4_body_ned_velocity_is_rotated_by_the_heading_and_position_ignored() -> None:
    d = Driver()
    d.offboard_climb()
    d.ap.body.yaw_rad = math.pi / 2  # facing east
    d.run(4.0, every=lambda t: d.target(99, 99, 99, mask=VEL_ONLY | (1 << 10), vel=(2.0, 0, 0),
                                        frame=M.MAV_FRAME_BODY_NED), hz=20.0)
    v = d.ap.body.velocity_ned
    assert v[1] == pytest.approx(2.0, abs=0.1) and abs(v[0]) < 0.1


def test_px4_refuses_frames_force_and_empty_setpoints_with_statustext() -> None:
    d = Driver()
    d.run(1.2)
    d.target(1, 2, 3, frame=M.MAV_FRAME_LOCAL_OFFSET_NED)
    d.target(1, 2, 3, mask=POS_VEL_ACC | (1 << 9))
    d.target(0, 0, 0, mask=0b110111111111)
    assert d.texts() == ["SET_POSITION_TARGET_LOCAL_NED coordinate frame 7 unsupported",
                         "SET_POSITION_TARGET_LOCAL_NED force not supported",
                         "SET_POSITION_TARGET_LOCAL_NED invalid"]
    assert not d.ap.offboard_signal(d.core.t_s)


def test_invalid_xy_pair_reuses_the_last_valid_setpoint() -> None:
    """PositionControl::_inputValid: x and y come in pairs; the last valid setpoint is reused."""
    d = Driver()
    d.offboard_climb()
    d.run(10.0, every=lambda t: d.target(10, 0, -20), hz=20.0)
    d.run(5.0, every=lambda t: d.target(50, 0, -20, mask=POS_ONLY | (1 << 1)), hz=20.0)  # y ignored, x not
    assert np.linalg.norm(d.pos - [10, 0, -20]) < 1.0


def test_px4_takeoff_climbs_at_mpc_tko_speed_then_holds_and_land_disarms() -> None:
    d = Driver(params={"MIS_TAKEOFF_ALT": 12.0})
    d.run(1.2)
    assert d.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    assert d.command(M.MAV_CMD_NAV_TAKEOFF, *[NAN] * 6) == M.MAV_RESULT_ACCEPTED  # NaN: MIS_TAKEOFF_ALT
    climb: list[float] = []
    d.run(15.0, every=lambda t: climb.append(-d.ap.body.velocity_ned[2]) if 4.0 < -d.pos[2] < 9.0 else None)
    assert float(np.median(climb)) == pytest.approx(1.5, abs=0.1)  # MPC_TKO_SPEED
    assert d.ap.custom_mode == PX4_AUTO_LOITER and -d.pos[2] == pytest.approx(12.0, abs=0.5)  # MIS_TAKEOFF_ALT
    assert d.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0) == M.MAV_RESULT_TEMPORARILY_REJECTED  # in the air
    assert d.command(M.MAV_CMD_NAV_LAND) == M.MAV_RESULT_ACCEPTED
    states: list[int] = []
    d.run(20.0, every=lambda t: states.append(d.ap.landed_state))
    assert M.MAV_LANDED_STATE_LANDING in states and not d.ap.armed
    assert "Landing at current position" in d.texts()


def test_px4_land_descends_fast_high_and_at_land_speed_low() -> None:
    """MPC_Z_V_AUTO_DN above MPC_LAND_ALT1, MPC_LAND_SPEED below MPC_LAND_ALT2."""
    d = Driver()
    d.offboard_climb(25.0)
    d.command(M.MAV_CMD_NAV_LAND)
    samples: list[tuple[float, float]] = []
    d.run(40.0, every=lambda t: samples.append((-d.pos[2], d.ap.body.velocity_ned[2])), hz=10.0)
    high = [vz for h, vz in samples if h > 13.0]
    low = [vz for h, vz in samples if 0.5 < h < 4.0]
    assert max(high) == pytest.approx(1.5, abs=0.1)
    assert np.mean(low) == pytest.approx(0.7, abs=0.05)


def test_px4_rtl_climbs_to_rtl_return_alt_flies_home_at_cruise_and_lands() -> None:
    d = Driver()
    d.offboard_climb()
    d.run(40.0, every=lambda t: d.target(60, -30, -20), hz=20.0)
    assert d.command(M.MAV_CMD_NAV_RETURN_TO_LAUNCH) == M.MAV_RESULT_ACCEPTED
    heights, speeds = [], []
    d.run(120.0, every=lambda t: (heights.append(-d.pos[2]), speeds.append(math.hypot(*d.ap.body.velocity_ned[:2]))),
          hz=5.0)
    assert max(heights) == pytest.approx(60.0, abs=1.0)  # RTL_RETURN_ALT
    assert max(speeds) == pytest.approx(5.0, abs=0.3)  # MPC_XY_CRUISE
    assert np.linalg.norm(d.pos) < 0.6 and not d.ap.armed


def test_command_int_and_unknown_command() -> None:
    d = Driver()
    d.run(1.2)
    assert d.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, use_int=True) == M.MAV_RESULT_ACCEPTED
    assert d.command(M.MAV_CMD_DO_SET_MODE, 1, 4, 3, use_int=True) == M.MAV_RESULT_ACCEPTED
    assert d.command(M.MAV_CMD_DO_FENCE_ENABLE, 1) == M.MAV_RESULT_UNSUPPORTED
    assert d.command(M.MAV_CMD_DO_SET_MODE, 1, 99, 0) == M.MAV_RESULT_TEMPORARILY_REJECTED
    assert d.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 3) == M.MAV_RESULT_UNSUPPORTED


# ------------------------------------------------------------------------------------ ArduPilot GUIDED


def test_ardupilot_takeoff_rules_failed_codes() -> None:
    """Mode::do_user_takeoff: armed, landed, in a mode with user take-off, above the current height."""
    d = Driver("ardupilot")
    d.run(1.2)
    assert d.command(M.MAV_CMD_NAV_TAKEOFF, *[0] * 6, 15.0) == M.MAV_RESULT_FAILED  # disarmed
    assert d.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    assert d.command(M.MAV_CMD_NAV_TAKEOFF, *[0] * 6, 15.0) == M.MAV_RESULT_FAILED  # STABILIZE
    assert d.command(M.MAV_CMD_DO_SET_MODE, 1, 4) == M.MAV_RESULT_ACCEPTED
    assert d.command(M.MAV_CMD_NAV_TAKEOFF, *[0] * 6, 15.0) == M.MAV_RESULT_ACCEPTED
    ups: list[float] = []
    d.run(12.0, every=lambda t: ups.append(-d.ap.body.velocity_ned[2]) if 4.0 < -d.pos[2] < 11.0 else None)
    assert float(np.median(ups)) == pytest.approx(2.5, abs=0.15)  # WPNAV_SPEED_UP
    assert d.command(M.MAV_CMD_NAV_TAKEOFF, *[0] * 6, 20.0) == M.MAV_RESULT_FAILED  # not landed


def test_ardupilot_targets_only_in_guided_and_not_on_the_ground() -> None:
    d = Driver("ardupilot")
    d.run(1.2)
    d.command(M.MAV_CMD_DO_SET_MODE, 1, 5)  # LOITER
    d.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    d.run(2.0, every=lambda t: d.target(0, 0, -10), hz=10.0)
    assert d.pos[2] == 0.0
    d.command(M.MAV_CMD_DO_SET_MODE, 1, 4)
    d.run(3.0, every=lambda t: d.target(0, 0, -10), hz=10.0)
    assert d.pos[2] == 0.0  # make_safe_ground_handling: a target does not take off


def test_ardupilot_reads_the_mask_per_group() -> None:
    """Any IGNORE bit of a group ignores the group: vx ignored alone -> no velocity -> position only."""
    d = Driver("ardupilot")
    d.guided_takeoff()
    d.target(30, 0, -15, mask=(1 << 3) | 0b111000000 | (1 << 10) | (1 << 11), vel=(5, 5, 0))
    assert d.ap.submode is GuidedSubMode.POS
    d.target(0, 0, 0, mask=POS_ONLY & ~0b111 | 0b111, vel=(0, 1, 0))  # everything ignored but yaw
    assert d.ap.submode is GuidedSubMode.VEL_ACCEL  # no group -> stop


@pytest.mark.parametrize(("mask", "sub"), [(POS_VEL_ACC, GuidedSubMode.POS_VEL_ACCEL),
                                           (0b110111000000, GuidedSubMode.POS_VEL_ACCEL),
                                           (VEL_ONLY, GuidedSubMode.VEL_ACCEL),
                                           (0b110000111111, GuidedSubMode.ACCEL),
                                           (POS_ONLY, GuidedSubMode.POS)])
def test_ardupilot_dispatch(mask: int, sub: GuidedSubMode) -> None:
    d = Driver("ardupilot")
    d.guided_takeoff()
    d.target(1, 1, -15, mask=mask, vel=(1, 0, 0), acc=(0.5, 0, 0))
    assert d.ap.submode is sub


def test_ardupilot_posvelaccel_is_dead_reckoned_then_times_out_and_holds() -> None:
    """One PosVelAccel target at 2 m/s east: the target moves on by itself for GUID_TIMEOUT, then the
    velocity is zeroed and the vehicle holds the last propagated position."""
    d = Driver("ardupilot")
    d.guided_takeoff()
    d.run(3.0, every=lambda t: d.target(0, 0, -15, mask=POS_VEL_ACC), hz=10.0)
    t0 = d.core.t_s
    d.target(0, 0, -15, mask=POS_VEL_ACC, vel=(0, 2.0, 0))
    d.run(2.5)
    assert d.ap.body.velocity_ned[1] == pytest.approx(2.0, abs=0.5)  # still moving with no new target
    d.run(12.0)
    east = float(d.pos[1])
    assert east == pytest.approx(2.0 * 3.0, abs=1.0)  # about GUID_TIMEOUT worth of travel
    d.run(5.0)
    assert d.pos[1] == pytest.approx(east, abs=0.05) and np.linalg.norm(d.ap.body.velocity_ned) < 0.05
    assert any("timed out" in e for e in d.ap.events) and d.core.t_s - t0 > 3.0


def test_ardupilot_velocity_target_stops_after_timeout_position_target_never_times_out() -> None:
    d = Driver("ardupilot", params={"GUID_TIMEOUT": 1.5})
    d.guided_takeoff()
    d.target(0, 0, 0, mask=VEL_ONLY, vel=(0, 2.0, 0))
    d.run(1.2)
    assert d.ap.body.velocity_ned[1] == pytest.approx(2.0, abs=0.3)
    d.run(6.0)
    assert np.linalg.norm(d.ap.body.velocity_ned) < 0.05
    d.target(30, 0, -15)
    d.run(25.0)
    assert np.linalg.norm(d.pos - [30, 0, -15]) < 0.3 and d.ap.submode is GuidedSubMode.POS


def test_ardupilot_bad_frame_or_force_stops_the_vehicle() -> None:
    d = Driver("ardupilot")
    d.guided_takeoff()
    d.target(0, 0, 0, mask=VEL_ONLY, vel=(0, 3.0, 0))
    d.run(3.0, every=lambda t: d.target(0, 0, 0, mask=VEL_ONLY, vel=(0, 3.0, 0)), hz=10.0)
    d.target(0, 0, 0, mask=VEL_ONLY, vel=(0, 3.0, 0), frame=M.MAV_FRAME_GLOBAL)  # not a local frame
    d.run(4.0)
    assert np.linalg.norm(d.ap.body.velocity_ned) < 0.1
    assert not d.texts()  # silently


def test_ardupilot_offset_and_body_frames() -> None:
    d = Driver("ardupilot")
    d.guided_takeoff()
    d.ap.body.yaw_rad = math.pi / 2
    d.target(10, 0, 0, frame=M.MAV_FRAME_BODY_OFFSET_NED)  # 10 m ahead = east
    d.run(15.0)
    assert d.pos == pytest.approx([0.0, 10.0, -15.0], abs=0.3)


def test_ardupilot_land_descends_to_land_speed_and_disarms() -> None:
    d = Driver("ardupilot")
    d.guided_takeoff(20.0)
    assert d.command(M.MAV_CMD_NAV_LAND) == M.MAV_RESULT_ACCEPTED
    samples: list[tuple[float, float]] = []
    d.run(40.0, every=lambda t: samples.append((-d.pos[2], d.ap.body.velocity_ned[2])), hz=10.0)
    assert float(np.median([vz for h, vz in samples if 12.0 < h < 17.0])) == pytest.approx(1.5, abs=0.1)
    assert np.mean([vz for h, vz in samples if 0.5 < h < 8.0]) == pytest.approx(0.5, abs=0.05)  # LAND_SPEED
    assert not d.ap.armed


def test_ardupilot_rtl_climbs_returns_loiters_and_lands() -> None:
    d = Driver("ardupilot")
    d.guided_takeoff(8.0)
    d.target(40, 0, -8)
    d.run(20.0)
    assert d.command(M.MAV_CMD_NAV_RETURN_TO_LAUNCH) == M.MAV_RESULT_ACCEPTED
    heights: list[float] = []
    d.run(90.0, every=lambda t: heights.append(-d.pos[2]), hz=2.0)
    assert max(heights) == pytest.approx(15.0, abs=0.6)  # RTL_ALT 1500 cm
    assert np.linalg.norm(d.pos) < 0.6 and not d.ap.armed


def test_ardupilot_mode_change_needs_position() -> None:
    d = Driver("ardupilot")
    assert d.command(M.MAV_CMD_DO_SET_MODE, 1, 4) == M.MAV_RESULT_FAILED
    d.run(0.05)
    assert d.texts() == ["Mode change to GUIDED failed: requires position"]
    assert d.command(M.MAV_CMD_DO_SET_MODE, 1, 2) == M.MAV_RESULT_ACCEPTED  # ALT_HOLD needs none


# ------------------------------------------------------------------------------------------- services


def test_connect_time_services() -> None:
    d = Driver()
    d.send(M.MAVLink_mission_request_list_message(1, 1, 0))
    assert d.sent("MISSION_COUNT")[-1].count == 0
    assert d.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == M.MAV_RESULT_ACCEPTED
    assert d.sent("AUTOPILOT_VERSION")
    assert d.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION) == M.MAV_RESULT_ACCEPTED
    assert d.sent("HOME_POSITION")
    assert d.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_VFR_HUD) == M.MAV_RESULT_DENIED
    d.send(M.MAVLink_timesync_message(0, 123456))
    ts = d.sent("TIMESYNC")[-1]
    assert ts.ts1 == 123456 and ts.tc1 > 0
    d.send(M.MAVLink_timesync_message(5, 123))  # a reply, not a request: no answer
    assert d.sent("TIMESYNC")[-1] is ts


def test_frames_origin_is_spawn_below_start() -> None:
    raw = json.loads(MISSION_PATH.read_text())
    raw["start"] = [120.0, -300.0, 30.0]
    raw["obstacles"] = []
    d = Driver(mission=parse_mission(raw))
    d.run(1.0)
    lp = d.sent("LOCAL_POSITION_NED")[-1]
    assert (lp.x, lp.y, lp.z) == pytest.approx((0.0, 0.0, 0.0), abs=1e-6)
    gp = d.sent("GLOBAL_POSITION_INT")[-1]
    home = d.sent("HOME_POSITION")[-1]
    origin = d.sent("GPS_GLOBAL_ORIGIN")[-1]
    assert (gp.lat, gp.lon) == (home.latitude, home.longitude) == (origin.latitude, origin.longitude)
    from uavdc.frames import Geodetic, LocalFrame

    mframe = LocalFrame(Geodetic(raw["home"]["lat_deg"], raw["home"]["lon_deg"], raw["home"]["alt_m"]))
    xyh = mframe.mission_from_geodetic(Geodetic(gp.lat * 1e-7, gp.lon * 1e-7, gp.alt / 1000.0))
    assert xyh == pytest.approx([120.0, -300.0, 0.0], abs=0.02)
    assert d.core.truth().position_xyh == pytest.approx((120.0, -300.0, 0.0), abs=1e-6)


def test_px4_custom_mode_word() -> None:
    assert px4_custom_mode(4, 3) == (4 << 16) | (3 << 24)
    d = Driver()
    d.run(1.0)
    hb = [o for o in d.out if o.msg.get_type() == "HEARTBEAT" and o.component == 1][-1].msg
    assert hb.custom_mode == PX4_AUTO_LOITER and hb.autopilot == M.MAV_AUTOPILOT_PX4
    assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED


def test_global_int_position_target_in_offboard() -> None:
    d = Driver()
    d.offboard_climb(22.0)
    target_ned = np.array([25.0, -15.0, -22.0])
    g = d.core.vehicle_frame.geodetic_from_ned(target_ned)

    def send(t: float) -> None:
        d.send(M.MAVLink_set_position_target_global_int_message(
            0, 1, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, POS_ONLY,
            round(g.lat_deg * 1e7), round(g.lon_deg * 1e7), 22.0, 0, 0, 0, 0, 0, 0, 0, 0))

    d.run(20.0, every=send, hz=10.0)
    assert np.linalg.norm(d.pos - target_ned) < 0.3


def test_legacy_set_mode_ack_carries_its_message_id() -> None:
    d = Driver("ardupilot")
    d.run(1.2)
    replies = d.send(M.MAVLink_set_mode_message(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4))
    acks = [o.msg for o in replies if o.msg.get_type() == "COMMAND_ACK"]
    assert acks and acks[0].command == M.MAVLINK_MSG_ID_SET_MODE and acks[0].result == M.MAV_RESULT_ACCEPTED
    assert isinstance(d.ap, ArduPilotAutopilot) and d.ap.mode_name == "GUIDED"


def test_position_noise_is_reported_not_flown() -> None:
    core = SimCore(load_mission(MISSION_PATH), position_noise_m=0.5)
    out = core.advance_to(20.0)
    xs = np.array([o.msg.x for o in out if o.msg.get_type() == "LOCAL_POSITION_NED"])
    assert len(xs) > 500
    assert np.std(xs) == pytest.approx(0.5, rel=0.15)
    assert core.ap.body.position_ned.tolist() == [0.0, 0.0, 0.0]


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_reboot_silences_then_restarts_the_clock(autopilot: str) -> None:
    d = Driver(autopilot)
    d.run(5.0)
    assert d.command(M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1) == M.MAV_RESULT_ACCEPTED
    d.out.clear()
    d.run(4.9)
    assert not [o for o in d.out if o.component == 1]  # silent while booting (SitlOptions.reboot_s)
    d.run(1.0)
    hbs = [o.msg for o in d.out if o.msg.get_type() == "HEARTBEAT" and o.component == 1]
    assert hbs and hbs[0].system_status == M.MAV_STATE_BOOT
    if autopilot == "px4":
        assert d.sent("LOCAL_POSITION_NED")[0].time_boot_ms < 1000
    d.run(1.2)
    assert d.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED or autopilot == "ardupilot"
    assert d.command(M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1) == (
        M.MAV_RESULT_DENIED if d.ap.armed else M.MAV_RESULT_ACCEPTED)


def test_px4_int_params_travel_bytewise() -> None:
    d = Driver()
    d.send(M.MAVLink_param_request_read_message(1, 1, b"COM_OBL_RC_ACT", -1))
    pv = d.sent("PARAM_VALUE")[-1]
    assert pv.param_type == M.MAV_PARAM_TYPE_INT32
    assert struct.unpack("<i", struct.pack("<f", pv.param_value))[0] == 0
    assert isinstance(d.ap, Px4Autopilot)


def test_gps_glitch_reaches_every_physics_step_even_when_the_loop_catches_up() -> None:
    """A stalled host makes the server advance many steps at once; the glitch must still be reported inside
    its own window (it is a function of simulated time, not of the wall tick that happens to sample it)."""
    core = SimCore(load_mission(MISSION_PATH))
    faults = FaultInjector(Faults.model_validate({"gps_glitch": {"start_s": 5.0, "duration_s": 1.0,
                                                                  "offset_m": [0.0, 20.0, 0.0]}}),
                           np.random.default_rng(0), lambda: core.t_s)
    core.gps_offset_source = faults.gps_offset_xyh
    out = core.advance_to(10.0)  # one call across the whole window, as after a 10 s stall
    lp = [(o.msg.time_boot_ms / 1000.0, math.hypot(o.msg.x, o.msg.y)) for o in out
          if o.msg.get_type() == "LOCAL_POSITION_NED"]
    inside = [d for t, d in lp if 5.05 <= t < 5.95]
    outside = [d for t, d in lp if t < 4.95 or t >= 6.05]
    assert inside and outside
    assert min(inside) > 19.0  # the offset rotated into the vehicle's NED frame keeps its 20 m length
    assert max(outside) < 1e-6
