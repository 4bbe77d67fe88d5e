"""Hostile MAVLink input to the companion: random bytes, absurd values, time jumps and floods.

Property tests (hypothesis) over the receive path and the state it feeds: the link's parser
(:class:`MavConnection` over :class:`MemoryTransport`), the runtime's telemetry handlers
(clock sync and :meth:`TelemetryView.measured_state`, bearings -> :class:`JammerTracker`, SENSOR_LINK bits),
the tracker and the vehicle clock on their own, and the setpoint streamer + guard. Nothing may
raise, and no SET_POSITION_TARGET_LOCAL_NED may leave with a position the guard refuses
(checked by mapping every sent message back to the mission frame).
"""

from __future__ import annotations

import asyncio
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from companion.estimation.tracker import JammerTracker
from companion.link.connection import MavConnection
from companion.link.transport import MemoryTransport
from companion.runtime.clock import VehicleClock
from companion.runtime.guard import SetpointGuard
from companion.runtime.jammers import JammerService
from companion.runtime.origin import wait_origin
from companion.runtime.phases import EventLog
from companion.runtime.sensors import SensorService
from companion.runtime.setpoints import HoldSource, SetpointStreamer
from companion.runtime.telemetry_view import TelemetryView
from uavdc.dialect import uavdc as mavlink
from uavdc.errors import VehicleError
from uavdc.frames import FrameMap, Geodetic, LocalFrame
from uavdc.mission import load_mission

ROOT = Path(__file__).resolve().parents[2]
MISSION = load_mission(ROOT / "missions" / "paper-static-jamming.json")
GUARD = SetpointGuard.from_mission(MISSION)
HOME = Geodetic(MISSION.home.lat_deg, MISSION.home.lon_deg, MISSION.home.alt_m)
U32 = 2**32 - 1


def _fast(n: int) -> settings:
    """n examples, no per-example deadline (the machine is shared), reproducible."""
    return settings(max_examples=n, deadline=None, suppress_health_check=[HealthCheck.too_slow], derandomize=True)


# Any float32 a frame can carry (NaN, ±inf, ±3.4e38, subnormals) and plausible ones, mixed.
wild_f32 = st.one_of(
    st.floats(width=32, allow_nan=True, allow_infinity=True),
    st.sampled_from([math.nan, math.inf, -math.inf, 3.4e38, -3.4e38, 1e-45, 0.0, -0.0]),
    st.floats(min_value=-1000.0, max_value=1000.0, width=32),
)
u8 = st.integers(0, 255)
u16 = st.integers(0, 2**16 - 1)
i16 = st.integers(-(2**15), 2**15 - 1)
i32 = st.integers(-(2**31), 2**31 - 1)
u32 = st.integers(0, U32)
u64 = st.integers(0, 2**64 - 1)
# time_boot_ms: from boot, around an hour, near the wrap; a sequence of these jumps back and forth.
boot_ms = st.one_of(u32, st.integers(0, 10_000), st.integers(3_600_000, 3_610_000), st.integers(U32 - 5000, U32))

AUTOPILOT, BEARING_SENSOR, RADIO = (1, 1), (1, 158), (1, 159)


def _vehicle_frame() -> FrameMap:
    origin = LocalFrame(HOME).geodetic_from_mission([MISSION.start[0], MISSION.start[1], 0.0])
    return FrameMap.between(HOME, origin)


FRAME = _vehicle_frame()


class Peer:
    """A party on the memory link speaking as (system, component); packs whatever it is given."""

    def __init__(self, end: MemoryTransport) -> None:
        self.end = end
        self.mavs: dict[tuple[int, int], Any] = {}

    def pack(self, src: tuple[int, int], msg: Any) -> bytes:
        mav = self.mavs.setdefault(src, mavlink.MAVLink(None, srcSystem=src[0], srcComponent=src[1]))
        data = bytes(msg.pack(mav, force_mavlink1=False))
        mav.seq = (mav.seq + 1) % 256
        return data


