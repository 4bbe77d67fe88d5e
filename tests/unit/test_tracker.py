"""Jammer tracker: convergence on the paper's geometry, triangulation, outliers, hostile input, floods."""

from __future__ import annotations

import functools
import math
import tracemalloc
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray

from companion.estimation.config import TrackerConfig
from companion.estimation.tracker import JammerTracker, TrackerCounters, TrackStatus
from sitl.jammers import JammerTruth
from uavdc.dialect import uavdc as mavlink
from uavdc.mission import Mission, load_mission, parse_mission

MISSIONS = Path(__file__).resolve().parents[2] / "missions"
# Tests of an unbiased power model use a tracker told that its payload is calibrated (bias prior ~0);
# the default tracker doubts the calibration by 3 dB (test_a_biased_payload_is_learnt_...).
CALIBRATED = TrackerConfig(power_bias_sigma_db=0.01)
# Power readings without fading (the exact payload, power_fading=False): no fading log-mean either.
EXACT_POWER = replace(CALIBRATED, fading_log_mean=False)
FloatArray = NDArray[np.float64]


# -- a tiny bearing simulation ------------------------------------------------


def _mission(name: str, *, drop_priors: bool = False, motion: dict[str, Any] | None = None) -> Mission:
    m = load_mission(MISSIONS / f"{name}.json")
    if not drop_priors and motion is None:
        return m
    d = m.model_dump(mode="json")
    if drop_priors:
        for j in d["jammers"]:
            j["prior"] = None
    if motion is not None:
        d["sim"]["jammer_motion"] = motion
    return parse_mission(d)


def _path(waypoints: list[tuple[float, float, float]], speed_mps: float) -> Callable[[float], FloatArray]:
    """Vehicle position (3,) through ``waypoints`` at constant speed, then hovering at the last one."""
    pts = np.array(waypoints, dtype=float)
    seg = np.linalg.norm(np.diff(pts[:, 0:2], axis=0), axis=1)
    times = np.concatenate([[0.0], np.cumsum(seg) / speed_mps])
    return lambda t: np.array([np.interp(t, times, pts[:, k]) for k in range(3)])


def _mission_path(m: Mission, speed_mps: float) -> Callable[[float], FloatArray]:
    """start -> each SN (at the start's height) -> goal."""
    h = m.start[2]
    wps = [tuple(m.start)] + [(s.position[0], s.position[1], h) for s in m.sensors] + [tuple(m.goal)]
    return _path(wps, speed_mps)  # type: ignore[arg-type]


@dataclass(frozen=True)
class Flight:
    tracker: JammerTracker
    times: FloatArray
    errors: FloatArray  # (steps, J) horizontal error of the estimate
    radius: FloatArray  # (steps, J) radius_m of the estimate
    ranges: FloatArray  # (steps, J) vehicle-to-jammer horizontal distance
    status: list[tuple[TrackStatus, ...]]

    @property
    def inside(self) -> NDArray[np.bool_]:
        return self.errors <= self.radius


def _fly(
    m: Mission,
    seed: int,
    *,
    duration_s: float = 60.0,
    speed_mps: float = 10.0,
    rate_hz: float = 5.0,
    noise_deg: float = 2.0,
    outlier_fraction: float = 0.0,
    power: bool = False,
    power_fading: bool = True,
    power_bias_db: float = 0.0,
    elevation: bool = False,
    path: Callable[[float], FloatArray] | None = None,
    tracker: JammerTracker | None = None,
    eval_hz: float = 1.0,
) -> Flight:
    """Bearings at ``rate_hz`` with Gaussian noise, optional uniform outliers and Rician-faded power.

    The estimates are compared with the truth at ``eval_hz`` (the planner's replan rate).
    """
    rng = np.random.default_rng(seed)
    truth = JammerTruth(m)
    veh = path if path is not None else _mission_path(m, speed_mps)
    trk = tracker if tracker is not None else JammerTracker(m)
    n_j = len(m.jammers)
    times = np.arange(1, round(duration_s * rate_hz) + 1) / rate_hz
    every = max(1, round(rate_hz / eval_hz))
    eval_times = times[every - 1 :: every]
    errors = np.zeros((eval_times.size, n_j))
    radius = np.zeros((eval_times.size, n_j))
    ranges = np.zeros((eval_times.size, n_j))
    status = []
    kf = 10.0 ** (m.radio.rician_k_db / 10.0)
    for k, t in enumerate(times):
        v = veh(float(t))
        tru = truth.position_xy(float(t))
        for j, jam in enumerate(m.jammers):
            b = math.degrees(math.atan2(tru[j, 1] - v[1], tru[j, 0] - v[0])) + noise_deg * rng.standard_normal()
            if outlier_fraction > 0 and rng.random() < outlier_fraction:
                b = 360.0 * rng.random()
            pw = math.nan
            if power:
                d = math.sqrt((tru[j, 0] - v[0]) ** 2 + (tru[j, 1] - v[1]) ** 2 + (jam.height_m - v[2]) ** 2)
                h = math.sqrt(kf / (kf + 1.0)) + math.sqrt(0.5 / (kf + 1.0)) * complex(*rng.standard_normal(2))
                if not power_fading:
                    h = 1.0
                gain = m.radio.mu0 * abs(h) ** 2 / d**m.radio.path_loss_exponent
                pw = 10.0 * math.log10(jam.tx_power_mw * gain) + power_bias_db
            el = math.nan
            if elevation:
                dh = jam.height_m - v[2]
                el = math.degrees(math.atan2(dh, math.hypot(tru[j, 0] - v[0], tru[j, 1] - v[1])))
                el += noise_deg * rng.standard_normal()
            trk.update_bearing(float(t), j, b % 360.0, noise_deg, v, elevation_deg=el, power_dbm=pw)
        if k % every != every - 1:
            continue
        e = k // every
        for j, est in enumerate(trk.estimates(float(t))):
            errors[e, j] = float(np.hypot(*(est.position - tru[j])))
            radius[e, j] = est.radius_m
            ranges[e, j] = float(np.hypot(*(tru[j] - v[0:2])))
        status.append(tuple(trk.status(j) for j in range(n_j)))
    return Flight(trk, eval_times, errors, radius, ranges, status)


