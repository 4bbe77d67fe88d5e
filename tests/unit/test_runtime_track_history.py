"""Where the vehicle was at a given vehicle time (bearings are placed where they were taken)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.runtime.track_history import TrackHistory


def test_interpolates_between_samples_and_refuses_far_outside() -> None:
    h = TrackHistory(capacity=8)
    for k in range(5):
        h.add(float(k), [10.0 * k, 0.0, 30.0])
    assert h.at(2.25, max_gap_s=0.5) == pytest.approx([22.5, 0.0, 30.0])
    assert h.at(4.4, max_gap_s=0.5) == pytest.approx([40.0, 0.0, 30.0])  # clamped just past the end
    assert h.at(5.0, max_gap_s=0.5) is None
    assert h.at(-1.0, max_gap_s=0.5) is None
    assert h.at(math.nan, max_gap_s=0.5) is None


def test_keeps_only_the_newest_samples() -> None:
    h = TrackHistory(capacity=4)
    for k in range(10):
        h.add(float(k), [float(k), 0.0, 0.0])
    assert len(h) == 4
    assert h.at(5.0, max_gap_s=0.5) is None  # overwritten
    assert h.at(7.5, max_gap_s=0.5) == pytest.approx([7.5, 0.0, 0.0])


def test_bad_and_out_of_order_samples_are_ignored_and_a_clock_reset_starts_over() -> None:
    h = TrackHistory(capacity=8)
    h.add(1.0, [1.0, 0.0, 0.0])
    h.add(2.0, [2.0, 0.0, 0.0])
    h.add(1.5, [99.0, 0.0, 0.0])  # out of order
    h.add(3.0, [math.nan, 0.0, 0.0])
    h.add(math.inf, [3.0, 0.0, 0.0])
    assert len(h) == 2
    assert h.at(1.5, max_gap_s=0.1) == pytest.approx([1.5, 0.0, 0.0])
    h.add(0.2, [5.0, 5.0, 5.0])  # the clock went back by more than 1 s: a reboot
    assert len(h) == 1
    got = h.at(0.2, max_gap_s=0.1)
    assert got is not None and np.allclose(got, [5.0, 5.0, 5.0])
