"""Reconnect delays: exponential backoff with jitter, seeded (no global RNG)."""

from __future__ import annotations

import random
from dataclasses import dataclass, field

__all__ = ["Backoff"]


@dataclass(slots=True)
class Backoff:
    """Delays ``initial_s · factor^n``, capped at ``max_s``, each drawn uniformly from ``[d/2, d]``.

    The jitter keeps a fleet from reconnecting in lock-step after a broker restart;
    the cap bounds how long a companion stays away once the broker is back.
    """

    initial_s: float = 0.2
    max_s: float = 2.0
    factor: float = 2.0
    rng: random.Random = field(default_factory=lambda: random.Random(0))
    _attempt: int = 0

    def __post_init__(self) -> None:
        if not (0 < self.initial_s <= self.max_s) or self.factor < 1:
            raise ValueError("Backoff needs 0 < initial_s <= max_s and factor >= 1")

    def next_delay_s(self) -> float:
        """The delay before the next attempt; grows until :meth:`reset`."""
        ceiling = min(self.max_s, self.initial_s * self.factor ** min(self._attempt, 64))
        self._attempt += 1
        return self.rng.uniform(ceiling / 2, ceiling)

    def reset(self) -> None:
        """Call after a successful connection: the next outage starts with short delays again."""
        self._attempt = 0