# -- convergence -------------------------------------------------------------


@pytest.mark.parametrize("speed_mps", [10.0, 20.0])
def test_static_jammers_converge_from_the_prior(speed_mps: float) -> None:
    m = _mission("paper-static-jamming")
    for seed in (1, 2):
        f = _fly(m, seed, speed_mps=speed_mps)
        assert np.all(f.errors[-1] <= 10.0), f.errors[-1]
        assert all(f.tracker.info(j).static_probability > 0.9 for j in range(2))  # it knows they are static
        assert np.all(f.errors[0] > f.errors[-1])
        assert f.tracker.counters.accepted > 0.95 * f.tracker.counters.received


def test_covariance_shrinks_with_more_bearings() -> None:
    m = _mission("paper-static-jamming")
    f = _fly(m, 3)
    # along the flight: tighter after 30 s of bearings than after 10 s, and than the prior
    assert np.all(f.radius[29] < f.radius[9]) and np.all(f.radius[9] < f.radius[0])
    # the same flight with more bearings per second ends tighter
    final = [_fly(m, 3, rate_hz=rate).radius[-1] for rate in (1.0, 4.0, 10.0)]
    assert np.all(np.diff(final, axis=0) < 0), final


def test_dynamic_jammers_with_power_track_within_10_m_near_the_vehicle() -> None:
    """paper-dynamic-jamming: j1 ping-pongs, j2 circles; bearings 5 Hz / 2 deg plus unbiased received power
    (a tracker told its payload is calibrated)."""
    m = _mission("paper-dynamic-jamming")
    near, final = [], []
    for seed in (1, 2, 3):
        f = _fly(m, seed, power=True, tracker=JammerTracker(m, config=CALIBRATED))
        assert f.tracker.counters.power_fused > 0.9 * f.tracker.counters.accepted
        assert all(f.tracker.info(j).static_probability < 0.1 for j in range(2))  # it knows they move
        near.append(f.errors[(f.ranges < 100.0) & (f.times[:, None] > 10.0)])
        final.append(f.errors[-1])
        assert np.all(f.inside[-1])
    near_all = np.concatenate(near)
    assert near_all.size > 20
    assert float(np.median(near_all)) <= 10.0, np.median(near_all)
    # At t = 60 s the vehicle hovers at the goal, 200-340 m from the jammers: range is weakly
    # observable there, so the bound is looser (the radius still contains the truth, above).
    assert float(np.max(final)) <= 60.0, final


def test_elevation_gives_range_when_the_vehicle_flies_higher() -> None:
    """At 80 m over 30 m jammers a 2-deg elevation pins the range the bearings cannot."""
    m = _mission("paper-dynamic-jamming")
    path = _path([(0.0, 0.0, 80.0), (250.0, 60.0, 80.0), (500.0, 0.0, 80.0)], 10.0)
    with_el = np.array([_fly(m, s, path=path, elevation=True).errors[-1] for s in (23, 24)])
    without = np.array([_fly(m, s, path=path).errors[-1] for s in (23, 24)])
    assert float(np.median(with_el)) <= 15.0, with_el
    assert float(np.median(with_el)) < 0.25 * float(np.median(without)), (with_el, without)


def test_dynamic_jammers_bearings_only_are_tracked_near_the_vehicle() -> None:
    """Bearings only: good while the vehicle passes; once it hovers far away, range is unobservable
    for a manoeuvring jammer, and only the radius (which grows) still bounds the error."""
    m = _mission("paper-dynamic-jamming")
    near, inside = [], []
    for seed in (4, 5, 6, 7):
        f = _fly(m, seed)
        near.append(f.errors[(f.ranges < 100.0) & (f.times[:, None] > 10.0)])
        inside.append(f.inside.ravel())
        assert np.all(f.inside[-1]), (f.errors[-1], f.radius[-1])
    assert float(np.mean(np.concatenate(inside))) >= 0.95
    assert float(np.median(np.concatenate(near))) <= 15.0


def test_radius_contains_the_truth_in_95_percent_of_a_monte_carlo_run() -> None:
    """Consistency: over seeds and time, both missions, with and without power, truth within radius_m."""
    inside = []
    for seed in range(4):
        for name in ("paper-static-jamming", "paper-dynamic-jamming"):
            f = _fly(_mission(name), 100 + seed, duration_s=40.0, speed_mps=12.0, power=seed % 2 == 0)
            inside.append(f.inside.ravel())
    frac = float(np.mean(np.concatenate(inside)))
    assert frac >= 0.95, frac


def test_radius_grows_with_the_prediction_horizon() -> None:
    m = _mission("paper-dynamic-jamming")
    # Without the turn hypothesis the prediction is exactly the velocity's decay (checked below).
    cfg = TrackerConfig(turn_model=False)
    f = _fly(m, 7, duration_s=20.0, tracker=JammerTracker(m, config=cfg))
    now = f.tracker.estimate(0, 20.0)
    later = f.tracker.estimate(0, 20.0, horizon_s=10.0)
    assert later.radius_m > now.radius_m
    assert np.array_equal(later.position, now.position)  # the horizon widens, it does not move
    ahead = f.tracker.estimate(0, 30.0)
    assert ahead.radius_m > now.radius_m
    # The moving model's velocity decays with tau (the static one stays put): x + tau (1 - e^(-10/tau)) v.
    reach = cfg.velocity_tau_s * (1.0 - math.exp(-10.0 / cfg.velocity_tau_s))
    assert np.allclose(ahead.position, now.position + reach * now.velocity, atol=1e-6)


def test_estimates_do_not_change_the_filter() -> None:
    m = _mission("paper-static-jamming")
    f = _fly(m, 8, duration_s=10.0)
    a = f.tracker.estimate(1, 10.0)
    f.tracker.estimates(500.0, horizon_s=30.0)
    f.tracker.estimate(1, 5.0)  # older than the filter: no retrodiction, the latest state
    b = f.tracker.estimate(1, 10.0)
    assert np.array_equal(a.position, b.position) and np.array_equal(a.cov, b.cov)
    est = f.tracker.estimate(1, 10.0)
    assert est.index == 1 and est.height_m == m.jammers[1].height_m
    assert est.cov.shape == (4, 4) and np.allclose(est.cov, est.cov.T)
    assert np.all(np.linalg.eigvalsh(est.cov) > -1e-9)


