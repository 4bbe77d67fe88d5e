"""Multicopter point mass under a cascaded position/velocity controller.

State and targets are NED metres in the vehicle's local frame. The controller
tracks position, velocity and acceleration feed-forward (whichever the
setpoint enables), limited to the mission's v_max / a_max::

    v_ref = v_ff + Kp (p* - p)       (|v_ref| <= v_max)
    a_cmd = a_ff + Kv (v_ref - v) + Ki ∫(v_ref - v)   (|a_cmd| <= a_max)

Wind acts through linear drag on the air-relative velocity (the integral term
rejects it). Integration is semi-implicit Euler at a fixed step, so a run is a
pure function of its inputs and step count (deterministic across speedups).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

__all__ = ["ControllerGains", "PointMass", "Target"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class ControllerGains:
    kp_per_s: float = 1.0
    kv_per_s: float = 3.0
    ki_per_s2: float = 0.3
    drag_per_s: float = 0.1
    brake_fraction: float = 0.5
    # Velocity limits (PX4's MPC_Z_VEL_MAX_UP/DN-like): climbs and descents are slower than cruise.
    v_up_max_mps: float = 3.0
    v_down_max_mps: float = 1.5


@dataclass(frozen=True, slots=True)
class Target:
    """A setpoint; None fields are not tracked (velocity None with position = hold)."""

    position_ned: FloatArray | None = None
    velocity_ned: FloatArray | None = None
    accel_ned: FloatArray | None = None
    yaw_rad: float | None = None


def _clip_norm(v: FloatArray, limit: float) -> FloatArray:
    n = float(np.linalg.norm(v))
    return v if n <= limit or n == 0.0 else v * (limit / n)


@dataclass
class PointMass:
    """The vehicle's true state; ``step`` advances it by ``dt_s`` toward a target."""

    v_max_mps: float
    a_max_mps2: float
    gains: ControllerGains = ControllerGains()
    position_ned: FloatArray = field(default_factory=lambda: np.zeros(3))
    velocity_ned: FloatArray = field(default_factory=lambda: np.zeros(3))
    accel_ned: FloatArray = field(default_factory=lambda: np.zeros(3))
    yaw_rad: float = 0.0
    _integral: FloatArray = field(default_factory=lambda: np.zeros(3))

    @property
    def on_ground(self) -> bool:
        return bool(self.position_ned[2] >= -1e-3)

    def reset_integrator(self) -> None:
        self._integral = np.zeros(3)

    def _position_correction(self, err: FloatArray) -> FloatArray:
        """Kp·e near the target, √(2·a_brake·|e|) far from it (a square-root controller, as ArduPilot's):
        the speed it asks for can always be braked at half a_max, so large steps do not overshoot."""
        d = float(np.linalg.norm(err))
        if d < 1e-9:
            return np.zeros(3)
        speed = min(self.gains.kp_per_s * d, math.sqrt(2.0 * self.gains.brake_fraction * self.a_max_mps2 * d))
        return err * (speed / d)

    def _velocity_reference(self, t: Target) -> FloatArray:
        """v_ref from the velocity feed-forward and the position error; NaN axes are not tracked."""
        v_ref = np.zeros(3)
        if t.velocity_ned is not None:
            v_ref = np.nan_to_num(np.asarray(t.velocity_ned, dtype=float), nan=0.0)
        if t.position_ned is not None:
            err = np.nan_to_num(np.asarray(t.position_ned, dtype=float) - self.position_ned, nan=0.0)
            v_ref = v_ref + self._position_correction(err)
        horiz = _clip_norm(v_ref[:2], self.v_max_mps)
        # Climb/descent limits as PX4's MPC_Z_VEL_MAX_*, raised to a streamed vertical velocity (<= v_max).
        up, down = self.gains.v_up_max_mps, self.gains.v_down_max_mps
        if t.velocity_ned is not None and math.isfinite(float(t.velocity_ned[2])):
            ff = min(abs(float(t.velocity_ned[2])), self.v_max_mps)
            up, down = max(up, ff), max(down, ff)
        return np.array([horiz[0], horiz[1], float(np.clip(v_ref[2], -up, down))])

    def step(self, target: Target, dt_s: float, wind_ned: FloatArray, *, armed: bool) -> None:
        """Advance by ``dt_s``; disarmed on the ground the vehicle does not move."""
        if not armed:
            if self.on_ground:
                self.velocity_ned = np.zeros(3)
                self.accel_ned = np.zeros(3)
                self.reset_integrator()
                return
            # Disarmed in the air: it falls (a real vehicle would crash).
            a = np.array([0.0, 0.0, 9.81]) - self.gains.drag_per_s * (self.velocity_ned - wind_ned)
        else:
            v_ref = self._velocity_reference(target)
            err = v_ref - self.velocity_ned
            a_ff = np.zeros(3)
            if target.accel_ned is not None:
                a_ff = np.nan_to_num(np.asarray(target.accel_ned, float), nan=0.0)
            a_cmd = a_ff + self.gains.kv_per_s * err + self.gains.ki_per_s2 * self._integral
            a_lim = _clip_norm(a_cmd, self.a_max_mps2)
            if a_lim is a_cmd:  # anti-windup: integrate only while not saturated
                self._integral = self._integral + err * dt_s
            a = a_lim + self.gains.drag_per_s * (wind_ned - self.velocity_ned)
        self.accel_ned = a
        self.velocity_ned = self.velocity_ned + a * dt_s
        self.position_ned = self.position_ned + self.velocity_ned * dt_s
        if target.yaw_rad is not None and armed:
            self.yaw_rad = float(target.yaw_rad)
        if self.position_ned[2] > 0.0:  # the ground
            self.position_ned[2] = 0.0
            if self.velocity_ned[2] > 0.0:
                self.velocity_ned = np.array([0.0, 0.0, 0.0]) if not armed else self.velocity_ned * [1, 1, 0]
            if self.velocity_ned[2] == 0.0:
                # Friction on the ground: no sliding.
                self.velocity_ned = self.velocity_ned * 0.0