def _msg(kind: str, v: tuple[Any, ...]) -> tuple[tuple[int, int], Any]:
    """A (source, message) from drawn values; encoders only build objects, packing happens later."""
    m = mavlink.MAVLink(None)
    if kind == "lpos":
        return AUTOPILOT, m.local_position_ned_encode(*v)
    if kind == "gpos":
        return AUTOPILOT, m.global_position_int_encode(*v)
    if kind == "att":
        return AUTOPILOT, m.attitude_encode(*v)
    if kind == "bearing":
        return BEARING_SENSOR, m.jammer_bearing_encode(*v)
    return RADIO, m.sensor_link_encode(*v)


hostile_message = st.one_of(
    st.tuples(st.just("lpos"), st.tuples(boot_ms, *[wild_f32] * 6)),
    st.tuples(st.just("gpos"), st.tuples(boot_ms, i32, i32, i32, i32, i16, i16, i16, u16)),
    st.tuples(st.just("att"), st.tuples(boot_ms, *[wild_f32] * 6)),
    st.tuples(
        st.just("bearing"),
        st.tuples(
            u64,
            st.one_of(u8, st.integers(0, 3)),
            st.one_of(wild_f32, st.floats(-1e4, 1e4, width=32)),
            wild_f32,
            wild_f32,
            wild_f32,
        ),
    ),
    st.tuples(st.just("sensor"), st.tuples(u64, st.one_of(u8, st.integers(0, 2)), wild_f32, wild_f32, u32, u32)),
)
# A burst: one message, repeated (a flood at whatever rate the link delivers).
burst = st.tuples(hostile_message, st.integers(1, 40))


async def _settle(conn: MavConnection, theirs: MemoryTransport, peer: Peer) -> None:
    """Wait until everything sent so far was received and the handlers have had their turn."""
    mark = mavlink.MAVLink(None).heartbeat_encode(mavlink.MAV_TYPE_GCS, 8, 0, 0, 4)
    beats = conn.messages("HEARTBEAT", system=250)
    await theirs.send(peer.pack((250, 190), mark))
    await beats.next_received(timeout_s=5)
    beats.close()
    for _ in range(20):
        await asyncio.sleep(0)


async def _drive_handlers(bursts: list[tuple[tuple[str, tuple[Any, ...]], int]]) -> dict[str, Any]:
    ours, theirs = MemoryTransport.pair()
    peer = Peer(theirs)
    clock = VehicleClock()
    sensors = SensorService(MISSION, EventLog(clock.now))
    async with MavConnection([ours], system_id=1, heartbeat_period_s=60, queue_len=64) as conn:
        view = TelemetryView(conn, clock, system=1, timeout_s=1.5)
        view.frame_map = FRAME
        jammers = JammerService(MISSION, view, clock.now)
        tasks = [asyncio.create_task(coro) for coro in (view.run_clock_sync(), jammers.run(conn, clock.wall_s),
                                                        sensors.run(conn, clock.wall_s))]
        await asyncio.sleep(0)  # let the loops subscribe before anything arrives
        history: list[np.ndarray] = []
        for (kind, values), repeat in bursts:
            src, msg = _msg(kind, values)
            for _ in range(repeat):
                await theirs.send(peer.pack(src, msg))
            await _settle(conn, theirs, peer)
            history.append(sensors.bits_received.copy())
            state = view.measured_state()
            assert state is None or (np.all(np.isfinite(state.p)) and np.all(np.isfinite(state.v)))
            assert math.isfinite(clock.now())
        alive = [not t.done() for t in tasks]
        for t in tasks:
            t.cancel()
        errors = [t.exception() for t in tasks if t.done() and not t.cancelled()]
        return {
            "alive": alive,
            "errors": errors,
            "history": history,
            "tracker": jammers.tracker,
            "clock": clock,
            "counters": conn.counters,
        }


@_fast(1000)
@given(st.lists(burst, min_size=1, max_size=6))
def test_absurd_frames_never_break_the_runtime_handlers(bursts: list[Any]) -> None:
    out = asyncio.run(_drive_handlers(bursts))
    assert out["errors"] == [] and all(out["alive"])
    bits = np.array(out["history"])
    assert np.all(np.isfinite(bits)) and np.all(bits >= 0) and np.all(bits <= 2.0**32)
    assert np.all(np.diff(bits, axis=0) >= 0)  # received bits never go backwards
    for est in out["tracker"].estimates(out["clock"].now()):
        assert np.all(np.isfinite(est.position)) and math.isfinite(est.radius_m)
    assert out["counters"].rx_messages >= sum(n for _, n in bursts)