def test_a_prior_does_not_age_before_the_first_bearing() -> None:
    m = _mission("paper-dynamic-jamming")
    trk = JammerTracker(m)
    e0 = trk.estimate(0, 0.0)
    e1 = trk.estimate(0, 1000.0)
    prior = m.jammers[0].prior
    assert prior is not None
    assert np.allclose(e0.position, prior) and e0.radius_m == e1.radius_m
    assert e0.radius_m == pytest.approx(3.0 * trk.config.prior_sigma_m)


def test_bearings_across_north_are_wrapped() -> None:
    """The vehicle flies past south of the jammers: bearings sweep through 0/360, which must not average to 180."""
    m = _mission("paper-static-jamming")  # j1 at (300, 160), j2 at (170, 150)
    path = _path([(0.0, -50.0, 30.0), (0.0, 300.0, 30.0), (80.0, 300.0, 30.0)], 10.0)
    f = _fly(m, 9, path=path, duration_s=40.0)
    assert np.all(f.errors[-1] <= 10.0), f.errors[-1]
    assert f.tracker.counters.gated < 0.05 * f.tracker.counters.received


# -- initialisation without a prior -------------------------------------------


def test_no_prior_jammers_are_triangulated() -> None:
    m = _mission("paper-static-jamming", drop_priors=True)
    trk = JammerTracker(m)
    assert [trk.status(j) for j in range(2)] == [TrackStatus.UNKNOWN] * 2
    placeholder = trk.estimate(0, 0.0)
    box = m.box()
    corners = np.array([[x, y] for x in box.x_m for y in box.y_m])
    assert np.all(np.hypot(*(corners - placeholder.position).T) <= placeholder.radius_m + 1e-9)
    assert trk.known_estimates(0.0) == []
    assert trk.info(1).origin == "none" and math.isnan(trk.info(1).static_probability)
    assert np.all(np.isnan(trk.error_m(0.0, JammerTruth(m).position_xy(0.0))))
    for seed in (11, 12):
        f = _fly(m, seed)
        assert f.status[0] == (TrackStatus.UNKNOWN, TrackStatus.UNKNOWN)
        assert f.status[-1] == (TrackStatus.TRACKING, TrackStatus.TRACKING)
        assert f.tracker.counters.triangulated >= 2 and f.tracker.counters.buffered > 0
        assert np.all(f.errors[-1] <= 10.0), f.errors[-1]
        info = f.tracker.info(0)
        assert info.origin == "triangulation" and info.static_probability > 0.5 and info.last_bearing_s == 60.0
        errs = f.tracker.error_m(60.0, JammerTruth(m).position_xy(60.0))
        assert np.allclose(errs, f.errors[-1])
        assert len(f.tracker.known_estimates(60.0)) == 2


def test_moving_no_prior_jammers_are_triangulated() -> None:
    m = _mission("paper-dynamic-jamming", drop_priors=True)
    f = _fly(m, 13, power=True, tracker=JammerTracker(m, config=CALIBRATED))
    assert f.tracker.counters.triangulated >= 2
    assert f.status[-1] == (TrackStatus.TRACKING, TrackStatus.TRACKING)
    assert np.all(f.inside[-1])
    assert np.all(f.errors[-1] <= 100.0), f.errors[-1]


def test_a_hovering_vehicle_never_triangulates() -> None:
    """No baseline, no fix: the jammer stays UNKNOWN and the placeholder covers the mission box."""
    m = _mission("paper-static-jamming", drop_priors=True)
    f = _fly(m, 14, path=_path([(0.0, 0.0, 30.0), (0.0, 0.0, 30.0)], 1.0), duration_s=30.0)
    assert f.status[-1] == (TrackStatus.UNKNOWN, TrackStatus.UNKNOWN)
    assert f.tracker.counters.triangulated == 0
    assert np.all(f.inside)


# -- outliers ------------------------------------------------------------------


def test_outliers_are_gated_and_the_estimate_still_converges() -> None:
    m = _mission("paper-static-jamming")
    for seed in (15, 16):
        f = _fly(m, seed, outlier_fraction=0.1)
        c = f.tracker.counters
        # ~60 of 600 bearings are uniform garbage; nearly all must be refused.
        assert 30 <= c.gated <= 100, c
        assert np.all(f.errors[-1] <= 10.0), f.errors[-1]


def test_no_prior_jammers_with_outliers_are_triangulated_in_most_runs() -> None:
    """10 % garbage bearings before the first fix: a chance agreement can still mislead one run in ~10."""
    m = _mission("paper-static-jamming", drop_priors=True)
    finals = [_fly(m, seed, outlier_fraction=0.1).errors[-1] for seed in range(30, 36)]
    good = sum(bool(np.all(e <= 10.0)) for e in finals)
    assert good >= 5, finals


def test_outliers_on_moving_jammers_with_power() -> None:
    m = _mission("paper-dynamic-jamming")
    f = _fly(m, 17, outlier_fraction=0.1, power=True)
    assert f.tracker.counters.gated >= 30
    near = f.errors[(f.ranges < 100.0) & (f.times[:, None] > 10.0)]
    assert float(np.median(near)) <= 15.0
    assert np.all(f.inside[-1])


# -- hostile input ---------------------------------------------------------------


@functools.cache
def _static_mission() -> Mission:
    return _mission("paper-static-jamming")


def _fresh() -> tuple[Mission, JammerTracker]:
    m = _static_mission()
    return m, JammerTracker(m)


_DROP_REASONS = (
    "thinned", "bad_id", "bad_time", "bad_bearing", "bad_stddev", "bad_vehicle", "time_backwards", "time_jump",
    "rate_limited", "gated", "degenerate", "internal_error", "power_only_unused",
)  # fmt: skip


