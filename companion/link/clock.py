"""The clocks a MAVLink connection reads, injected so tests and replays can control time."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

__all__ = ["LinkClock"]


@dataclass(frozen=True, slots=True)
class LinkClock:
    """``monotonic_s`` stamps receive times (link-loss timing); ``unix_s`` stamps tlog records."""

    monotonic_s: Callable[[], float] = time.monotonic
    unix_s: Callable[[], float] = time.time
