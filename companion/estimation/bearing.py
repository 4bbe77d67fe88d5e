"""Bearing geometry in the mission frame (x north, y east): azimuth from north, clockwise.

A bearing θ from the vehicle at o to an emitter at p satisfies
``θ = atan2(p_y - o_y, p_x - o_x)`` (east over north), so the unit direction of a
bearing is ``(cos θ, sin θ)`` in (x, y).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

__all__ = ["direction", "wrap_deg", "wrap_pi"]

_TWO_PI = 2.0 * math.pi


def wrap_pi(angle_rad: float) -> float:
    """An angle folded into [-π, π): the only correct way to subtract bearings."""
    return (angle_rad + math.pi) % _TWO_PI - math.pi


def wrap_deg(angle_deg: float) -> float:
    """An angle folded into [0, 360)."""
    wrapped = angle_deg % 360.0
    # -1e-14 % 360 rounds to 360.0 in floating point.
    return 0.0 if wrapped >= 360.0 else wrapped


def direction(bearing: NDArray[np.float64] | float) -> NDArray[np.float64]:
    """Unit vector(s) (x north, y east) of bearing(s) in radians; shape (..., 2)."""
    b = np.asarray(bearing, dtype=float)
    return np.stack([np.cos(b), np.sin(b)], axis=-1)
