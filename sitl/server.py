"""The SITL's endpoints: a UDP port and/or a TCP port that talk MAVLink with whoever connects.

Like PX4 SITL's 14540 port (what ``udpout:`` clients expect): every address
that sends a valid MAVLink frame becomes a peer, and all telemetry goes to all
peers. Like ArduPilot SITL's serial0 (``tcp:127.0.0.1:5760``), ``tcp_listen`` accepts
TCP clients; each is a peer too. In-process use::

    async with Sitl(mission, listen=("127.0.0.1", 0), speedup=5.0) as sitl:
        port = sitl.port
        ...
        sitl.truth.position_xyh

The loop runs the fixed-step :class:`~sitl.core.SimCore` to the clock's
simulated time; faults (:mod:`sitl.faults`) apply per datagram and direction.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import heapq
import itertools
import socket
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from sitl.clock import Clock, RealClock, VirtualClock
from sitl.core import AUTOPILOT_COMPONENT, SYSTEM_ID, SimCore, Truth
from sitl.faults import FaultInjector
from sitl.payloads import Outgoing
from sitl.wire import DatagramParser, Packer, ParseResult, StreamParser
from uavdc.dialect import uavdc as mavlink
from uavdc.mission import Faults, Mission
from uavdc.signing import UNSIGNED_OK, signing_timestamp

__all__ = ["Sitl"]

Address = tuple[str, int]
# The loop wakes at least this often in wall time and catches up in fixed steps.
_MIN_WALL_TICK_S = 0.002
# Simulated seconds the simulation may lag its clock before datagrams count as received during a stall of this
# process (see Sitl._replay_backlog); a normal tick lags by a physics step or two.
BACKLOG_AFTER_S = 0.1
# A stall of this process longer than PAUSE_AFTER_WALL_S of wall time (and twice BACKLOG_AFTER_S of simulated
# time), over which its peers sent less than FROZEN_PEER_SHARE of what they had been sending, is a frozen host:
# the peers were stopped with us. The simulation then pauses for it rather than catching up (see Sitl._tick).
# The peers' rate is measured over the last RX_RATE_WINDOW_S simulated seconds of arrivals.
PAUSE_AFTER_WALL_S = 0.05
FROZEN_PEER_SHARE = 0.25
RX_RATE_WINDOW_S = 2.0
_MAX_PEERS = 16
_RCVBUF_BYTES = 4 * 1024 * 1024


class _Protocol(asyncio.DatagramProtocol):
    def __init__(self, owner: Sitl) -> None:
        self.owner = owner

    def datagram_received(self, data: bytes, addr: Any) -> None:
        self.owner._datagram(data, (str(addr[0]), int(addr[1])))

    def error_received(self, exc: Exception) -> None:
        self.owner._count("socket_errors")


class _TcpPeer:
    """One TCP client: its own stream parser (frames span reads) and writer."""

    def __init__(self, writer: asyncio.StreamWriter, signing: mavlink.MAVLinkSigning | None) -> None:
        self.writer = writer
        self.parser = StreamParser(signing)


class Sitl:
    """A simulated vehicle with its payloads on a UDP port and/or a TCP port (async context manager)."""

    def __init__(
        self,
        mission: Mission,
        *,
        listen: Address | None = ("127.0.0.1", 14540),
        tcp_listen: Address | None = None,
        speedup: float = 1.0,
        autopilot: str = "px4",
        seed: int | None = None,
        clock: Clock | None = None,
        faults: Faults | None = None,
        position_noise_m: float = 0.0,
        peers: list[Address] | None = None,
        payloads: bool = True,
        signing_key: bytes | None = None,
        exact_bearings: bool = False,
        params: Mapping[str, float] | None = None,
    ) -> None:
        if listen is None and tcp_listen is None:
            raise ValueError("a Sitl needs a UDP or a TCP address to listen on")
        self.mission = mission
        self.listen = listen
        self.tcp_listen = tcp_listen
        self.tcp_peers: list[_TcpPeer] = []
        self._tcp_server: asyncio.Server | None = None
        self.speedup = speedup
        self._own_clock = clock is None
        self.clock: Clock = clock if clock is not None else RealClock(speedup=speedup)
        # Heartbeats stay at >= 1 Hz in wall time even when the simulation runs slower than real time.
        self.core = SimCore(
            mission,
            autopilot=autopilot,
            seed=seed,
            heartbeat_period_s=min(1.0, speedup),
            position_noise_m=position_noise_m,
            payloads=payloads,
            exact_bearings=exact_bearings,
            params=params,
        )
        fault_cfg = faults if faults is not None else (mission.sim.faults if mission.sim is not None else Faults())
        self.faults = FaultInjector(fault_cfg, np.random.default_rng(self.core.fault_seed), lambda: self.core.t_s)
        self.core.gps_offset_source = self.faults.gps_offset_xyh
        self.counters: dict[str, int] = self.core.counters
        # Fixed peers get telemetry without sending first (like PX4 SITL's stream to a GCS on 14550).
        self.peers: list[Address] = list(peers or [])
        self._signing = _signing_state(signing_key) if signing_key is not None else None
        self._parser = DatagramParser(self._signing)
        self._ours = (0, AUTOPILOT_COMPONENT, *self.core.payloads.components)
        self._packers = {c: Packer(SYSTEM_ID, c, self._signing) for c in self._ours if c}
        self._transport: asyncio.DatagramTransport | None = None
        self._task: asyncio.Task[None] | None = None
        self._inbox: list[tuple[float, int, mavlink.MAVLink_message]] = []
        self._backlog: list[tuple[float, mavlink.MAVLink_message]] = []  # (latency, message) received while stalled
        self._arrivals: collections.deque[float] = collections.deque()  # simulated times of datagrams on time
        self._seq = itertools.count()
        self._entered = False
        self._stopped = asyncio.Event()
        self.on_message: Callable[[mavlink.MAVLink_message], None] | None = None

    # -- lifecycle ---------------------------------------------------------------------

    async def __aenter__(self) -> Sitl:
        if self._entered:
            raise RuntimeError("a Sitl can be started once")
        self._entered = True
        loop = asyncio.get_running_loop()
        if self.listen is not None:
            transport, _ = await loop.create_datagram_endpoint(lambda: _Protocol(self), local_addr=self.listen)
            self._transport = transport
            with contextlib.suppress(OSError):  # bursts (setpoint floods, hostile input) must not overflow the socket
                transport.get_extra_info("socket").setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, _RCVBUF_BYTES)
        if self.tcp_listen is not None:
            self._tcp_server = await asyncio.start_server(self._tcp_client, self.tcp_listen[0], self.tcp_listen[1])
        if self._own_clock:
            self.clock = RealClock(speedup=self.speedup)  # t = 0 at boot, not at construction
        self.core.unix_epoch_s = self.clock.unix_epoch_s() - self.clock.now_s()
        if self._signing is not None:
            self._signing.timestamp = signing_timestamp(self.clock.unix_epoch_s())
        self._task = asyncio.create_task(self._run(), name="sitl-loop")
        return self

    async def __aexit__(self, *exc: object) -> None:
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
        if self._transport is not None:
            self._transport.close()
        if self._tcp_server is not None:
            self._tcp_server.close()
        for peer in list(self.tcp_peers):
            peer.writer.close()
        self._stopped.set()

    @property
    def port(self) -> int:
        """The UDP port."""
        if self._transport is None:
            raise RuntimeError("not started, or no UDP port")
        return int(self._transport.get_extra_info("sockname")[1])

    @property
    def tcp_port(self) -> int:
        if self._tcp_server is None:
            raise RuntimeError("not started, or no TCP port")
        return int(self._tcp_server.sockets[0].getsockname()[1])

    async def _tcp_client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        peer = _TcpPeer(writer, self._signing)
        self.tcp_peers.append(peer)
        try:
            while chunk := await reader.read(65536):
                self._count("rx_tcp_chunks")
                self._receive(peer.parser.parse(chunk), None)
        except (ConnectionError, OSError):
            pass
        except asyncio.CancelledError:
            # Shutting down: end quietly (Python 3.11's start_server logs a handler that ends cancelled).
            return
        finally:
            self.tcp_peers.remove(peer)
            writer.close()

    # -- runtime API ---------------------------------------------------------------------

    @property
    def truth(self) -> Truth:
        return self.core.truth(self.counters)

    @property
    def t_s(self) -> float:
        return self.core.t_s

    def set_mode_external(self, mode_name: str) -> None:
        """Simulate a pilot switching mode (e.g. 'POSCTL', 'HOLD', 'LOITER')."""
        self.core.ap.set_mode_external(mode_name)

    def reboot(self) -> int:
        """Reboot the autopilot (as MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN); its MAV_RESULT."""
        return self.core.reboot()

    def block_telemetry(self, seconds: float) -> None:
        """No telemetry leaves the vehicle for ``seconds`` (simulated)."""
        self.faults.drop_down_for(seconds)

    def _check_alive(self) -> None:
        """Raise the loop's error instead of waiting forever on a simulation that stopped."""
        if self._task is None:
            raise RuntimeError("the SITL is not running (use it as an async context manager)")
        if self._task.done():
            exc = None if self._task.cancelled() else self._task.exception()
            raise RuntimeError("the SITL loop has stopped") from exc

    async def sleep(self, sim_seconds: float) -> None:
        """Wait until the simulation has advanced by ``sim_seconds``."""
        target = self.core.t_s + sim_seconds
        while self.core.t_s < target - 1e-9:
            self._check_alive()
            await asyncio.sleep(min(0.01, max(0.0005, (target - self.core.t_s) / self.speedup)))

    async def wait_for(self, pred: Callable[[Truth], bool], timeout_sim_s: float) -> Truth:
        """Wait until ``pred(truth)`` holds; raises TimeoutError after ``timeout_sim_s`` simulated seconds."""
        end = self.core.t_s + timeout_sim_s
        while True:
            self._check_alive()
            tr = self.truth
            if pred(tr):
                return tr
            if self.core.t_s >= end:
                raise TimeoutError(f"condition not met within {timeout_sim_s:g} s (simulated); truth: {tr}")
            await asyncio.sleep(0.005)

    # -- the loop --------------------------------------------------------------------------

    async def _run(self) -> None:
        core = self.core
        while True:
            self._tick(self.clock.now_s())
            if isinstance(self.clock, VirtualClock):
                await self.clock.sleep_until(core.t_s + core.dt_s)
            else:
                await asyncio.sleep(max(_MIN_WALL_TICK_S, core.dt_s / self.speedup))

    def _tick(self, now: float) -> None:
        """Advance the simulation to ``now``, each queued message handled at the physics step it arrives in.

        After a stall of this process the simulation catches up in fixed steps, the datagrams queued meanwhile
        spread over the stall (:meth:`_replay_backlog`): its peers kept their timeline, so the vehicle must keep
        it too. But when the peers were silent through the stall, the whole host froze, them with us (a VM
        descheduled, a suspended laptop): catching up would fly the vehicle through the freeze on the last
        setpoint, and PX4's offboard-loss timeout would expire in the catch-up, a fall-back no vehicle flown
        in real time has. The simulation pauses for such a freeze instead (counted ``paused_ms``), as a
        lockstep simulator does when the host cannot keep up; the vehicle clock the peers see paused with it.
        """
        core = self.core
        lag_s = now - core.t_s
        # Past twice the backlog's threshold, most of what the peers sent over the lag is in the backlog.
        if isinstance(self.clock, RealClock) and lag_s > max(2.0 * BACKLOG_AFTER_S, PAUSE_AFTER_WALL_S * self.speedup):
            expected = self._peer_rate_hz() * lag_s
            if len(self._backlog) < FROZEN_PEER_SHARE * expected or expected < 1.0:
                pause_s = lag_s - core.dt_s
                self.clock.pause(pause_s)
                now = self.clock.now_s()
                self._count("pauses")
                self._count("paused_ms", round(1e3 * pause_s))
        self._replay_backlog(now)
        while self._inbox and self._inbox[0][0] <= now:
            self._send(core.advance_to(self._inbox[0][0]))
            self._deliver_inbox(core.t_s + core.dt_s)  # within the step now running
        self._send(core.advance_to(now))

    def _peer_rate_hz(self) -> float:
        """Datagrams per simulated second the peers sent over the last RX_RATE_WINDOW_S (0: not known)."""
        arrivals = self._arrivals
        if len(arrivals) < 2 or arrivals[-1] - arrivals[0] <= 0.0:
            return 0.0
        return (len(arrivals) - 1) / (arrivals[-1] - arrivals[0])

    def _replay_backlog(self, now: float) -> None:
        """Datagrams that arrived while this process was stalled (a loaded host stopped it), spread over the stall.

        The kernel queued them, so when each came is lost; a peer that kept streaming sent them at a steady
        rate over the stall, which is when the firmware would have had them. Handled at once, all at the stall's
        start, the vehicle flew the whole stall on one setpoint and PX4's offboard-loss timeout expired in the
        simulator's catch-up: a failsafe no real autopilot would have had.
        """
        if not self._backlog:
            return
        start, n = self.core.t_s, len(self._backlog)
        for k, (delay, msg) in enumerate(self._backlog):
            heapq.heappush(self._inbox, (start + (now - start) * (k + 1) / n + delay, next(self._seq), msg))
        self._count("rx_replayed", n)
        self._backlog.clear()

    def _deliver_inbox(self, now: float) -> None:
        while self._inbox and self._inbox[0][0] <= now:
            _, _, msg = heapq.heappop(self._inbox)
            self._handle(msg)

    # -- input -------------------------------------------------------------------------------

    def _count(self, name: str, n: int = 1) -> None:
        self.counters[name] = self.counters.get(name, 0) + n

    def _datagram(self, data: bytes, addr: Address) -> None:
        self._count("rx_datagrams")
        try:
            res = self._parser.parse(data)
        except Exception:  # never let hostile input reach the event loop
            self._count("rx_bad")
            return
        self._receive(res, addr)

    def _receive(self, res: ParseResult, addr: Address | None) -> None:
        """Messages from a UDP address (``addr``, which becomes a peer) or a TCP client (None)."""
        if res.bad:
            self._count("rx_bad", res.bad)
        if res.unknown:
            self._count("rx_unknown", res.unknown)
        if res.truncated:
            self._count("rx_truncated")
        if not res.messages:
            return
        if addr is not None and addr not in self.peers and len(self.peers) < _MAX_PEERS:
            self.peers.append(addr)
        if self.faults.lose("up"):  # loss is per datagram, as on a real link
            self._count("rx_lost")
            return
        for msg in res.messages:
            if not self._for_us(msg):
                self._count("rx_other_system")
                continue
            if self._signing is not None and not msg.get_signed() and msg.get_type() not in UNSIGNED_OK:
                # As PX4/ArduPilot with signing on: unsigned or wrongly signed commands are not obeyed.
                self._count("rx_unsigned_rejected")
                continue
            if self.on_message is not None:
                self.on_message(msg)
            delay = self.faults.delay_s()
            if self.clock.now_s() - self.core.t_s > BACKLOG_AFTER_S:
                self._backlog.append((delay, msg))  # received during a stall of ours: replayed over it
                continue
            self._arrivals.append(self.core.t_s)
            while self._arrivals[-1] - self._arrivals[0] > RX_RATE_WINDOW_S:
                self._arrivals.popleft()
            if delay > 0:
                heapq.heappush(self._inbox, (self.core.t_s + delay, next(self._seq), msg))
            else:
                self._handle(msg)

    def _for_us(self, msg: mavlink.MAVLink_message) -> bool:
        ours = self._ours if self.core.with_payloads else (0, AUTOPILOT_COMPONENT)
        if msg.get_srcSystem() == SYSTEM_ID and msg.get_srcComponent() in ours:
            return False  # our own echo (a --no-payloads autopilot hears its payloads-only instance)
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        return ts in (0, SYSTEM_ID) and tc in self._ours

    def _handle(self, msg: mavlink.MAVLink_message) -> None:
        try:
            replies = self.core.handle(msg, (msg.get_srcSystem(), msg.get_srcComponent()))
        except Exception:  # a well-framed but nonsensical message must not stop the vehicle
            self._count("rx_rejected")
            return
        self._send(replies)

    # -- output ------------------------------------------------------------------------------

    def _send(self, out: list[Outgoing]) -> None:
        if not out or not (self.peers or self.tcp_peers):
            return
        loop = asyncio.get_running_loop()
        for o in out:
            buf = self._packers[o.component].pack(o.msg)
            if self.faults.lose("down"):
                self._count("tx_lost")
                continue
            copies = 2 if self.faults.duplicate() else 1
            delay = self.faults.delay_s()
            for _ in range(copies):
                if delay > 0:
                    loop.call_later(delay / self.speedup, self._sendto_all, buf)
                else:
                    self._sendto_all(buf)

    @property
    def signing(self) -> mavlink.MAVLinkSigning | None:
        """The shared signing state (key, replay table, counters), or None when signing is off."""
        return self._signing

    def _sendto_all(self, buf: bytes) -> None:
        if self._transport is not None and not self._transport.is_closing():
            for peer in self.peers:
                self._transport.sendto(buf, peer)
            self._count("tx_datagrams")
        for tcp in self.tcp_peers:
            if not tcp.writer.is_closing():
                tcp.writer.write(buf)


def _signing_state(key: bytes) -> mavlink.MAVLinkSigning:
    """One signing state for the whole vehicle: every component signs, every packet is checked."""
    if len(key) != 32:
        raise ValueError(f"MAVLink signing key must be 32 bytes, got {len(key)}")
    state = mavlink.MAVLinkSigning()
    state.secret_key = key
    state.sign_outgoing = True
    # pymavlink's callback sees only the message id; the policy (UNSIGNED_OK) runs in _datagram.
    state.allow_unsigned_callback = lambda _mav, _msg_id: True
    return state
