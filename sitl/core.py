"""The simulated vehicle as a message machine: MAVLink messages in, MAVLink messages out.

:class:`SimCore` owns the autopilot, the payloads and the telemetry streams and
advances in fixed steps of simulated time; it does no I/O and reads no clock,
so a run is reproducible from the mission, the seed and the input sequence.
The UDP server (:mod:`sitl.server`) wraps it with sockets, a clock and faults.

Frames: the vehicle's LOCAL_POSITION_NED origin is its spawn point on the
ground below mission ``start`` (as PX4/ArduPilot SITL), reported by
GPS_GLOBAL_ORIGIN and HOME_POSITION; the mission frame is anchored at ``home``.
Both are tangent planes of the WGS-84 ellipsoid, related through geodetic
coordinates by :class:`uavdc.frames.LocalFrame`.

The autopilot's telemetry follows its flavour (:mod:`sitl.streams`): PX4 streams what its
onboard MAVLink mode streams (LOCAL_POSITION_NED 30 Hz, GLOBAL_POSITION_INT 50 Hz, ATTITUDE
100 Hz, ...); ArduPilot only HEARTBEAT until asked (REQUEST_DATA_STREAM, SET_MESSAGE_INTERVAL).
Rates are in simulated seconds and at most the 100 Hz physics rate. The payloads (components
158 and 159: HEARTBEAT 1 Hz, SENSOR_LINK 10 Hz per sensor, JAMMER_BEARING ``sim.bearing_hz``
per jammer) are this project's devices and stream by default under both flavours. STATUSTEXT
carries what the firmware would say (failsafes, refused parameters and setpoints).
The parameters (:mod:`sitl.params`) are served with the flavour's protocol; the vehicle obeys
them. MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN reboots a disarmed vehicle: silence, then
``time_boot_ms`` from 0 and the boot rates again.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sitl.ardupilot import ArduPilotAutopilot
from sitl.dynamics import Airframe
from sitl.flavours import Flavour, flavour_for
from sitl.params import ParamReply, ParamStore
from sitl.payloads import Outgoing, Payloads
from sitl.px4 import Px4Autopilot
from sitl.setpoints import Refused, decode_ardupilot, decode_px4
from sitl.streams import StreamTable
from sitl.telemetry import Telemetry
from sitl.vehicle import Autopilot, SitlOptions
from uavdc.dialect import uavdc as mavlink
from uavdc.frames import Geodetic, LocalFrame, mission_to_ned, ned_to_mission
from uavdc.mission import Mission

__all__ = ["AUTOPILOT_COMPONENT", "SYSTEM_ID", "SimCore", "Truth"]

FloatArray = NDArray[np.float64]
SYSTEM_ID = 1
AUTOPILOT_COMPONENT = mavlink.MAV_COMP_ID_AUTOPILOT1
PHYSICS_DT_S = 0.01
REBOOT_AUTOPILOT = 1  # MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN param1
FORCE_ARM_DISARM = 21196  # COMPONENT_ARM_DISARM param2 that forces it
STATUSTEXT_MAX_BYTES = 127  # PX4's mavlink_log buffer; ArduPilot's is similar


@dataclass(frozen=True)
class Truth:
    """A snapshot of the ground truth (what tests and review compare against)."""

    t_s: float
    position_ned: tuple[float, float, float]  # vehicle local frame
    velocity_ned: tuple[float, float, float]
    position_xyh: tuple[float, float, float]  # mission frame
    mode: str
    armed: bool
    in_air: bool
    landed_state: int
    bits: tuple[int, ...]
    jammers_xy: tuple[tuple[float, float], ...]
    counters: dict[str, int]


@dataclass
class _PayloadHeartbeat:
    hz: float
    next_t: float = 0.0


def _no_gps_offset() -> FloatArray:
    return np.zeros(3)


def _vec(x: float, y: float, z: float) -> tuple[float, float, float]:
    return (float(x), float(y), float(z))


def _autopilot(flavour: Flavour, params: ParamStore, airframe: Airframe | None, options: SitlOptions) -> Autopilot:
    if flavour.name == "px4":
        return Px4Autopilot(flavour, params, airframe=airframe, options=options)
    return ArduPilotAutopilot(flavour, params, airframe=airframe, options=options)


class SimCore:
    """The whole simulated system 1: autopilot (component 1), bearing sensor (158), radio (159).

    ``params`` overrides parameter defaults at boot (as a SITL's parameter file);
    ``airframe`` and ``options`` replace the simulated airframe and the SITL's own choices.
    """

    def __init__(
        self,
        mission: Mission,
        *,
        autopilot: str = "px4",
        seed: int | None = None,
        heartbeat_period_s: float = 1.0,
        position_noise_m: float = 0.0,
        params: Mapping[str, float] | None = None,
        airframe: Airframe | None = None,
        options: SitlOptions | None = None,
        payloads: bool = True,
        exact_bearings: bool = False,
    ) -> None:
        self.mission = mission
        # False: the autopilot alone, like a real PX4/ArduPilot SITL (payloads then come from --payloads-only).
        self.with_payloads = payloads
        self.flavour: Flavour = flavour_for(autopilot)
        sim = mission.sim
        seed = (sim.seed if sim is not None else 0) if seed is None else seed
        ss = np.random.SeedSequence(seed)
        radio_ss, bearing_ss, noise_ss, self.fault_seed = ss.spawn(4)
        self.payloads = Payloads(mission, np.random.default_rng(radio_ss), np.random.default_rng(bearing_ss),
                                 exact_bearings=exact_bearings)
        self._noise_rng = np.random.default_rng(noise_ss)
        self.position_noise_m = position_noise_m
        self.params = ParamStore(self.flavour.name, params)
        self.ap: Autopilot = _autopilot(self.flavour, self.params, airframe, options or SitlOptions())
        self.t_s = 0.0
        self.dt_s = PHYSICS_DT_S
        self.counters: dict[str, int] = {}
        # Frames: mission (home) and the vehicle's own (spawn point below start).
        self.home_frame = LocalFrame(Geodetic(mission.home.lat_deg, mission.home.lon_deg, mission.home.alt_m))
        self.spawn = self.home_frame.geodetic_from_mission([mission.start[0], mission.start[1], 0.0])
        self.vehicle_frame = LocalFrame(self.spawn)
        self._ned_to_mission_affine()
        self.wind_ned = mission_to_ned(sim.wind_mps if sim is not None else (0.0, 0.0, 0.0))
        # The fault layer's GPS-glitch offset (mission x, y, h) at the current simulated time. A function, read at
        # every report, because one wall tick may advance many physics steps: a value sampled per tick would let a
        # stalled host skip a glitch the autopilot would have seen.
        self.gps_offset_source: Callable[[], FloatArray] = _no_gps_offset
        self.battery_pct = 100.0
        self.telemetry = Telemetry(self)
        t = self.telemetry
        builders: dict[int, Callable[[], list[mavlink.MAVLink_message]]] = {
            mavlink.MAVLINK_MSG_ID_HEARTBEAT: t.heartbeat,
            mavlink.MAVLINK_MSG_ID_SYS_STATUS: t.sys_status,
            mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: t.extended_sys_state,
            mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: t.global_position_int,
            mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: t.local_position_ned,
            mavlink.MAVLINK_MSG_ID_ATTITUDE: t.attitude,
            mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: t.battery_status,
            mavlink.MAVLINK_MSG_ID_SYSTEM_TIME: t.system_time,
            mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: t.gps_raw_int,
            mavlink.MAVLINK_MSG_ID_HOME_POSITION: t.home_position,
            mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: t.gps_global_origin,
        }
        self.streams = StreamTable(self.flavour.name, builders, self.params, component=AUTOPILOT_COMPONENT,
                                   heartbeat_hz=1.0 / heartbeat_period_s)
        self._payload_hb = _PayloadHeartbeat(1.0 / heartbeat_period_s)
        self._pending: list[Outgoing] = []
        self._was_booting = False
        self._text_id = 0
        # Unix time at boot, for SYSTEM_TIME; the server sets it from its clock.
        self.unix_epoch_s = 1.7e9

    # -- frames ------------------------------------------------------------------

    def _ned_to_mission_affine(self) -> None:
        """Vehicle NED -> mission NED is a rigid map (both are ECEF rigid maps); fit it exactly."""
        o = self.home_frame.ned_from_geodetic(self.vehicle_frame.geodetic_from_ned([0.0, 0.0, 0.0]))
        cols = []
        for e in np.eye(3) * 100.0:
            cols.append((self.home_frame.ned_from_geodetic(self.vehicle_frame.geodetic_from_ned(e)) - o) / 100.0)
        self._rot = np.column_stack(cols)
        self._origin = o

    def mission_from_ned(self, ned: ArrayLike) -> FloatArray:
        return ned_to_mission(self._rot @ np.asarray(ned, dtype=float) + self._origin)

    def ned_from_mission(self, xyh: ArrayLike) -> FloatArray:
        return np.asarray(self._rot.T @ (mission_to_ned(xyh) - self._origin), dtype=float)

    # -- counters --------------------------------------------------------------------

    def count(self, name: str, n: int = 1) -> None:
        self.counters[name] = self.counters.get(name, 0) + n

    # -- telemetry streams -------------------------------------------------------------

    @property
    def time_boot_s(self) -> float:
        """The autopilot's time since its last boot (what ``time_boot_ms`` carries)."""
        return max(0.0, self.t_s - self.ap.boot_t_s)

    def stream_hz(self, msg_id: int) -> float:
        if msg_id == mavlink.MAVLINK_MSG_ID_SENSOR_LINK:
            return self.payloads.link_hz
        if msg_id == mavlink.MAVLINK_MSG_ID_JAMMER_BEARING:
            return self.payloads.bearing_hz
        return self.streams.hz(msg_id)

    def set_message_interval(self, msg_id: int, interval_us: float, component: int = AUTOPILOT_COMPONENT) -> int:
        """SET_MESSAGE_INTERVAL: a payload message's rate (whichever component is asked: the payloads are this
        project's devices), else the autopilot's stream under the flavour's rules."""
        sim = self.mission.sim
        defaults = {
            mavlink.MAVLINK_MSG_ID_SENSOR_LINK: 10.0,
            mavlink.MAVLINK_MSG_ID_JAMMER_BEARING: sim.bearing_hz if sim is not None else 5.0,
        }
        if msg_id not in defaults:
            if component != AUTOPILOT_COMPONENT:
                return mavlink.MAV_RESULT_FAILED
            return self.streams.set_message_interval(msg_id, interval_us, self.t_s)
        hz = 0.0 if interval_us < 0 else (defaults[msg_id] if interval_us == 0 else min(1e6 / interval_us, 1000.0))
        if msg_id == mavlink.MAVLINK_MSG_ID_SENSOR_LINK:
            self.payloads.set_link_hz(hz)
        else:
            self.payloads.set_bearing_hz(hz)
        return mavlink.MAV_RESULT_ACCEPTED

    # -- reported state ------------------------------------------------------------------

    def reported_ned(self) -> FloatArray:
        """What the autopilot reports: truth + GPS glitch offset + optional noise."""
        p = self.ap.body.position_ned.copy()
        offset_xyh = self.gps_offset_source()
        if np.any(offset_xyh):
            p = p + self._rot.T @ mission_to_ned(offset_xyh)
        if self.position_noise_m > 0:
            p = p + self._noise_rng.normal(0.0, self.position_noise_m, 3)
        return p

    # -- time --------------------------------------------------------------------------

    def advance_to(self, t_s: float) -> list[Outgoing]:
        """Run fixed physics steps until simulated time reaches ``t_s``; returns the messages due."""
        out = self._pending
        self._pending = []
        while self.t_s + self.dt_s <= t_s + 1e-9:
            self.ap.step(self.t_s, self.dt_s, self.wind_ned)
            self.t_s = round(self.t_s + self.dt_s, 9)
            if self.ap.armed:
                self.battery_pct = max(0.0, self.battery_pct - 0.02 * self.dt_s)
            out.extend(self._due())
        for severity, text in self.ap.new_texts():
            out.extend(self._statustext(severity, text))
        return out

    def _statustext(self, severity: int, text: str) -> list[Outgoing]:
        """STATUSTEXT as both firmwares send it: 50-byte chunks, a longer text numbered by ``id``/``chunk_seq``."""
        raw = text.encode()[:STATUSTEXT_MAX_BYTES]
        if len(raw) <= 50:
            return [Outgoing(AUTOPILOT_COMPONENT, mavlink.MAVLink_statustext_message(severity, raw))]
        self._text_id = self._text_id % 65535 + 1
        return [Outgoing(AUTOPILOT_COMPONENT, mavlink.MAVLink_statustext_message(severity, raw[i:i + 50],
                                                                                 self._text_id, n))
                for n, i in enumerate(range(0, len(raw), 50))]

    def _due(self) -> list[Outgoing]:
        out: list[Outgoing] = []
        t = self.t_s
        booting = self.ap.booting
        if self._was_booting and not booting:
            self.streams.reset(t)  # a fresh boot: the default rates, requests forgotten
        self._was_booting = booting
        if not booting:
            out.extend(Outgoing(comp, m) for comp, m in self.streams.due(t))
        if not self.with_payloads:
            return out
        hb = self._payload_hb
        if t + 1e-9 >= hb.next_t:
            out.extend(self.payloads.heartbeats())
            hb.next_t = max(hb.next_t + 1.0 / hb.hz, t)
        out.extend(self.payloads.due(t, self.position_xyh()))
        return out

    def position_xyh(self) -> FloatArray:
        """True position in the mission frame."""
        return self.mission_from_ned(self.ap.body.position_ned)

    def truth(self, counters: dict[str, int] | None = None) -> Truth:
        b = self.ap.body
        xyh = self.position_xyh()
        jam = self.payloads.jammers.position_xy(self.t_s)
        return Truth(
            t_s=self.t_s,
            position_ned=(float(b.position_ned[0]), float(b.position_ned[1]), float(b.position_ned[2])),
            velocity_ned=(float(b.velocity_ned[0]), float(b.velocity_ned[1]), float(b.velocity_ned[2])),
            position_xyh=(float(xyh[0]), float(xyh[1]), float(xyh[2])),
            mode=self.ap.mode_name,
            armed=self.ap.armed,
            in_air=self.ap.in_air,
            landed_state=self.ap.landed_state,
            bits=tuple(self.payloads.radio.bits),
            jammers_xy=tuple((float(x), float(y)) for x, y in jam),
            counters=dict(counters if counters is not None else self.counters),
        )

    # -- input ---------------------------------------------------------------------------

    def handle(self, msg: mavlink.MAVLink_message, src: tuple[int, int]) -> list[Outgoing]:
        """Process one received message (already addressed to us); returns immediate replies."""
        name = msg.get_type()
        handler = _HANDLERS.get(name)
        if handler is None:
            self.count("ignored_messages")
            return []
        if self.ap.booting and getattr(msg, "target_component", AUTOPILOT_COMPONENT) in (0, AUTOPILOT_COMPONENT):
            self.count("rx_while_booting")
            return []  # a rebooting autopilot hears nothing
        self.count(f"rx_{name.lower()}")
        return handler(self, msg, src)

    def _on_heartbeat(self, msg: mavlink.MAVLink_message, src: tuple[int, int]) -> list[Outgoing]:
        return []

    def _on_command(self, msg: mavlink.MAVLink_message, src: tuple[int, int]) -> list[Outgoing]:
        comp = (
            msg.target_component
            if msg.target_component == AUTOPILOT_COMPONENT or msg.target_component in self.payloads.components
            else AUTOPILOT_COMPONENT
        )
        if msg.get_type() == "COMMAND_INT":
            params = [msg.param1, msg.param2, msg.param3, msg.param4, msg.x, msg.y, msg.z]
        else:
            params = [msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7]
        result, extra = self._command(int(msg.command), params, comp, src)
        ack = mavlink.MAVLink_command_ack_message(msg.command, result, 0, 0, src[0], src[1])
        return [Outgoing(comp, ack), *extra]

    def _command(self, cmd: int, p: list[float], comp: int, src: tuple[int, int]) -> tuple[int, list[Outgoing]]:
        t = self.t_s
        m = mavlink
        px4 = self.flavour.name == "px4"
        if comp != AUTOPILOT_COMPONENT and cmd not in (m.MAV_CMD_SET_MESSAGE_INTERVAL, m.MAV_CMD_REQUEST_MESSAGE):
            return m.MAV_RESULT_UNSUPPORTED, []
        if cmd == m.MAV_CMD_COMPONENT_ARM_DISARM:
            if _int(p[0]) not in (0, 1):
                return m.MAV_RESULT_UNSUPPORTED, []
            return self.ap.arm(_int(p[0]) == 1, t, force=_int(p[1]) == FORCE_ARM_DISARM), []
        if cmd == m.MAV_CMD_DO_SET_MODE:
            if not _int(p[0]) & m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                return (m.MAV_RESULT_TEMPORARILY_REJECTED if px4 else m.MAV_RESULT_FAILED), []
            return self._set_mode(self.flavour.decode_set_mode(p[0], p[1], p[2]), src), []
        if cmd == m.MAV_CMD_NAV_TAKEOFF:
            alt = p[6]
            if px4 and math.isfinite(alt):
                alt = alt - self.spawn.alt_m  # PX4's param7 is AMSL
            return self.ap.takeoff(alt if math.isfinite(alt) else None, t), []
        if cmd == m.MAV_CMD_NAV_LAND:
            return self.ap.land(t), []
        if cmd == m.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return self.ap.rtl(t), []
        if cmd == m.MAV_CMD_SET_MESSAGE_INTERVAL:
            return self.set_message_interval(_int(p[0]), p[1] if math.isfinite(p[1]) else 0.0, comp), []
        if cmd == m.MAV_CMD_REQUEST_MESSAGE:
            return self._request_message(_int(p[0]), comp)
        if cmd == m.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            return m.MAV_RESULT_ACCEPTED, [Outgoing(AUTOPILOT_COMPONENT, self.telemetry.autopilot_version())]
        if cmd == m.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN:
            if _int(p[0]) != REBOOT_AUTOPILOT:
                return m.MAV_RESULT_UNSUPPORTED, []
            return self.reboot(), []
        self.count("unsupported_commands")
        return m.MAV_RESULT_UNSUPPORTED, []

    def _set_mode(self, custom_mode: int, src: tuple[int, int]) -> int:
        if isinstance(self.ap, Px4Autopilot):
            return self.ap.set_mode(custom_mode, self.t_s, source_component=src[1])
        return self.ap.set_mode(custom_mode, self.t_s)

    def reboot(self) -> int:
        """Reboot the autopilot (disarmed only): it goes silent, then boots with fresh rates and clock."""
        return self.ap.reboot(self.t_s)

    def _request_message(self, msg_id: int, comp: int) -> tuple[int, list[Outgoing]]:
        m = mavlink
        if msg_id == m.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return m.MAV_RESULT_ACCEPTED, [Outgoing(AUTOPILOT_COMPONENT, self.telemetry.autopilot_version())]
        s = self.streams.streams.get(msg_id)
        if s is not None:
            return m.MAV_RESULT_ACCEPTED, [Outgoing(s.component, x) for x in s.build()]
        # PX4 answers DENIED when nothing was sent; ArduPilot FAILED.
        return (m.MAV_RESULT_DENIED if self.flavour.name == "px4" else m.MAV_RESULT_FAILED), []

    def _on_request_data_stream(self, msg: mavlink.MAVLink_message, src: tuple[int, int]) -> list[Outgoing]:
        self.streams.request_data_stream(int(msg.req_stream_id), int(msg.req_message_rate), bool(msg.start_stop))
        return []

    def _on_set_mode(self, msg: mavlink.MAVLink_message, src: tuple[int, int]) -> list[Outgoing]:
        px4 = self.flavour.name == "px4"
        result = mavlink.MAV_RESULT_TEMPORARILY_REJECTED if px4 else mavlink.MAV_RESULT_FAILED
        if msg.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            result = self._set_mode(int(msg.custom_mode), src)
        # ArduPilot acknowledges the legacy SET_MODE message with a COMMAND_ACK carrying its message id.
        ack = mavlink.MAVLink_command_ack_message(mavlink.MAVLINK_MSG_ID_SET_MODE, result, 0, 0, src[0], src[1])
        return [Outgoing(AUTOPILOT_COMPONENT, ack)]

    def _on_timesync(self, msg: mavlink.MAVLink_message, src: tuple[int, int]) -> list[Outgoing]:
        if msg.tc1 != 0:
            return []
        # tc1 = 0 would read as a request: never answer with 0, even at boot.
        reply = mavlink.MAVLink_timesync_message(max(1, int(self.time_boot_s * 1e9)), msg.ts1)
        return [Outgoing(AUTOPILOT_COMPONENT, reply)]

    def _param_reply(self, reply: ParamReply) -> list[Outgoing]:
        out = [Outgoing(AUTOPILOT_COMPONENT, v) for v in reply.values]
        for sev, text in reply.texts:
            out.extend(self._statustext(sev, text))
        return out

    def _on_param_request_list(self, msg: mavlink.MAVLink_message, src: tuple[int, int]) -> list[Outgoing]:
        return self._param_reply(self.params.request_list())

    def _on_param_request_read(self, msg: mavlink.MAVLink_message, src: tuple[int, int]) -> list[Outgoing]:
        return self._param_reply(self.params.request_read(msg.param_id, int(msg.param_index)))

    def _on_param_set(self, msg: mavlink.MAVLink_message, src: tuple[int, int]) -> list[Outgoing]:
        return self._param_reply(self.params.handle_set(msg.param_id, msg.param_value, int(msg.param_type)))

    def _on_mission_request_list(self, msg: mavlink.MAVLink_message, src: tuple[int, int]) -> list[Outgoing]:
        reply = mavlink.MAVLink_mission_count_message(src[0], src[1], 0, msg.mission_type)
        return [Outgoing(AUTOPILOT_COMPONENT, reply)]

    def _on_mission_count(self, msg: mavlink.MAVLink_message, src: tuple[int, int]) -> list[Outgoing]:
        result = mavlink.MAV_MISSION_ACCEPTED if msg.count == 0 else mavlink.MAV_MISSION_UNSUPPORTED
        return [
            Outgoing(AUTOPILOT_COMPONENT, mavlink.MAVLink_mission_ack_message(src[0], src[1], result, msg.mission_type))
        ]

    def _on_mission_clear_all(self, msg: mavlink.MAVLink_message, src: tuple[int, int]) -> list[Outgoing]:
        return [
            Outgoing(
                AUTOPILOT_COMPONENT,
                mavlink.MAVLink_mission_ack_message(src[0], src[1], mavlink.MAV_MISSION_ACCEPTED, msg.mission_type),
            )
        ]

    def _on_position_target_local(self, msg: mavlink.MAVLink_message, src: tuple[int, int]) -> list[Outgoing]:
        return self._setpoint(int(msg.coordinate_frame), int(msg.type_mask), _vec(msg.x, msg.y, msg.z), msg,
                              global_frame=False)

    def _on_position_target_global(self, msg: mavlink.MAVLink_message, src: tuple[int, int]) -> list[Outgoing]:
        frame = int(msg.coordinate_frame)
        mask = int(msg.type_mask)
        pos = (math.nan, math.nan, math.nan)
        if frame == mavlink.MAV_FRAME_GLOBAL_INT:
            alt = float(msg.alt)
        elif frame in (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT):
            alt = float(msg.alt) + self.spawn.alt_m  # flat terrain at the spawn point
        else:
            self.count("unsupported_frames")
            if self.flavour.name == "px4":
                return self._statustext(mavlink.MAV_SEVERITY_CRITICAL,
                                        f"SET_POSITION_TARGET_GLOBAL_INT coordinate frame {frame} unsupported")
            if isinstance(self.ap, ArduPilotAutopilot):
                self.ap.stop(self.t_s)
            return []
        if (mask & 0b111) != 0b111:
            ned = self.vehicle_frame.ned_from_geodetic(Geodetic(msg.lat_int * 1e-7, msg.lon_int * 1e-7, alt))
            pos = _vec(ned[0], ned[1], ned[2])
        return self._setpoint(frame, mask, pos, msg, global_frame=True)

    def _setpoint(self, frame: int, mask: int, pos: tuple[float, float, float], msg: mavlink.MAVLink_message, *,
                  global_frame: bool) -> list[Outgoing]:
        vel = _vec(msg.vx, msg.vy, msg.vz)
        acc = _vec(msg.afx, msg.afy, msg.afz)
        body = self.ap.body
        if self.flavour.name == "px4":
            sp = decode_px4(self.t_s, frame, mask, pos, vel, acc, msg.yaw, msg.yaw_rate, heading_rad=body.yaw_rad,
                            global_frame=global_frame)
        else:
            sp = decode_ardupilot(self.t_s, frame, mask, pos, vel, acc, msg.yaw, msg.yaw_rate,
                                  heading_rad=body.yaw_rad, position_ned=body.position_ned, global_frame=global_frame)
        if isinstance(sp, Refused):
            self.count("refused_setpoints")
            if sp.stop and isinstance(self.ap, ArduPilotAutopilot):
                self.ap.stop(self.t_s)
            return [] if sp.text is None else self._statustext(mavlink.MAV_SEVERITY_CRITICAL, sp.text)
        self.ap.setpoint(sp)
        return []

    def queue(self, out: list[Outgoing]) -> None:
        """Messages to send with the next ``advance_to`` (from the runtime API)."""
        self._pending.extend(out)


def _int(x: float) -> int:
    """A command parameter as an integer; NaN (MAVSDK's 'unused') and infinities are 0."""
    return int(x) if math.isfinite(x) and abs(x) < 2**31 else 0


_HANDLERS: dict[str, Callable[[SimCore, mavlink.MAVLink_message, tuple[int, int]], list[Outgoing]]] = {
    "HEARTBEAT": SimCore._on_heartbeat,
    "COMMAND_LONG": SimCore._on_command,
    "COMMAND_INT": SimCore._on_command,
    "SET_MODE": SimCore._on_set_mode,
    "TIMESYNC": SimCore._on_timesync,
    "REQUEST_DATA_STREAM": SimCore._on_request_data_stream,
    "PARAM_REQUEST_LIST": SimCore._on_param_request_list,
    "PARAM_REQUEST_READ": SimCore._on_param_request_read,
    "PARAM_SET": SimCore._on_param_set,
    "MISSION_REQUEST_LIST": SimCore._on_mission_request_list,
    "MISSION_COUNT": SimCore._on_mission_count,
    "MISSION_CLEAR_ALL": SimCore._on_mission_clear_all,
    "SET_POSITION_TARGET_LOCAL_NED": SimCore._on_position_target_local,
    "SET_POSITION_TARGET_GLOBAL_INT": SimCore._on_position_target_global,
}