def _dropped_with_a_reason(c: TrackerCounters) -> int:
    return sum(getattr(c, name) for name in _DROP_REASONS)


def test_hostile_values_never_raise_and_are_counted() -> None:
    _, trk = _fresh()
    v = (0.0, 0.0, 30.0)
    bad: list[tuple[Any, Any, Any, Any, Any, str]] = [
        (1.0, 0, math.nan, 2.0, v, "bad_bearing"),
        (1.0, 0, math.inf, 2.0, v, "bad_bearing"),
        (1.0, 0, -math.inf, 2.0, v, "bad_bearing"),
        (1.0, 0, 1e30, 2.0, v, "bad_bearing"),
        (1.0, 0, "north", 2.0, v, "bad_bearing"),
        (1.0, 0, 10.0, "2", v, "bad_stddev"),
        (1.0, 0, 10.0, None, v, "bad_stddev"),
        ("soon", 0, 10.0, 2.0, v, "bad_time"),
        (1.0, 255, 10.0, 2.0, v, "bad_id"),
        (1.0, 2, 10.0, 2.0, v, "bad_id"),
        (1.0, -1, 10.0, 2.0, v, "bad_id"),
        (1.0, True, 10.0, 2.0, v, "bad_id"),
        (1.0, 0.5, 10.0, 2.0, v, "bad_id"),
        (1.0, None, 10.0, 2.0, v, "bad_id"),
        (math.nan, 0, 10.0, 2.0, v, "bad_time"),
        (math.inf, 0, 10.0, 2.0, v, "bad_time"),
        (-1.0, 0, 10.0, 2.0, v, "bad_time"),
        (None, 0, 10.0, 2.0, v, "bad_time"),
        (1.0, 0, 10.0, math.nan, v, "bad_stddev"),
        (1.0, 0, 10.0, -2.0, v, "bad_stddev"),
        (1.0, 0, 10.0, 500.0, v, "bad_stddev"),
        (1.0, 0, 10.0, 2.0, (math.nan, 0.0, 30.0), "bad_vehicle"),
        (1.0, 0, 10.0, 2.0, (math.inf, 0.0, 30.0), "bad_vehicle"),
        (1.0, 0, 10.0, 2.0, (0.0, 0.0), "bad_vehicle"),
        (1.0, 0, 10.0, 2.0, None, "bad_vehicle"),
        (1.0, 0, 10.0, 2.0, "here", "bad_vehicle"),
        (1.0, 0, 10.0, 2.0, (1e12, 0.0, 30.0), "bad_vehicle"),
        (1.0, 0, 10.0, 2.0, [[0.0, 0.0, 30.0]], "bad_vehicle"),
    ]
    for t, j, b, s, veh, counter in bad:
        before = getattr(trk.counters, counter)
        assert trk.update_bearing(t, j, b, s, veh) is False
        assert getattr(trk.counters, counter) == before + 1, (t, j, b, s, veh, counter)
    c = trk.counters
    assert c.received == len(bad) and c.rejected == len(bad) and c.accepted == 0
    # The filter was never touched: the prior is intact.
    assert trk.estimate(0, 1.0).radius_m == pytest.approx(3.0 * trk.config.prior_sigma_m)


_ANY = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(min_value=-(2**70), max_value=2**70),
    st.none(),
    st.text(max_size=4),
    st.booleans(),
    st.lists(st.floats(allow_nan=True, allow_infinity=True), max_size=4),
)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(_ANY, _ANY, _ANY, _ANY, _ANY, _ANY, _ANY), min_size=1, max_size=8))
def test_fuzzed_input_never_raises_and_every_message_is_accounted_for(msgs: list[tuple[Any, ...]]) -> None:
    _, trk = _fresh()
    for t, j, b, s, veh, el, pw in msgs:
        result = trk.update_bearing(t, j, b, s, veh, elevation_deg=el, power_dbm=pw)
        assert isinstance(result, bool)
    c = trk.counters
    assert c.received == len(msgs)
    assert c.rejected == _dropped_with_a_reason(c)  # every message used, or dropped for a counted reason
    for est in trk.estimates(1e6):
        assert np.all(np.isfinite(est.position)) and np.isfinite(est.radius_m)


def test_bearings_outside_0_360_are_wrapped_and_counted() -> None:
    m, trk = _fresh()
    truth = JammerTruth(m).position_xy(0.0)
    veh = np.array([0.0, 0.0, 30.0])
    b = math.degrees(math.atan2(truth[0, 1], truth[0, 0]))
    assert trk.update_bearing(1.0, 0, b + 720.0, 2.0, veh)
    assert trk.update_bearing(2.0, 0, b - 360.0, 2.0, veh)
    assert trk.update_bearing(3.0, 0, 360.0, 2.0, veh) is False  # = 0 deg, far off: an outlier
    c = trk.counters
    assert c.wrapped == 3 and c.accepted == 2 and c.gated == 1


def test_optional_fields_garbage_is_ignored_not_fatal() -> None:
    m, trk = _fresh()
    truth = JammerTruth(m).position_xy(0.0)
    b = math.degrees(math.atan2(truth[0, 1], truth[0, 0]))
    assert trk.update_bearing(1.0, 0, b, 2.0, (0.0, 0.0, 30.0), elevation_deg=math.inf, power_dbm=1e9)
    assert trk.update_bearing(2.0, 0, b, 2.0, (0.0, 0.0, 30.0), elevation_deg="x", power_dbm=None)
    c = trk.counters
    assert c.bad_elevation == 2 and c.bad_power == 2 and c.accepted == 2
    assert trk.update_bearing(3.0, 0, b, 2.0, (0.0, 0.0, 30.0), elevation_deg=math.nan, power_dbm=math.nan)
    assert trk.counters.bad_elevation == 2 and trk.counters.power_fused == 0