@_fast(1500)
@given(st.lists(st.binary(max_size=300), max_size=6), st.booleans(), st.integers(0, 5))
def test_random_bytes_never_raise_and_never_hide_a_good_frame(noise: list[bytes], framed: bool, at: int) -> None:
    async def run() -> tuple[int, Any]:
        ours, theirs = MemoryTransport.pair(framed=framed)
        peer = Peer(theirs)
        async with MavConnection([ours], system_id=1, heartbeat_period_s=60) as conn:
            links = conn.messages("SENSOR_LINK", system=1, component=159, queue_len=1000)
            for i, chunk in enumerate(noise):
                if i == at:
                    _, msg = _msg("sensor", (1, 0, 1.0, 1.0, 5, 10))
                    await theirs.send(peer.pack(RADIO, msg))
                await theirs.send(chunk)
            # A good frame after the noise, alone in its datagram. On a stream, a garbage header may
            # swallow up to a maximal frame (280 bytes) per resync, so the sender repeats itself.
            _, last = _msg("sensor", (2, 1, 1.0, 1.0, 7, 10))
            for _ in range(1 if framed else 40):
                await theirs.send(peer.pack(RADIO, last))
            got = (await links.next_received(timeout_s=5)).msg
            while got.sensor_id != 1:
                got = (await links.next_received(timeout_s=5)).msg
            return got.bits_received, conn.counters

    bits, counters = asyncio.run(run())
    assert bits == 7
    assert counters.rx_messages >= 1


@_fast(1000)
@given(
    st.lists(
        st.tuples(
            st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.floats(0.0, 1e4)),
            st.one_of(st.integers(-5, 300), st.just(True), st.none(), st.text(max_size=2)),
            st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.floats(-720.0, 720.0)),
            st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.floats(0.0, 10.0)),
            st.tuples(st.floats(allow_nan=True, allow_infinity=True), st.floats(-500, 500), st.floats(0, 200)),
            wild_f32,
            wild_f32,
        ),
        min_size=1,
        max_size=5,
    )
)
def test_tracker_takes_any_bearing_without_raising(rows: list[Any]) -> None:
    tracker = JammerTracker(MISSION)
    for t, jid, b, sd, veh, el, pw in rows:
        used = tracker.update_bearing(t, jid, b, sd, veh, elevation_deg=el, power_dbm=pw)
        assert isinstance(used, bool)
    counters = tracker.counters
    assert counters.received == len(rows)
    assert counters.accepted + counters.buffered <= len(rows)
    for est in tracker.estimates(1.0e4):
        assert np.all(np.isfinite(est.position)) and np.all(np.isfinite(est.cov))


@_fast(1000)
@given(st.lists(st.tuples(boot_ms, st.floats(0.0, 7200.0)), min_size=1, max_size=6), st.sampled_from([1.0, 10.0]))
def test_vehicle_clock_survives_time_jumps(stamps: list[tuple[int, float]], scale: float) -> None:
    mono = [0.0]
    clock = VehicleClock(time_scale=scale, monotonic=lambda: mono[0])
    for stamp, step_s in stamps:
        mono[0] += step_s
        clock.observe_boot_ms(stamp)
        now = clock.now()
        assert math.isfinite(now)
        # Right after a stamp the clock is never behind it (it keeps the fastest-travelled offset),
        # and never ahead of it by more than the resync threshold.
        assert now >= stamp / 1000.0 - 1e-6
        assert now - stamp / 1000.0 <= 5.0 * scale + 1e-6
        assert clock.boot_ms() >= 0


def _run_now(coro: Any) -> None:
    """Run a coroutine that never waits (the sink does not block) without an event loop's overhead."""
    with pytest.raises(StopIteration):
        coro.send(None)


