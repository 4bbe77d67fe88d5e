"""Payloads-only mode: radio channel and bearing sensor driven by a real autopilot's position.

Connects to the autopilot at ``vehicle_url`` — any link URL (:mod:`sitl.link`: ``udpout:``,
``udpin:``/``udp:``, ``tcp:`` as ArduPilot SITL's serial0 on 5760, ``tcpin:``, serial) — as a
MAVLink client that sends heartbeats, reads GLOBAL_POSITION_INT, and serves SENSOR_LINK
(component 159) and JAMMER_BEARING (158) on its own UDP endpoint to whoever sends to it.

ArduPilot sends no position until asked (its SRn_* rates default to 0), so this mode asks for
the position stream it needs: ``MAV_CMD_SET_MESSAGE_INTERVAL`` for GLOBAL_POSITION_INT at
:attr:`PayloadsOnly.position_hz`, with ``REQUEST_DATA_STREAM`` (POSITION) as the fallback when
the command is refused or unanswered. It checks that the positions arrive at that rate and asks
again when they do not, and after the autopilot reboots (``time_boot_ms`` going backwards, or its
HEARTBEAT silent for three of its usual intervals and back: a rebooted ArduPilot sends nothing else).

Jammer time is the autopilot's boot time since the first position received (continued across an
autopilot reboot), so jammers start moving when this starts and follow the autopilot's clock (also
a sped-up SITL's); messages are stamped with the autopilot's boot time. Payload messages go out
as positions arrive, so their rates are capped by the position rate (hence twice the fastest
payload rate is asked for).
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import socket
import time
from collections import deque
from typing import Any

import numpy as np

from sitl.core import SYSTEM_ID
from sitl.link import Link, LinkUrl, Scheme, open_link, parse_link_url
from sitl.payloads import BEARING_COMPONENT, Outgoing, Payloads, payload_heartbeat
from sitl.wire import DatagramParser, Packer, StreamParser
from uavdc.dialect import uavdc as mavlink
from uavdc.errors import UsageError
from uavdc.frames import Geodetic, LocalFrame
from uavdc.mission import Mission

__all__ = ["PayloadsOnly", "parse_udp_url"]

Address = tuple[str, int]
M = mavlink
REQUEST_TIMEOUT_S = 1.0  # wall s to wait for the COMMAND_ACK of a stream request
CHECK_PERIOD_S = 1.0  # wall s between checks that the positions arrive
RATE_WINDOW_S = 2.0  # autopilot s over which the position rate is measured
RATE_OK_FRACTION = 0.7  # a rate below this fraction of the one asked for is asked for again
REBOOT_JUMP_MS = 1000  # time_boot_ms this far backwards is a reboot
HEARTBEAT_GAPS = 3.0  # this many usual heartbeat intervals of silence: when it is back, it may have rebooted
MIN_HEARTBEAT_GAP_S = 0.3  # wall s (the intervals are wall time: a sped-up SITL beats faster)


def parse_udp_url(url: str) -> tuple[str, Address]:
    """'udpout:H:P' -> ('out', (H, P)); 'udpin:H:P' / 'udp:H:P' -> ('in', (H, P)) (the ``--listen`` form)."""
    parsed = parse_link_url(url)
    if parsed.scheme not in (Scheme.UDPIN, Scheme.UDPOUT):
        raise UsageError(f"{url!r}: expected udpin:HOST:PORT, udp:HOST:PORT or udpout:HOST:PORT")
    return ("out" if parsed.scheme is Scheme.UDPOUT else "in", parsed.address)


class _Proto(asyncio.DatagramProtocol):
    def __init__(self, on_data: Any) -> None:
        self.on_data = on_data

    def datagram_received(self, data: bytes, addr: Any) -> None:
        self.on_data(data, (str(addr[0]), int(addr[1])))


class PayloadsOnly:
    """Async context manager: follows the vehicle at ``vehicle_url``, serves payloads on ``listen``."""

    def __init__(self, mission: Mission, *, vehicle_url: str, listen: Address, seed: int | None = None,
                 exact_bearings: bool = False) -> None:  # fmt: skip
        self.mission = mission
        self.vehicle_url: LinkUrl = parse_link_url(vehicle_url)
        self.listen = listen
        sim = mission.sim
        ss = np.random.SeedSequence((sim.seed if sim is not None else 0) if seed is None else seed)
        radio_ss, bearing_ss = ss.spawn(2)
        self.payloads = Payloads(mission, np.random.default_rng(radio_ss), np.random.default_rng(bearing_ss),
                                 exact_bearings=exact_bearings)
        self.position_hz = 2.0 * max(self.payloads.link_hz, self.payloads.fastest_bearing_hz, 5.0)
        home = mission.home
        self.home_frame = LocalFrame(Geodetic(home.lat_deg, home.lon_deg, home.alt_m))
        self.counters: dict[str, int] = {}
        self.peers: list[Address] = []
        self.position_xyh: np.ndarray | None = None
        self.t_s = 0.0
        self.autopilot: tuple[int, int] | None = None  # (system, MAV_AUTOPILOT) once its heartbeat is heard
        self._t0_ms: int | None = None
        self._last_boot_ms: int | None = None
        self._stamps: deque[int] = deque(maxlen=256)  # time_boot_ms of recent positions
        self._acks: dict[int, asyncio.Future[int]] = {}
        self._need_request = asyncio.Event()
        self._last_rx_wall = -math.inf
        self._requested_wall = -math.inf
        self._heartbeat_wall = -math.inf
        self._heartbeat_intervals: deque[float] = deque(maxlen=5)
        self._parser_vehicle: DatagramParser | StreamParser | None = None
        self._serve_parser = DatagramParser()
        self._packers = {c: Packer(SYSTEM_ID, c) for c in self.payloads.components}
        # To the autopilot this is a component of the vehicle's own system (the bearing payload).
        self._client_packer = Packer(SYSTEM_ID, BEARING_COMPONENT)
        self._vehicle: Link | None = None
        self._serve_tx: asyncio.DatagramTransport | None = None
        self._tasks: list[asyncio.Task[None]] = []

    def _count(self, name: str) -> None:
        self.counters[name] = self.counters.get(name, 0) + 1

    async def __aenter__(self) -> PayloadsOnly:
        loop = asyncio.get_running_loop()
        self._vehicle = await open_link(self.vehicle_url, self._from_vehicle)
        self._parser_vehicle = DatagramParser() if self._vehicle.framed else StreamParser()
        if self.vehicle_url.scheme in (Scheme.UDPIN, Scheme.UDPOUT):
            transport = getattr(self._vehicle, "transport", None)
            if transport is not None:
                with contextlib.suppress(OSError):  # the autopilot's telemetry comes in bursts
                    transport.get_extra_info("socket").setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
        self._serve_tx, _ = await loop.create_datagram_endpoint(
            lambda: _Proto(self._from_client), local_addr=self.listen
        )
        self._tasks = [asyncio.create_task(self._heartbeats(), name="payloads-heartbeat"),
                       asyncio.create_task(self._keep_position_stream(), name="payloads-position-stream")]
        return self

    async def __aexit__(self, *exc: object) -> None:
        for task in self._tasks:
            task.cancel()
        for task in self._tasks:
            with contextlib.suppress(asyncio.CancelledError):
                await task
        if self._vehicle is not None:
            self._vehicle.close()
        if self._serve_tx is not None:
            self._serve_tx.close()

    @property
    def first_time_boot_ms(self) -> int | None:
        """The autopilot's time_boot_ms when payload time started (None before the first position)."""
        return self._t0_ms

    @property
    def port(self) -> int:
        assert self._serve_tx is not None
        return int(self._serve_tx.get_extra_info("sockname")[1])

    # -- to the vehicle ----------------------------------------------------------------------------

    def _to_vehicle(self, msg: mavlink.MAVLink_message) -> None:
        if self._vehicle is not None:
            self._vehicle.send(self._client_packer.pack(msg))

    async def _heartbeats(self) -> None:
        while True:
            hb = payload_heartbeat()
            self._to_vehicle(hb)  # a GCS-like client: an autopilot on udpin/tcp answers once it hears us
            self._send(self.payloads.heartbeats())
            await asyncio.sleep(1.0)

    async def _command(self, system: int, command: int, *params: float) -> int | None:
        """COMMAND_LONG to the autopilot; its MAV_RESULT, or None when no ack came."""
        p = [*params, *([0.0] * (7 - len(params)))]
        fut: asyncio.Future[int] = asyncio.get_running_loop().create_future()
        self._acks[command] = fut
        try:
            for attempt in range(3):
                self._to_vehicle(M.MAVLink_command_long_message(system, M.MAV_COMP_ID_AUTOPILOT1, command, attempt,
                                                                *p))
                # asyncio.timeout, not wait_for: Python 3.11's wait_for may return the ack and swallow a
                # cancellation that came with it (gh-86296), and __aexit__ then waited for this task forever.
                with contextlib.suppress(TimeoutError):
                    async with asyncio.timeout(REQUEST_TIMEOUT_S):
                        return await asyncio.shield(fut)
            return None
        finally:
            self._acks.pop(command, None)

    def position_rate_hz(self) -> float | None:
        """GLOBAL_POSITION_INT rate over the last RATE_WINDOW_S of autopilot time (None: too few)."""
        if len(self._stamps) < 3:
            return None
        last = self._stamps[-1]
        recent = [s for s in self._stamps if last - s <= RATE_WINDOW_S * 1000]
        span_s = (recent[-1] - recent[0]) / 1000.0
        return None if span_s <= 0 else (len(recent) - 1) / span_s

    async def _request_position(self, system: int) -> None:
        interval_us = 1e6 / self.position_hz
        # Counted when asked, not when acknowledged: the autopilot streams as soon as it has the command,
        # before its COMMAND_ACK is back.
        self._count("position_requests")
        result = await self._command(system, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
                                     interval_us)
        if result != M.MAV_RESULT_ACCEPTED:
            # Older ArduPilot: the stream group instead (PX4 ignores it).
            self._to_vehicle(M.MAVLink_request_data_stream_message(system, M.MAV_COMP_ID_AUTOPILOT1,
                                                                   M.MAV_DATA_STREAM_POSITION,
                                                                   math.ceil(self.position_hz), 1))
            self._count("position_stream_fallbacks")

    def _heartbeat_gap_s(self) -> float:
        if not self._heartbeat_intervals:
            return max(MIN_HEARTBEAT_GAP_S, 2.0)
        usual = sorted(self._heartbeat_intervals)[len(self._heartbeat_intervals) // 2]
        return max(MIN_HEARTBEAT_GAP_S, HEARTBEAT_GAPS * usual)

    def position_ok(self) -> bool:
        """The positions arrive (within the last checks) at no less than RATE_OK_FRACTION of the rate asked for."""
        now = time.monotonic()
        if now - self._last_rx_wall > 3.0 * CHECK_PERIOD_S:
            return False
        rate = self.position_rate_hz()
        if rate is None:
            return now - self._requested_wall < 3.0 * CHECK_PERIOD_S  # a fresh request: not judged yet
        return rate >= RATE_OK_FRACTION * self.position_hz

    async def _keep_position_stream(self) -> None:
        """Ask for the positions, check they come at the rate asked for, ask again when not (or after a reboot)."""
        while True:
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(CHECK_PERIOD_S):
                    await self._need_request.wait()
            if self.autopilot is None or time.monotonic() - self._heartbeat_wall > self._heartbeat_gap_s():
                continue  # not heard (yet, or rebooting): its HEARTBEAT coming back triggers the request
            if self._need_request.is_set() or not self.position_ok():
                self._need_request.clear()
                self._stamps.clear()  # judge the new rate on new positions only
                self._requested_wall = time.monotonic()
                await self._request_position(self.autopilot[0])

    def _from_vehicle(self, data: bytes) -> None:
        assert self._parser_vehicle is not None
        for msg in self._parser_vehicle.parse(data).messages:
            kind = msg.get_type()
            if kind == "HEARTBEAT" and msg.get_srcComponent() == M.MAV_COMP_ID_AUTOPILOT1 and \
                    msg.autopilot != M.MAV_AUTOPILOT_INVALID:
                now = time.monotonic()
                gap = now - self._heartbeat_wall
                if self.autopilot is None or gap > self._heartbeat_gap_s():
                    if self.autopilot is not None:
                        self._count("autopilot_silences")
                    self._need_request.set()  # first heard, or back after a silence (a reboot?)
                elif math.isfinite(gap):
                    self._heartbeat_intervals.append(gap)
                self._heartbeat_wall = now
                self.autopilot = (msg.get_srcSystem(), int(msg.autopilot))
            elif kind == "COMMAND_ACK":
                fut = self._acks.get(int(msg.command))
                if fut is not None and not fut.done() and int(msg.result) != M.MAV_RESULT_IN_PROGRESS:
                    fut.set_result(int(msg.result))
            elif kind == "GLOBAL_POSITION_INT" and msg.get_srcComponent() == M.MAV_COMP_ID_AUTOPILOT1:
                self._on_position(msg)

    def _on_position(self, msg: mavlink.MAVLink_message) -> None:
        self._count("rx_position")
        boot_ms = int(msg.time_boot_ms)
        self._last_rx_wall = time.monotonic()
        if self._last_boot_ms is not None and boot_ms < self._last_boot_ms - REBOOT_JUMP_MS:
            # The autopilot rebooted: its stream requests are gone; payload time continues.
            self._count("autopilot_reboots")
            self._stamps.clear()
            self._t0_ms = boot_ms - round(self.t_s * 1000.0)
            self._need_request.set()
        self._last_boot_ms = boot_ms
        self._stamps.append(boot_ms)
        if self._t0_ms is None:
            self._t0_ms = boot_ms
        self.t_s = (boot_ms - self._t0_ms) / 1000.0
        g = Geodetic(msg.lat * 1e-7, msg.lon * 1e-7, msg.alt / 1000.0)
        self.position_xyh = self.home_frame.mission_from_geodetic(g)
        # Stamped with the autopilot's boot time, so the companion can line them up with its telemetry.
        self._send(self.payloads.due(self.t_s, self.position_xyh, time_usec=boot_ms * 1000))

    # -- to the companion ----------------------------------------------------------------------------

    def _from_client(self, data: bytes, addr: Address) -> None:
        if self._serve_parser.parse(data).messages and addr not in self.peers and len(self.peers) < 16:
            self.peers.append(addr)

    def _send(self, out: list[Outgoing]) -> None:
        if self._serve_tx is None:
            return
        for o in out:
            buf = self._packers[o.component].pack(o.msg)
            for peer in self.peers:
                self._serve_tx.sendto(buf, peer)