def test_time_backwards_is_rejected() -> None:
    m, trk = _fresh()
    truth = JammerTruth(m).position_xy(0.0)
    veh = np.array([0.0, 0.0, 30.0])
    b = math.degrees(math.atan2(truth[0, 1], truth[0, 0]))
    assert trk.update_bearing(10.0, 0, b, 2.0, veh)
    assert trk.update_bearing(9.0, 0, b, 2.0, veh) is False
    assert trk.update_bearing(10.0, 0, b, 2.0, veh) is False  # a duplicate
    assert trk.update_bearing(10.2, 0, b, 2.0, veh)
    c = trk.counters
    assert c.time_backwards == 1 and c.rate_limited == 1 and c.accepted == 2
    # other jammers keep their own clocks
    assert trk.update_bearing(5.0, 1, 45.0, 2.0, veh)


def test_one_stamp_hours_ahead_is_rejected_a_new_clock_is_adopted() -> None:
    m, trk = _fresh()
    truth = JammerTruth(m).position_xy(0.0)
    veh = np.array([0.0, 0.0, 30.0])
    b = math.degrees(math.atan2(truth[0, 1], truth[0, 0]))
    for k in range(10):
        assert trk.update_bearing(1.0 + 0.2 * k, 0, b, 2.0, veh)
    good = trk.estimate(0, 2.8)
    assert trk.update_bearing(2.9 + 3 * 3600.0, 0, b, 2.0, veh) is False  # a lone bogus stamp
    assert trk.update_bearing(3.0, 0, b, 2.0, veh)  # the old clock carries on
    assert trk.counters.time_jump == 1 and trk.counters.time_rebased == 0
    n = trk.config.time_confirm_n
    # A real jump (a long pause): after n consistent stamps the track adopts the new clock,
    # keeps its position and forgets its velocity.
    t_new = 3.0 + 3 * 3600.0
    results = [trk.update_bearing(t_new + 0.2 * k, 0, b, 2.0, veh) for k in range(n + 2)]
    assert results[: n - 1] == [False] * (n - 1) and all(results[n - 1 :])
    c = trk.counters
    assert c.time_rebased == 1 and c.time_jump == n
    after = trk.estimate(0, t_new + 0.2 * (n + 1))
    assert np.hypot(*(after.position - good.position)) < 50.0
    assert after.cov[2, 2] <= trk.config.speed_max_mps**2 + 1e-9
    assert after.radius_m >= 3.0 * trk.config.prior_sigma_m * 0.5
    # and a sensor reboot (time back to 0) is adopted the same way
    results = [trk.update_bearing(0.5 + 0.2 * k, 0, b, 2.0, veh) for k in range(n)]
    assert results[-1] and trk.counters.time_rebased == 2 and trk.counters.time_backwards == n - 1


def test_a_long_gap_forgets_the_velocity_in_the_estimate() -> None:
    m = _mission("paper-dynamic-jamming")
    f = _fly(m, 18, duration_s=20.0)
    e = f.tracker.estimate(0, 20.0 + 10 * 3600.0)
    assert np.all(e.velocity == 0.0)
    assert e.radius_m >= 3.0 * f.tracker.config.prior_sigma_m - 1e-9
    assert e.radius_m <= f.tracker.config.radius_max_m


def test_estimate_rejects_a_non_finite_time() -> None:
    _, trk = _fresh()
    with pytest.raises(ValueError, match="finite"):
        trk.estimate(0, math.nan)
    with pytest.raises(ValueError, match="horizon"):
        trk.estimate(0, 1.0, horizon_s=-1.0)


def test_a_flood_at_10_khz_keeps_memory_flat() -> None:
    m = _mission("paper-static-jamming", drop_priors=True)
    trk = JammerTracker(m)
    truth = JammerTruth(m).position_xy(0.0)
    rng = np.random.default_rng(19)
    n = 100_000
    dt = 1e-4
    t = np.arange(n) * dt
    vx, vy = 10.0 * t, 2.4 * t  # flying at 10 m/s towards the SN
    j = np.arange(n) % 2
    b = np.degrees(np.arctan2(truth[j, 1] - vy, truth[j, 0] - vx)) + 2.0 * rng.standard_normal(n)
    b = np.mod(b, 360.0)
    rows = list(zip(t.tolist(), j.tolist(), b.tolist(), vx.tolist(), vy.tolist(), strict=True))

    def burst(start: int, count: int) -> None:
        for tk, jk, bk, xk, yk in rows[start : start + count]:
            trk.update_bearing(tk, jk, bk, 2.0, (xk, yk, 30.0))

    burst(0, 70_000)  # the ring buffers fill, the tracks start, caches settle
    tracemalloc.start()
    try:
        before = tracemalloc.take_snapshot()
        burst(70_000, n - 70_000)  # traced: 3 s of flood may not leave memory behind
        after = tracemalloc.take_snapshot()
    finally:
        tracemalloc.stop()
    growth = sum(s.size_diff for s in after.compare_to(before, "filename") if "estimation" in str(s.traceback))
    assert growth < 64 * 1024, growth
    c = trk.counters
    assert c.received == n
    # at most one bearing per jammer per min_interval_s goes further than the cheap checks
    assert c.rate_limited >= n - 2 * (n * dt / trk.config.min_interval_s) - 4
    assert c.rejected == _dropped_with_a_reason(c)
    for track in trk._tracks:
        assert track.ring_o.shape[0] == trk.config.tri_buffer_len
        assert track.ring_len <= trk.config.tri_buffer_len


# -- MAVLink and config --------------------------------------------------------------


def test_update_from_a_jammer_bearing_message() -> None:
    m, trk = _fresh()
    truth = JammerTruth(m).position_xy(0.0)
    b = math.degrees(math.atan2(truth[1, 1], truth[1, 0]))
    msg = mavlink.MAVLink_jammer_bearing_message(1_500_000, 1, b, math.nan, 2.0, math.nan)
    assert trk.update_message(msg, (0.0, 0.0, 30.0))
    assert trk.counters.accepted == 1
    assert trk.update_message(object(), (0.0, 0.0, 30.0)) is False
    assert trk.counters.received == 2


def test_counters_snapshot_is_frozen_and_complete() -> None:
    _, trk = _fresh()
    c = trk.counters
    assert isinstance(c, TrackerCounters)
    with pytest.raises(AttributeError):
        c.received = 5  # type: ignore[misc]
    trk.update_bearing(1.0, 255, 0.0, 2.0, (0, 0, 30))
    assert c.bad_id == 0 and trk.counters.bad_id == 1


