"""Reconnect backoff: exponential, capped, jittered, seeded."""

from __future__ import annotations

import random

import pytest

from companion.ground.backoff import Backoff


def test_delays_grow_then_cap_within_jitter_band() -> None:
    b = Backoff(initial_s=0.1, max_s=1.0, factor=2.0, rng=random.Random(3))
    ceilings = [0.1, 0.2, 0.4, 0.8, 1.0, 1.0, 1.0]
    delays = [b.next_delay_s() for _ in ceilings]
    for d, c in zip(delays, ceilings, strict=True):
        assert c / 2 <= d <= c


def test_reset_starts_over_and_seed_makes_it_reproducible() -> None:
    a, b = Backoff(rng=random.Random(9)), Backoff(rng=random.Random(9))
    first = [a.next_delay_s() for _ in range(5)]
    assert first == [b.next_delay_s() for _ in range(5)]
    a.reset()
    assert a.next_delay_s() <= a.initial_s


def test_default_cap_keeps_reconnect_well_under_five_seconds() -> None:
    b = Backoff(rng=random.Random(1))
    assert max(b.next_delay_s() for _ in range(200)) <= b.max_s < 5.0


def test_jitter_spreads_a_fleet() -> None:
    delays = {Backoff(rng=random.Random(seed)).next_delay_s() for seed in range(20)}
    assert len(delays) == 20


@pytest.mark.parametrize("kwargs", [{"initial_s": 0}, {"initial_s": 3, "max_s": 2}, {"factor": 0.5}])
def test_bad_parameters(kwargs: dict[str, float]) -> None:
    with pytest.raises(ValueError, match="Backoff"):
        Backoff(**kwargs)  # type: ignore[arg-type]
