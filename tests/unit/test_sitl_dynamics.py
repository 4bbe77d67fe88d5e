"""Point-mass dynamics under the position/velocity controller."""

from __future__ import annotations

import numpy as np
import pytest

from sitl.dynamics import PointMass, Target

WIND0 = np.zeros(3)


def _run(body: PointMass, target: Target, seconds: float, wind: np.ndarray = WIND0) -> list[np.ndarray]:
    track = []
    for _ in range(round(seconds / 0.01)):
        body.step(target, 0.01, wind, armed=True)
        track.append(body.position_ned.copy())
    return track


def test_large_step_reaches_target_without_overshoot_within_limits() -> None:
    body = PointMass(v_max_mps=25.0, a_max_mps2=5.0, position_ned=np.array([0.0, 0.0, -20.0]))
    speeds, accels = [], []
    target = Target(position_ned=np.array([300.0, 400.0, -20.0]))
    for _ in range(6000):
        body.step(target, 0.01, WIND0, armed=True)
        speeds.append(np.linalg.norm(body.velocity_ned))
        accels.append(np.linalg.norm(body.accel_ned))
    assert np.linalg.norm(body.position_ned - [300.0, 400.0, -20.0]) < 0.05
    assert max(speeds) <= 25.0 + 1e-6
    assert max(accels) <= 5.0 + 1e-6
    # Along-track progress never passes the target by more than 0.5 m.
    body2 = PointMass(v_max_mps=25.0, a_max_mps2=5.0, position_ned=np.array([0.0, 0.0, -20.0]))
    track = _run(body2, Target(position_ned=np.array([50.0, 0.0, -20.0])), 30.0)
    assert max(p[0] for p in track) < 50.5


def test_tracks_a_moving_reference_with_feed_forward() -> None:
    body = PointMass(v_max_mps=25.0, a_max_mps2=5.0, position_ned=np.array([0.0, 0.0, -20.0]))
    errs = []
    for n in range(3000):
        t = n * 0.01
        p = np.array([5.0 * t, 0.0, -20.0])
        body.step(Target(p, np.array([5.0, 0.0, 0.0]), np.zeros(3)), 0.01, WIND0, armed=True)
        errs.append(np.linalg.norm(body.position_ned - [5.0 * (t + 0.01), 0.0, -20.0]))
    assert max(errs[-1000:]) < 0.1


def test_wind_is_rejected_in_steady_state() -> None:
    body = PointMass(v_max_mps=10.0, a_max_mps2=5.0, position_ned=np.array([0.0, 0.0, -20.0]))
    track = _run(body, Target(position_ned=np.array([0.0, 0.0, -20.0])), 60.0, wind=np.array([5.0, -3.0, 0.0]))
    assert np.linalg.norm(track[-1] - [0.0, 0.0, -20.0]) < 0.05
    assert np.linalg.norm(track[300] - [0.0, 0.0, -20.0]) > 0.1  # the wind did push it


def test_disarmed_on_ground_stays_and_ground_is_a_floor() -> None:
    body = PointMass(v_max_mps=10.0, a_max_mps2=5.0)
    for _ in range(100):
        body.step(Target(position_ned=np.array([10.0, 0.0, -5.0])), 0.01, WIND0, armed=False)
    assert body.position_ned.tolist() == [0.0, 0.0, 0.0]
    for _ in range(500):
        body.step(Target(position_ned=np.array([0.0, 0.0, 10.0])), 0.01, WIND0, armed=True)
    assert body.position_ned[2] == 0.0


def test_nan_axes_are_not_tracked() -> None:
    body = PointMass(v_max_mps=10.0, a_max_mps2=5.0, position_ned=np.array([0.0, 0.0, -10.0]))
    target = Target(position_ned=np.array([5.0, 5.0, np.nan]), velocity_ned=np.array([0.0, 0.0, 0.7]))
    _run(body, target, 5.0)
    assert body.position_ned[:2] == pytest.approx([5.0, 5.0], abs=0.2)
    assert body.velocity_ned[2] == pytest.approx(0.7, abs=0.05)
