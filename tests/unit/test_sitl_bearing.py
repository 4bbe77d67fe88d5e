"""The direction finder: convention (north 0°, clockwise), noise statistics and the realistic error model."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from sitl.bearing import DirectionFinder
from sitl.physics.bearing_geometry import azimuth_deg, elevation_deg
from sitl.physics.channel import RadioChannel
from uavdc.mission import Payload, load_mission

MISSION = Path(__file__).resolve().parents[2] / "missions" / "paper-dynamic-jamming.json"


@pytest.mark.parametrize(
    ("target", "expected"),
    [((10, 0, 0), 0.0), ((0, 10, 0), 90.0), ((-10, 0, 0), 180.0), ((0, -10, 0), 270.0), ((10, 10, 5), 45.0)],
)
def test_bearing_convention(target: tuple[float, float, float], expected: float) -> None:
    assert azimuth_deg((0, 0, 0), target) == pytest.approx(expected)


@pytest.mark.parametrize(
    ("target", "expected"),
    [((10, 0, 10), 45.0), ((0, 10, -10), -45.0), ((3, 4, 0), 0.0), ((0, 0, 7), 90.0), ((0, 0, -7), -90.0)],
)
def test_elevation_convention(target: tuple[float, float, float], expected: float) -> None:
    assert elevation_deg((0, 0, 0), target) == pytest.approx(expected)


def _wrap(e: float) -> float:
    return (e + 180.0) % 360.0 - 180.0


def _finder(spec: Payload, seed: int) -> tuple[DirectionFinder, RadioChannel, float]:
    m = load_mission(MISSION)
    channel = RadioChannel.from_mission(m)
    k = 10.0 ** (m.radio.rician_k_db / 10.0)
    return DirectionFinder(spec, channel, k, 2.0, np.random.default_rng(seed)), channel, k


def test_exact_noise_mean_zero_and_std_as_configured() -> None:
    channel = RadioChannel.from_mission(load_mission(MISSION))
    sensor = DirectionFinder.exact(channel, 2.0, np.random.default_rng(5))
    p = np.array([100.0, 0.0, 30.0])
    jam = np.array([[300.0, 160.0, 30.0], [100.0, -1.0, 20.0]])  # the second sits near 270°/360° wrap
    errs: list[list[float]] = [[], []]
    for _ in range(1500):
        for s in sensor.measure(p, jam):
            assert 0.0 <= s.bearing_deg < 360.0
            assert s.stddev_deg == 2.0
            errs[s.jammer_id].append(_wrap(s.bearing_deg - azimuth_deg(p, jam[s.jammer_id])))
    for e in errs:
        assert abs(np.mean(e)) < 0.2
        assert np.std(e) == pytest.approx(2.0, rel=0.2)
    s = sensor.measure(p, jam)[1]
    assert s.elevation_deg == pytest.approx(np.degrees(np.arctan2(-10.0, 1.0)))
    expected_dbm = 10.0 * np.log10(float(channel.jammer_powers_w(p, jam)[1]) * 1e3)
    assert s.power_dbm == pytest.approx(expected_dbm)


def test_realistic_power_fades_like_a_rician_channel_around_the_calibration_bias() -> None:
    finder, channel, k = _finder(Payload(power_bias_db=2.5, outlier_prob=0.0), seed=1)
    p = np.array([100.0, 0.0, 30.0])
    jam = np.array([[300.0, 160.0, 30.0]])
    expected_dbm = 10.0 * np.log10(float(channel.jammer_powers_w(p, jam)[0]) * 1e3)
    db = np.array([finder.measure(p, jam)[0].power_dbm for _ in range(4000)]) - expected_dbm - 2.5
    gain = 10.0 ** (db / 10.0)
    assert np.mean(gain) == pytest.approx(1.0, abs=0.03)  # the Rician power gain has unit mean
    assert np.var(gain) == pytest.approx((1.0 + 2.0 * k) / (1.0 + k) ** 2, rel=0.15)


def test_the_drawn_bias_is_seeded_and_within_its_bound() -> None:
    biases = [_finder(Payload(), seed)[0].bias_db for seed in range(200)]
    assert max(abs(b) for b in biases) <= 3.0
    assert np.std(biases) == pytest.approx(6.0 / np.sqrt(12.0), rel=0.2)  # uniform on [-3, 3]
    assert _finder(Payload(), 7)[0].bias_db == _finder(Payload(), 7)[0].bias_db
    assert _finder(Payload(readings="exact"), 7)[0].bias_db == 0.0


def test_reflections_are_offset_by_the_configured_angles_at_the_configured_rate() -> None:
    finder, _, _ = _finder(Payload(outlier_prob=0.05, outlier_deg=(20.0, 40.0)), seed=3)
    p = np.array([0.0, 0.0, 30.0])
    jam = np.array([[200.0, 50.0, 30.0]])
    errors, flags = [], []
    for _ in range(6000):
        s = finder.measure(p, jam)[0]
        errors.append(_wrap(s.bearing_deg - azimuth_deg(p, jam[0])))
        flags.append(s.reflected)
    errors_a, flags_a = np.abs(np.array(errors)), np.array(flags)
    assert flags_a.mean() == pytest.approx(0.05, abs=0.01)
    assert np.all(errors_a[flags_a] >= 20.0 - 4 * 2.0) and np.all(errors_a[flags_a] <= 40.0 + 4 * 2.0)
    assert np.percentile(errors_a[~flags_a], 99.9) < 4 * 2.0
    assert finder.reflections == flags_a.sum()


def test_a_jammer_below_the_sensitivity_is_not_detected() -> None:
    finder, channel, _ = _finder(Payload(power_bias_db=0.0, sensitivity_dbm=-60.0), seed=4)
    p = np.array([0.0, 0.0, 30.0])
    near, far = np.array([100.0, 0.0, 30.0]), np.array([5000.0, 0.0, 30.0])
    far_dbm = 10.0 * np.log10(float(channel.jammer_powers_w(p, far[None])[0]) * 1e3)
    assert far_dbm < -60.0 - 3.0  # well below: no fade brings it up
    ids = [s.jammer_id for _ in range(200) for s in finder.measure(p, np.stack([near, far]))]
    assert set(ids) == {0}
    assert finder.missed == 200


@pytest.mark.parametrize(
    ("measures", "bearing", "elevation", "power"),
    [("bearing_power", True, False, True), ("bearing", True, False, False), ("power", False, False, True),
     ("bearing_elevation", True, True, False), ("bearing_elevation_power", True, True, True)],
)
def test_a_payload_reports_only_what_it_measures(measures: str, bearing: bool, elevation: bool, power: bool) -> None:
    finder, _, _ = _finder(Payload(measures=measures), seed=5)  # type: ignore[arg-type]
    s = finder.measure(np.array([0.0, 0.0, 30.0]), np.array([[200.0, 50.0, 10.0]]))[0]
    assert np.isfinite(s.bearing_deg) == bearing and np.isfinite(s.stddev_deg) == bearing
    assert np.isfinite(s.elevation_deg) == elevation
    assert np.isfinite(s.power_dbm) == power


def test_several_payloads_are_components_of_their_own_with_their_own_bias() -> None:
    from sitl.payloads import BEARING_COMPONENT, RADIO_COMPONENT, Payloads
    from uavdc.dialect import uavdc as mavlink

    m = load_mission(MISSION)
    assert m.sim is not None
    two = m.model_copy(update={"sim": m.sim.model_copy(update={
        "payloads": [Payload(), Payload(measures="power", rate_hz=2.0)]})})  # fmt: skip
    payloads = Payloads(two, np.random.default_rng(1), np.random.default_rng(2))
    extra = mavlink.MAV_COMP_ID_USER1
    assert payloads.components == (BEARING_COMPONENT, extra, RADIO_COMPONENT)
    assert payloads.finders[0].bias_db != payloads.finders[1].bias_db
    by_comp: dict[int, list[float]] = {BEARING_COMPONENT: [], extra: []}
    for k in range(50):  # 10 s
        for out in payloads.due(k * 0.2, np.array([0.0, 0.0, 30.0])):
            if out.msg.get_type() == "JAMMER_BEARING":
                by_comp[out.component].append(out.msg.bearing_deg)
    assert len(by_comp[BEARING_COMPONENT]) == 50 * 2  # 5 Hz (sim.bearing_hz), two jammers
    assert len(by_comp[extra]) == 20 * 2  # its own 2 Hz
    assert payloads.fastest_bearing_hz == 5.0
    assert np.all(np.isnan(by_comp[extra])) and np.all(np.isfinite(by_comp[BEARING_COMPONENT]))
    # The first payload's draws do not depend on the second being there.
    one = Payloads(m, np.random.default_rng(1), np.random.default_rng(2))
    assert one.finders[0].bias_db == payloads.finders[0].bias_db
