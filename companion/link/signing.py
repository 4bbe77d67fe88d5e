"""MAVLink 2 message signing configuration (hook; enabling it is a deployment decision).

With a key, every outgoing packet is signed (pymavlink's ``MAVLink.signing``) and incoming packets
without a valid signature are delivered only if ``accept_unsigned(system, component, msg_type)``
says so; ``accept_unsigned=None`` rejects them all, as the MAVLink signing spec recommends.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

__all__ = ["SIGNING_EPOCH_UNIX_S", "Signing", "signing_timestamp"]

SIGNING_EPOCH_UNIX_S = 1_420_070_400.0  # 2015-01-01T00:00:00Z, the MAVLink signing epoch

UnsignedPolicy = Callable[[int, int, str], bool]


@dataclass(frozen=True, slots=True)
class Signing:
    """A 32-byte secret key, the link id stamped into our signatures, and the unsigned policy."""

    key: bytes
    link_id: int = 0
    accept_unsigned: UnsignedPolicy | None = None

    def __post_init__(self) -> None:
        if len(self.key) != 32:
            raise ValueError(f"MAVLink signing key must be 32 bytes, got {len(self.key)}")
        if not 0 <= self.link_id <= 255:
            raise ValueError(f"signing link_id must be 0..255, got {self.link_id}")

    def __repr__(self) -> str:  # never print the key
        return f"Signing(key=<32 bytes>, link_id={self.link_id})"


def signing_timestamp(unix_s: float) -> int:
    """MAVLink signing timestamp: 10 µs units since 2015-01-01."""
    return max(0, int((unix_s - SIGNING_EPOCH_UNIX_S) * 1e5))