@pytest.mark.parametrize(
    "bad", [{"gate_nis": 0.0}, {"speed_max_mps": math.nan}, {"tri_min_inliers": 1}, {"static_prob": 1.0},
            {"radius_min_m": 10.0, "radius_max_m": 5.0}, {"accel_psd_m2ps3": math.inf}],
)  # fmt: skip
def test_config_rejects_nonsense(bad: dict[str, float]) -> None:
    with pytest.raises(ValueError, match="TrackerConfig"):
        TrackerConfig(**bad)  # type: ignore[arg-type]


# -- the SITL's own sensor model --------------------------------------------------


@pytest.mark.parametrize(("name", "limit_m"), [("paper-static-jamming", 10.0), ("paper-dynamic-jamming", 15.0)])
def test_bearings_from_the_sitl_sensor_converge(name: str, limit_m: float) -> None:
    """The SITL's exact payload (2 deg bearings; exact elevation and power, a tracker told it is calibrated):
    conventions agree, and at 60 s the error is <= 10 m, except for the circling j2 seen from 340 m (p90 over
    20 seeds: 10.9 m)."""
    from sitl.bearing import DirectionFinder
    from sitl.physics.channel import RadioChannel

    m = _mission(name)
    truth = JammerTruth(m)
    path = _mission_path(m, 10.0)
    for seed in (21, 22):
        sensor = DirectionFinder.exact(RadioChannel.from_mission(m), 2.0, np.random.default_rng(seed))
        trk = JammerTracker(m, config=EXACT_POWER)
        for k in range(1, 301):
            t = k / 5.0
            v = path(t)
            for s in sensor.measure(v, truth.position_xyh(t)):
                trk.update_bearing(t, s.jammer_id, s.bearing_deg, s.stddev_deg, v,
                                   elevation_deg=s.elevation_deg, power_dbm=s.power_dbm)  # fmt: skip
        c = trk.counters
        assert c.received == 600 and c.accepted >= 590  # a 3-sigma gate refuses ~0.3 % of good bearings
        assert c.power_fused == c.elevation_fused == c.accepted
        err = trk.error_m(60.0, truth.position_xy(60.0))
        assert err[0] <= 10.0 and err[1] <= limit_m, err


def test_a_vehicle_on_top_of_the_estimate_is_degenerate_not_fatal() -> None:
    m, trk = _fresh()
    prior = m.jammers[0].prior
    assert prior is not None
    assert trk.update_bearing(1.0, 0, 90.0, 2.0, (prior[0], prior[1], 30.0)) is False
    assert trk.counters.degenerate == 1
    before = trk.counters.accepted + trk.counters.gated
    used = trk.update_bearing(2.0, 0, 90.0, 0.0, (prior[0] - 50.0, prior[1] - 50.0, 30.0))
    # a reported sigma of 0 is raised to the floor, not refused: the bearing reaches the filter's gate
    assert trk.counters.bad_stddev == 0
    assert trk.counters.accepted + trk.counters.gated == before + 1
    assert used is (trk.counters.accepted == 1)


# -- learnt power noise -----------------------------------------------------------


def test_the_power_noise_is_learnt_from_rician_fading() -> None:
    """The tracker's power 1-sigma converges to the fading's actual spread, whatever it started from."""
    m = _mission("paper-static-jamming")
    kf = 10.0 ** (m.radio.rician_k_db / 10.0)
    rng = np.random.default_rng(5)
    h = math.sqrt(kf / (kf + 1.0)) + math.sqrt(0.5 / (kf + 1.0)) * (rng.standard_normal(20000)
                                                                    + 1j * rng.standard_normal(20000))
    spread_db = float(np.std(10.0 * np.log10(np.abs(h) ** 2)))
    for start_db in (0.5, 8.0):
        trk = JammerTracker(m, config=TrackerConfig(power_sigma_db=start_db))
        _fly(m, seed=3, duration_s=120.0, power=True, tracker=trk)
        for j in range(len(m.jammers)):
            learnt = trk.info(j).power_sigma_db
            assert 0.6 * spread_db <= learnt <= 1.6 * spread_db, (start_db, j, learnt, spread_db)


def test_a_precise_power_sensor_is_trusted_and_shrinks_the_range_error() -> None:
    """Noise-free power: the learnt sigma falls to the floor, the circling jammer's error drops, and the
    estimate's radius still contains the truth."""
    m = _mission("paper-dynamic-jamming")
    fixed = _fly(m, seed=2, duration_s=90.0, power=True, power_fading=False,
                 tracker=JammerTracker(m, config=replace(EXACT_POWER, adapt_power_noise=False)))
    learnt = _fly(m, seed=2, duration_s=90.0, power=True, power_fading=False,
                  tracker=JammerTracker(m, config=EXACT_POWER))
    floor = TrackerConfig().power_sigma_min_db
    assert all(learnt.tracker.info(j).power_sigma_db == pytest.approx(floor) for j in range(len(m.jammers)))
    last = slice(-30, None)
    assert float(np.median(learnt.errors[last])) < 0.7 * float(np.median(fixed.errors[last]))
    assert float(np.mean(learnt.inside[last])) >= 0.9


def test_the_turn_hypothesis_follows_a_circling_jammer() -> None:
    """The paper's circling jammer (j2): with the coordinated-turn model the bank puts its weight on it,
    and both the filtered and the 5 s-ahead estimates are closer to the truth than without it."""
    m = _mission("paper-dynamic-jamming")
    truth = JammerTruth(m)
    errs: dict[bool, tuple[float, float]] = {}
    for turn in (False, True):
        now_e, ahead_e = [], []
        for seed in (1, 2, 3):
            trk = JammerTracker(m, config=TrackerConfig(turn_model=turn))
            f = _fly(m, seed, duration_s=90.0, power=True, power_fading=False, tracker=trk)
            now_e.append(float(np.median(f.errors[-30:, 1])))
            est = trk.estimate(1, 95.0)
            ahead_e.append(float(np.hypot(*(est.position - truth.position_xy(95.0)[1]))))
            if turn:
                ekf = trk._tracks[1].ekf
                assert ekf is not None and len(ekf.models) == 3
                assert float(ekf.mu[2]) > 0.5, ekf.mu  # the circle is explained by the turn model
        errs[turn] = (float(np.mean(now_e)), float(np.mean(ahead_e)))
    assert errs[True][0] < 0.8 * errs[False][0], errs
    assert errs[True][1] < errs[False][1], errs


