"""MavConnection over byte streams: TCP client, TCP server and a serial port (a pseudo-terminal).

Streams do not keep frame boundaries, so the peers here deliberately split frames across writes.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import socket
from collections.abc import Callable
from typing import Any

import pytest

from companion.errors import LinkLost
from companion.link.connection import MavConnection
from companion.link.dialect import uavdc as mavlink

CMD = mavlink.MAV_CMD_COMPONENT_ARM_DISARM


class StreamPeer:
    """Autopilot side of a stream link: parses what it reads, ACCEPTs commands, writes split frames."""

    def __init__(self, write: Callable[[bytes], None]) -> None:
        self.mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.write = write
        self.received: list[Any] = []
        self._arrived = asyncio.Event()

    async def wait_for(self, name: str) -> None:
        while not self.of_type(name):
            self._arrived.clear()
            await self._arrived.wait()

    def frame(self, msg: Any) -> bytes:
        data = bytes(msg.pack(self.mav))
        self.mav.seq = (self.mav.seq + 1) % 256
        return data

    def heartbeat(self) -> bytes:
        return self.frame(self.mav.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 3))

    def feed(self, data: bytes) -> None:
        for msg in self.parser.parse_buffer(data) or []:
            self.received.append(msg)
            self._arrived.set()
            if msg.get_type() == "COMMAND_LONG":
                ack = self.frame(self.mav.command_ack_encode(msg.command, mavlink.MAV_RESULT_ACCEPTED, 0, 0,
                                                             msg.get_srcSystem(), msg.get_srcComponent()))
                self.write(ack[:5])  # split mid-header: the companion must reassemble
                self.write(ack[5:])

    def of_type(self, name: str) -> list[Any]:
        return [m for m in self.received if m.get_type() == name]


async def pump(reader: asyncio.StreamReader, peer: StreamPeer) -> None:
    while data := await reader.read(4096):
        peer.feed(data)


async def exercise(conn: MavConnection, peer: StreamPeer, send_split: Callable[[bytes], None]) -> Any:
    """Heartbeat split in three writes plus noise, then a command round trip."""
    beat = peer.heartbeat()
    send_split(b"\x00noise" + beat[:3])
    await asyncio.sleep(0.01)
    send_split(beat[3:9])
    await asyncio.sleep(0.01)
    send_split(beat[9:])
    info = await conn.wait_heartbeat(timeout_s=5)
    ack = await conn.command_long((1, 1), CMD, [1.0], timeout_s=1.0)
    return info, ack


async def test_tcp_client_round_trip() -> None:
    peers: list[StreamPeer] = []
    writers: list[asyncio.StreamWriter] = []
    connected = asyncio.Event()

    async def on_client(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        peer = StreamPeer(writer.write)
        peers.append(peer)
        writers.append(writer)
        connected.set()
        with contextlib.suppress(ConnectionError):
            await pump(reader, peer)

    server = await asyncio.start_server(on_client, "127.0.0.1", 0)
    port = server.sockets[0].getsockname()[1]
    try:
        async with asyncio.timeout(10), MavConnection([f"tcp:127.0.0.1:{port}"], system_id=1) as conn:
            await connected.wait()
            info, ack = await exercise(conn, peers[0], writers[0].write)
            counters = conn.counters
            writers[0].close()  # the autopilot hangs up: the link reports it, waits end in LinkLost
            with pytest.raises(LinkLost):
                await conn.next("HEARTBEAT", system=1, timeout_s=0.3)
            assert not conn.links[0].up and "closed by peer" in str(conn.links[0].error)
    finally:
        server.close()
    assert info.autopilot == mavlink.MAV_AUTOPILOT_PX4 and ack.result == mavlink.MAV_RESULT_ACCEPTED
    assert counters.malformed >= 1  # the noise prefix
    assert peers[0].of_type("COMMAND_LONG") and peers[0].of_type("HEARTBEAT")


async def test_tcpin_server_round_trip() -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    async with asyncio.timeout(10), MavConnection([f"tcpin:127.0.0.1:{port}"], system_id=1,
                                                  heartbeat_period_s=0.05) as conn:
        reader, writer = await asyncio.open_connection("127.0.0.1", port)
        peer = StreamPeer(writer.write)
        task = asyncio.ensure_future(pump(reader, peer))
        try:
            info, ack = await exercise(conn, peer, writer.write)
            await peer.wait_for("HEARTBEAT")  # beats go to the client once it connected
        finally:
            writer.close()
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError, ConnectionError):
                await task
    assert info.system == 1 and ack.result == mavlink.MAV_RESULT_ACCEPTED
    assert [c.command for c in peer.of_type("COMMAND_LONG")] == [CMD]
    assert peer.of_type("HEARTBEAT")[0].get_srcComponent() == 191


async def test_serial_over_pty_round_trip() -> None:
    master, slave = os.openpty()
    loop = asyncio.get_running_loop()
    os.set_blocking(master, False)
    peer = StreamPeer(lambda data: os.write(master, data) and None)

    def readable() -> None:
        with contextlib.suppress(BlockingIOError, OSError):
            peer.feed(os.read(master, 4096))

    loop.add_reader(master, readable)
    try:
        async with asyncio.timeout(10), MavConnection([f"{os.ttyname(slave)},921600"], system_id=1) as conn:
            info, ack = await exercise(conn, peer, peer.write)
    finally:
        loop.remove_reader(master)
        os.close(master)
        os.close(slave)
    assert info.autopilot == mavlink.MAV_AUTOPILOT_PX4 and ack.result == mavlink.MAV_RESULT_ACCEPTED
    assert peer.of_type("HEARTBEAT")[0].get_srcComponent() == 191