class GarbageSource:
    """A setpoint source returning drawn (p, v, a) triples, or raising."""

    def __init__(self, rows: list[Any], near_ground_ok: bool) -> None:
        self.rows = rows
        self.i = 0
        self.near_ground_ok = near_ground_ok

    def at(self, t_s: float) -> Any:
        row = self.rows[self.i % len(self.rows)]
        self.i += 1
        if row is None:
            raise ZeroDivisionError("broken source")
        return row


class Sink:
    def __init__(self) -> None:
        self.mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=191)
        self.sent: list[Any] = []

    async def send(self, msg: Any) -> None:
        # Through the wire format, as the vehicle would see it (float32 rounding included).
        self.sent.extend(self.mav.parse_buffer(bytes(msg.pack(self.mav))) or [])


def _check_sent(sink: Sink, frame: FrameMap, near_ground_ok: bool) -> None:
    for msg in sink.sent:
        assert msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED"
        ned = [msg.x, msg.y, msg.z]
        assert all(math.isfinite(x) for x in (*ned, msg.vx, msg.vy, msg.vz, msg.afx, msg.afy, msg.afz, msg.yaw))
        p = frame.mission_from_ned(ned)
        v = frame.mission_vector_from_ned([msg.vx, msg.vy, msg.vz])
        a = frame.mission_vector_from_ned([msg.afx, msg.afy, msg.afz])
        # float32 on the wire: allow its rounding at the guard's edges.
        assert GUARD.violation(
            tuple(p), tuple(v * 0.999), tuple(a * 0.999), near_ground_ok=near_ground_ok
        ) is None or _near_edge(p)


def _near_edge(p: np.ndarray) -> bool:
    nudged = [GUARD.violation(tuple(p + d)) is None for d in np.eye(3) * 0.01] + [
        GUARD.violation(tuple(p - d)) is None for d in np.eye(3) * 0.01
    ]
    return any(nudged)


coord = st.one_of(wild_f32, st.floats(-300.0, 800.0), st.floats(allow_nan=True, allow_infinity=True))
vec3 = st.tuples(coord, coord, coord)
small3 = st.tuples(*[st.floats(-30.0, 30.0)] * 3)
setpoint_row = st.one_of(
    st.none(),
    st.tuples(vec3, small3, small3),
    st.tuples(st.tuples(st.floats(-300, 800), st.floats(-300, 300), st.floats(-5, 220)), vec3, vec3),
)


@_fast(800)
@given(st.lists(setpoint_row, min_size=1, max_size=10), st.booleans(), st.booleans())
def test_streamer_never_sends_a_setpoint_outside_the_guard(rows: list[Any], ground_ok: bool, safe_first: bool) -> None:
    sink = Sink()
    t = [0.0]
    streamer = SetpointStreamer(
        sink, (1, 1), GUARD, FRAME, clock=lambda: t[0], boot_ms=lambda: int(t[0] * 1e3), rate_hz=50.0
    )
    streamer.enabled = True
    if safe_first:
        streamer.set_source(HoldSource((250.0, 0.0, 30.0)))
    source = GarbageSource(rows, ground_ok)

    async def ticks() -> None:
        if safe_first:
            await streamer._tick(0.0)
        streamer.set_source(source)
        for i in range(len(rows)):
            t[0] += 0.02
            if streamer.source is None:
                streamer.set_source(source)
            await streamer._tick(0.02 * (i + 1))

    _run_now(ticks())
    assert streamer.sent + streamer.refused >= len(rows)
    _check_sent(sink, FRAME, ground_ok)


def test_streamer_sends_nothing_through_a_poisoned_frame_map() -> None:
    # A vehicle origin with a NaN in it (a hostile HOME_POSITION) gives a NaN map: safe mission
    # points would leave as NaN NED setpoints.
    poisoned = FrameMap.between(HOME, Geodetic(math.nan, HOME.lon_deg, HOME.alt_m))
    sink = Sink()
    reasons: list[str] = []
    streamer = SetpointStreamer(
        sink, (1, 1), GUARD, poisoned, clock=lambda: 0.0, boot_ms=lambda: 0, rate_hz=50.0, on_guard=reasons.append
    )
    streamer.enabled = True
    streamer.set_source(HoldSource((250.0, 0.0, 30.0)))
    asyncio.run(streamer._tick(0.0))
    assert sink.sent == []
    assert streamer.refused == 1 and reasons and "vehicle frame" in reasons[0]