@pytest.mark.parametrize("bias_db", [3.0, -3.0])
def test_a_biased_payload_is_learnt_and_does_not_move_the_jammers(bias_db: float) -> None:
    """Faded power readings 3 dB off (a payload's calibration): the bias state learns the offset and the
    static jammers end within a few metres; a tracker that believes the payload calibrated is pulled off
    in range by tens of metres (the bias taken for a range of 10^(3/20) = 1.41 times the true one)."""
    m = _mission("paper-static-jamming")
    learnt = _fly(m, 4, power=True, power_bias_db=bias_db)
    trusted = _fly(m, 4, power=True, power_bias_db=bias_db, tracker=JammerTracker(m, config=CALIBRATED))
    ekf = learnt.tracker._tracks[0].ekf
    assert ekf is not None
    b, b_var = ekf.bias()
    assert b == pytest.approx(bias_db, abs=max(1.0, 3.0 * math.sqrt(b_var)))
    assert float(np.max(learnt.errors[-1])) <= 10.0, learnt.errors[-1]
    assert float(np.max(trusted.errors[-1])) >= 3.0 * float(np.max(learnt.errors[-1])), trusted.errors[-1]
    assert np.all(learnt.inside[-1])


def test_one_payloads_bias_is_learnt_once_for_all_its_jammers() -> None:
    """A static jammer fixes the payload's 3 dB bias; a jammer moving past a vehicle that flies straight
    cannot tell its range from that bias on its own. Sharing the bias (one payload, one calibration) brings
    the moving one in, and the static one's bias is not made more certain by its own evidence coming back
    (each track passes on its own readings only, its prior taken out)."""
    motion = {"j1": {"type": "static", "position": [300.0, 160.0]},
              "j2": {"type": "waypoints", "points": [[0.0, 100.0, 200.0], [60.0, 460.0, 200.0]],
                     "repeat": "pingpong"}}  # fmt: skip
    m = _mission("paper-static-jamming", motion=motion)
    path = _path([(0.0, 0.0, 30.0), (500.0, 0.0, 30.0)], 8.0)
    final: dict[bool, list[float]] = {True: [], False: []}
    for seed in range(1, 7):
        static_var = {}
        for share in (True, False):
            trk = JammerTracker(m, config=replace(TrackerConfig(), share_payload_bias=share))
            f = _fly(m, seed, power=True, power_bias_db=3.0, path=path, tracker=trk)
            final[share].append(float(f.errors[-1, 1]))
            ekf = f.tracker._tracks[0].ekf
            assert ekf is not None
            b, static_var[share] = ekf.bias()
            # the fading's log-mean is modelled: the static track's bias is the payload's
            assert b == pytest.approx(3.0, abs=max(0.5, 3.0 * math.sqrt(static_var[share])))
            assert float(f.errors[-1, 0]) <= 3.0
        assert static_var[True] >= 0.9 * static_var[False], static_var
    assert np.median(final[True]) <= 0.8 * np.median(final[False]), final  # measured: 27 m against 38 m


def test_the_log_mean_of_rician_fading_matches_its_draws() -> None:
    """E[10 log10 |h|²] in closed form against a million draws, and its limits (Rayleigh: -10 γ / ln 10 dB)."""
    from companion.estimation.ekf import rician_db_mean

    rng = np.random.default_rng(0)
    for k_db in (0.0, 6.0, 10.0, 20.0):
        k = 10.0 ** (k_db / 10.0)
        h = math.sqrt(k / (k + 1.0)) + math.sqrt(0.5 / (k + 1.0)) * (rng.standard_normal(10**6)
                                                                    + 1j * rng.standard_normal(10**6))
        assert rician_db_mean(k_db) == pytest.approx(float(np.mean(10.0 * np.log10(np.abs(h) ** 2))), abs=0.02)
    assert rician_db_mean(-50.0) == pytest.approx(-10.0 * float(np.euler_gamma) / math.log(10.0), abs=1e-3)
    assert rician_db_mean(60.0) == pytest.approx(0.0, abs=1e-5)


def test_a_bearing_inside_the_gate_that_may_be_a_reflection_moves_the_state_less() -> None:
    """The one-measurement PDA update: x + β K ν, P − β K S Kᵀ + β(1 − β) ν² K Kᵀ (β the inlier probability)."""
    from companion.estimation.ekf import BearingEkf, Innovation

    x0, p0 = np.array([100.0, 0.0, 0.0, 0.0]), np.diag([400.0, 400.0, 1.0, 1.0])
    inn = Innovation(nu=0.2, hx=0.0, hy=0.01, r_var=0.035**2)
    full, soft, prior = BearingEkf(x0, p0, 0.0), BearingEkf(x0, p0, 0.0), BearingEkf(x0, p0, 0.0)
    full.apply(inn)
    soft.apply(inn, 0.4)
    ph = prior.p[:, 1] * inn.hy
    k = ph / (float(ph[1] * inn.hy) + inn.r_var)
    assert soft.x == pytest.approx(prior.x + 0.4 * k * inn.nu)
    assert abs(soft.x[1]) < abs(full.x[1])
    assert soft.p == pytest.approx(prior.p - 0.4 * np.outer(k, ph) + 0.4 * 0.6 * inn.nu**2 * np.outer(k, k))
    assert soft.p[1, 1] > full.p[1, 1]


