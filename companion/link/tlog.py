"""tlog writer: every MAVLink packet in and out, as QGroundControl/MAVProxy record them (spec §5).

Layout: for each packet, an 8-byte big-endian UNIX timestamp in microseconds, then the raw packet
bytes. ``pymavlink.mavutil.mavlink_connection("flight.tlog")`` reads it back.

Writes go into a large user-space buffer (a memcpy, no syscall per packet); the owner flushes it
periodically and on close, so the event loop never waits on the disk per packet.
"""

from __future__ import annotations

import struct
from pathlib import Path
from typing import BinaryIO

from companion.errors import LinkError

__all__ = ["TlogWriter"]

_STAMP = struct.Struct(">Q")
_BUFFER_BYTES = 256 * 1024


class TlogWriter:
    """Appends timestamped raw packets to a tlog file."""

    def __init__(self, path: str | Path, *, buffer_bytes: int = _BUFFER_BYTES) -> None:
        self.path = Path(path)
        self._buffer_bytes = buffer_bytes
        self._file: BinaryIO | None = None
        self.packets = 0
        self.bytes = 0

    def open(self) -> None:
        if self._file is not None:
            raise RuntimeError(f"tlog {self.path} already open")
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file = open(self.path, "wb", buffering=self._buffer_bytes)  # noqa: SIM115 (closed in close())
        except OSError as exc:
            raise LinkError(f"cannot write tlog {self.path}: {exc}") from exc

    def write(self, packet: bytes | bytearray, unix_s: float) -> None:
        """Record one packet received or sent at ``unix_s`` (seconds since the UNIX epoch)."""
        if self._file is None:
            raise RuntimeError(f"tlog {self.path} is not open")
        self._file.write(_STAMP.pack(max(0, int(unix_s * 1e6))))
        self._file.write(packet)
        self.packets += 1
        self.bytes += len(packet) + _STAMP.size

    def flush(self) -> None:
        if self._file is not None:
            self._file.flush()

    def close(self) -> None:
        if self._file is not None:
            try:
                self._file.close()
            finally:
                self._file = None

    @property
    def is_open(self) -> bool:
        return self._file is not None