@pytest.mark.parametrize(
    ("name", "values"),
    [
        ("GPS_GLOBAL_ORIGIN", (2**31 - 1, 85_455_940, 488_000, 0)),  # latitude 214.7 deg
        ("GPS_GLOBAL_ORIGIN", (473_977_420, -(2**31), 488_000, 0)),  # longitude -214.7 deg
        ("HOME_POSITION", (473_977_420, 85_455_940, 488_000, math.nan, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0, 0, 0, 0)),
        ("HOME_POSITION", (473_977_420, 85_455_940, 488_000, 0.0, math.inf, 0.0, [1.0, 0.0, 0.0, 0.0], 0, 0, 0, 0)),
    ],
)
async def test_an_absurd_vehicle_origin_is_not_taken(name: str, values: tuple[Any, ...]) -> None:
    ours, theirs = MemoryTransport.pair()
    peer = Peer(theirs)
    m = mavlink.MAVLink(None)
    bad = m.gps_global_origin_encode(*values) if name == "GPS_GLOBAL_ORIGIN" else m.home_position_encode(*values)
    async with asyncio.timeout(10), MavConnection([ours], system_id=1, heartbeat_period_s=60) as conn:
        view = TelemetryView(conn, VehicleClock(), system=1, timeout_s=1.5)
        await theirs.send(peer.pack(AUTOPILOT, bad))
        await conn.next(name, timeout_s=5)
        with pytest.raises(VehicleError, match="no GPS_GLOBAL_ORIGIN"):
            await wait_origin(conn, view, (1, 1), 0.3)
        good = m.gps_global_origin_encode(473_977_420, 85_455_940, 488_000, 0)
        await theirs.send(peer.pack(AUTOPILOT, good))
        await conn.next("GPS_GLOBAL_ORIGIN", timeout_s=5)
        origin = await wait_origin(conn, view, (1, 1), 0.3)
    assert origin.lat_deg == pytest.approx(47.397742) and origin.lon_deg == pytest.approx(8.545594)


def test_the_handlers_do_use_good_frames() -> None:
    # The property above is not vacuous: valid frames reach the tracker, the bits and the clock.
    start_ned = FRAME.ned_from_mission([250.0, 0.0, 30.0])
    bursts = [
        (("lpos", (123_000, *map(float, start_ned), 0.0, 0.0, 0.0)), 1),
        (("bearing", (1, 0, 45.0, math.nan, 2.0, math.nan)), 1),
        (("sensor", (1, 0, 10.0, 5000.0, 4321, 200_000)), 1),
    ]
    out = asyncio.run(_drive_handlers(bursts))
    assert out["errors"] == [] and all(out["alive"])
    assert out["tracker"].counters.received == 1
    assert out["history"][-1][0] == 4321
    assert out["clock"].now() >= 123.0


def test_a_flood_is_bounded_and_does_not_stop_the_handlers() -> None:
    # 10,000 bearings and sensor reports at once (a 10 kHz flood for a second): the handlers keep up
    # or drop the oldest, the tracker rate-limits, and a good report after the flood still counts.
    start_ned = FRAME.ned_from_mission([250.0, 0.0, 30.0])
    flood = [
        (("lpos", (1_000, *map(float, start_ned), 0.0, 0.0, 0.0)), 1),
        (("bearing", (1, 0, 45.0, math.nan, 2.0, math.nan)), 5_000),
        (("sensor", (1, 0, 10.0, 5000.0, 100, 200_000)), 5_000),
        (("sensor", (1, 0, 10.0, 5000.0, 777, 200_000)), 1),
    ]
    out = asyncio.run(_drive_handlers(flood))
    assert out["errors"] == [] and all(out["alive"])
    tracker = out["tracker"].counters
    assert 1 <= tracker.received <= 5_000 and tracker.accepted + tracker.buffered <= tracker.received
    assert tracker.accepted < 100  # duplicates at one instant are not 5,000 independent bearings
    assert out["history"][-1][0] == 777
    # The receive buffer sheds what the loop cannot take (like a full UDP socket), never the link.
    assert 3 <= out["counters"].rx_messages <= 10_002