def test_an_rssi_only_payload_refines_a_prior_and_cannot_start_a_track() -> None:
    """Power readings with no bearing (NaN): fused into a track that has a prior; without a prior they are
    counted and dropped (an RSSI receiver cannot triangulate)."""
    m = _mission("paper-static-jamming")
    truth = JammerTruth(m)
    true0 = truth.position_xy(0.0)
    # Priors 40 m off the truth: the power alone must bring them in.
    raw = m.model_dump()
    for i, j in enumerate(raw["jammers"]):
        j["prior"] = [float(true0[i][0]) + 40.0, float(true0[i][1]) - 20.0]
    m = parse_mission(raw)
    trk = JammerTracker(m, config=CALIBRATED)
    path = _mission_path(m, 10.0)
    kf = 10.0 ** (m.radio.rician_k_db / 10.0)
    rng = np.random.default_rng(3)
    for k in range(1, 301):
        t = k / 5.0
        v = path(t)
        for j, jam in enumerate(m.jammers):
            q = truth.position_xy(t)[j]
            d = math.sqrt((q[0] - v[0]) ** 2 + (q[1] - v[1]) ** 2 + (jam.height_m - v[2]) ** 2)
            h = math.sqrt(kf / (kf + 1.0)) + math.sqrt(0.5 / (kf + 1.0)) * complex(*rng.standard_normal(2))
            pw = 10.0 * math.log10(jam.tx_power_mw * m.radio.mu0 * abs(h) ** 2 / d**m.radio.path_loss_exponent)
            trk.update_bearing(t, j, math.nan, math.nan, v, power_dbm=pw)
    c = trk.counters
    assert c.bad_bearing == 0 and c.bad_stddev == 0
    assert c.accepted > 0.9 * c.received and c.power_fused == c.accepted
    final = trk.error_m(60.0, truth.position_xy(60.0))
    off = math.hypot(40.0, 20.0)
    assert np.all(final < off) and float(np.mean(final)) < 0.5 * off, final  # 10 and 33 m of 45 m here
    no_prior = _mission("paper-static-jamming", drop_priors=True)
    blind = JammerTracker(no_prior)
    assert not blind.update_bearing(1.0, 0, math.nan, math.nan, (0.0, 0.0, 30.0), power_dbm=-60.0)
    assert blind.counters.power_only_unused == 1 and blind.status(0) is TrackStatus.UNKNOWN
    assert not blind.update_bearing(1.5, 0, math.nan, 2.0, (0.0, 0.0, 30.0))  # neither bearing nor power
    assert blind.counters.bad_bearing == 1


def test_two_payloads_at_one_stamp_are_both_used_and_only_the_first_ones_power() -> None:
    """Two direction finders report the same jammer at the same time stamp: both bearings are fused (not a
    duplicate), and the track's single bias state stays with the first payload's power."""
    m = _mission("paper-static-jamming")
    trk = JammerTracker(m)
    v = (0.0, 0.0, 30.0)
    for k in range(1, 11):
        t = k * 0.2
        assert trk.update_bearing(t, 0, 62.0, 2.0, v, power_dbm=-50.0, source=158)
        assert trk.update_bearing(t, 0, 62.5, 2.0, v, power_dbm=-47.0, source=25)
    c = trk.counters
    assert c.accepted == 20 and c.rate_limited == 0
    assert c.power_fused + c.power_gated == 10 and c.power_other_source == 10
    assert trk.update_bearing(2.0, 0, 62.0, 2.0, v, source=158) is False  # a true duplicate still is one
    assert trk.counters.rate_limited == 1
    # An RSSI-only reading of the second payload cannot be fused (its bias is not the track's); a NaN
    # bearing with an absurd power is no reading at all.
    assert trk.update_bearing(2.4, 0, math.nan, math.nan, v, power_dbm=-47.0, source=25) is False
    assert trk.counters.power_only_unused == 1
    for junk in (math.inf, 1e9, math.nan, "x"):
        before = trk.counters.bad_bearing
        assert trk.update_bearing(2.6, 0, math.nan, math.nan, v, power_dbm=junk, source=158) is False
        assert trk.counters.bad_bearing == before + 1
    assert trk.counters.rejected == _dropped_with_a_reason(trk.counters)


def test_a_jammer_its_payload_stops_hearing_is_lost_and_found_again() -> None:
    """A track ends with its detections: j2 goes silent while the payload keeps reporting j1, so after
    lost_after_s it is LOST and left out of the plans' estimates; heard again, it starts afresh. A payload
    that falls silent altogether ends nothing (its link, not the jammers)."""
    m = _mission("paper-static-jamming")
    truth = JammerTruth(m)
    path = _mission_path(m, 5.0)
    trk = JammerTracker(m)
    limit = trk.config.lost_after_s

    def reading(t: float, j: int) -> None:
        v, q = path(t), truth.position_xy(t)[j]
        b = math.degrees(math.atan2(q[1] - v[1], q[0] - v[0])) % 360.0
        trk.update_bearing(t, j, b, 2.0, v)

    t = 0.0
    for k in range(1, 101):  # 20 s of both
        t = k / 5.0
        reading(t, 0)
        reading(t, 1)
    assert [trk.status(j) for j in range(2)] == [TrackStatus.TRACKING] * 2
    for k in range(1, round(5 * (limit + 2.0))):  # j1 only, for longer than the limit
        reading(t + k / 5.0, 0)
        if k / 5.0 < limit:
            assert trk.status(1) is TrackStatus.TRACKING
    t += round(5 * (limit + 2.0)) / 5.0
    assert trk.status(1) is TrackStatus.LOST and trk.info(1).status is TrackStatus.LOST
    assert [e.index for e in trk.known_estimates(t)] == [0] and trk.counters.lost == 1
    reading(t + 0.2, 1)  # heard again: from its prior, tracking
    assert trk.status(1) is TrackStatus.TRACKING and trk.counters.found_again == 1
    # The whole payload silent for longer than the limit (within max_predict_s), then back: its first
    # reading (of j1) does not end j2, whose reading follows.
    t += 0.2 + 0.5 * (limit + trk.config.max_predict_s)
    reading(t, 0)
    assert trk.status(1) is TrackStatus.TRACKING and trk.counters.time_jump == 0
    reading(t, 1)
    assert [trk.status(j) for j in range(2)] == [TrackStatus.TRACKING] * 2 and trk.counters.lost == 1
