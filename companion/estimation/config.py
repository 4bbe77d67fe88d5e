"""Tuning of the jammer tracker, one frozen dataclass with documented defaults.

The paper assumes the jammers' positions are known "from the radiation source"
(Section 2); these numbers size the bearing-only tracker that supplies them.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["TrackerConfig"]


@dataclass(frozen=True, slots=True)
class TrackerConfig:
    """Parameters of :class:`~companion.estimation.tracker.JammerTracker`.

    Motion model (nearly-constant velocity, white acceleration):

    * ``accel_psd_m2ps3`` / ``velocity_tau_s`` -- the moving model's velocity is an
      Ornstein-Uhlenbeck process (:func:`companion.estimation.ekf.predict_ou`): white
      acceleration of PSD q, decaying towards 0 with time constant τ, so its stationary
      spread is √(q τ / 2) (4.0 and 10 s: 4.5 m/s). A loitering jammer (a patrol, a circle)
      reverses within seconds; without the decay (τ = inf, the nearly-constant-velocity model)
      a velocity estimated wrongly carried the position away while the range was unobservable:
      with faded and biased power the paper's circling jammer ended 130 m off (p95 of the final
      error 162 m against 108 m with the decay, ``bench.sensing``). A jammer that keeps its
      course is the turn model's (ω = 0 is straight flight).
    * ``speed_max_mps`` -- fastest plausible jammer; the velocity estimate is
      projected back inside it and it sizes the velocity prior.
    * ``static_prob`` / ``log_odds_max`` / ``static_walk_m2ps`` -- the prior probability
      that a jammer is static (:mod:`companion.estimation.multimodel`), the clip of the
      static-vs-moving log-odds (e^-7 ≈ 0.1 %: a model can come back within a few
      bearings), and the random walk (m²/s) of a static jammer's position.
      ``reseed_sigma_m``: a model with no weight left is restarted from the other one
      once that one's position 1-sigma is below this.

    * ``turn_model`` -- a third, coordinated-turn hypothesis (:mod:`companion.estimation.turn`)
      for circling jammers, with its own small white acceleration ``turn_accel_psd_m2ps3``,
      a random walk of the turn rate ``turn_rate_psd_rad2ps3`` (rad²/s³) and a prior
      1-sigma ``turn_rate_sigma_rps`` on it (0.3 rad/s: a 10 m/s jammer on a 33 m circle).

    Initialisation:

    * ``prior_sigma_m`` -- 1-sigma of a mission ``prior`` position (large: a prior
      is a guess); also the position uncertainty after a very long gap.
    * ``tri_*`` -- triangulation of jammers without a prior: bearings kept at most
      every ``tri_min_interval_s`` in a ring of ``tri_buffer_len`` within the last
      ``tri_window_s``; a fix needs ``tri_min_inliers`` consistent bearings whose
      directions differ by at least ``tri_min_angle_deg``, a fitted 1-sigma of at most
      ``tri_max_rel_sigma`` times its range, a position 1-sigma (with the jammer's possible
      motion) of at most ``tri_max_sigma_m`` and a range of at most ``max_range_m``.

    Robustness:

    * ``gate_nis`` -- an innovation with ν²/S above this is an outlier
      (chi-square, 1 dof: 9.0 is the 3-sigma gate, 0.27 % false rejections).
    * ``bearing_outlier_prob`` -- the chance that a bearing inside the gate is still an outlier
      (a multipath reflection, 5 % on a real DF array): such a bearing is fused with the weight
      of its probability of being genuine (:meth:`MultiModelFilter.update`); 0 trusts the gate alone.
    * ``reacquire_after_n`` consecutive gated bearings mean the filter, not the
      sensor, is wrong: the covariance is multiplied by ``reacquire_inflation``.
    * ``min_interval_s`` -- bearings of one jammer closer in time than this are
      dropped (duplicates and floods; correlated bearings must not be fused as
      independent ones). 5 ms allows a 200 Hz sensor.
    * ``max_predict_s`` -- a gap longer than this is not predicted through: the
      velocity is forgotten and the position uncertainty reset to ``prior_sigma_m``.
    * ``lost_after_s`` -- a jammer its payload has not reported for this long, while the payload
      kept reporting the others, is LOST (switched off, or gone): its track ends and the planner
      leaves it out, until it is heard again. 30 s is 150 missed readings at 5 Hz; a jammer within a
      few km is far above a direction finder's sensitivity (a 5 W jammer at 1 km: about -61 dBm).
    * ``time_confirm_n`` -- a time stamp that goes backwards, or jumps ahead by more
      than ``max_predict_s``, is rejected unless this many consecutive messages agree
      on the new time base (sensor reboot, long pause); then the track is re-based.
    * ``stddev_min_deg`` / ``stddev_max_deg`` -- a reported bearing 1-sigma is
      raised to the floor (no sensor is perfect; protects against 0) and rejected
      above the ceiling (useless).
    * ``bearing_abs_max_deg`` -- bearings are wrapped into [0, 360); beyond this
      magnitude they are garbage and rejected.

    Range information besides bearings (fused only with an accepted bearing):

    * ``use_elevation`` -- fuse ``elevation_deg`` when measured (σ = the bearing's σ);
      informative only when the vehicle and the jammer fly at different heights.
    * ``use_power`` / ``power_sigma_db`` -- fuse ``power_dbm`` through the path loss of
      (6)-(7) with the mission's jammer power, μ0 and α; 1-sigma of fading plus
      unmodelled antenna gains. 3 dB is generous for Rician K = 10 dB fading.
      With ``adapt_power_noise`` it is only the starting value: the tracker learns the
      payload's actual power noise from the innovations (forgetting factor
      ``power_noise_forgetting`` ≈ 1 / samples remembered), kept within
      [``power_sigma_min_db``, ``power_sigma_max_db``]; the floor keeps a payload that
      looks perfect from making the filter over-confident.
    * ``power_bias_sigma_db`` / ``power_bias_walk_db2ps`` -- the readings' bias b, a state of
      every model (:mod:`companion.estimation.ekf`): prior 0 ± this (a payload's calibration,
      ±3 dB is typical, and the jammer's actual EIRP against the mission's ``tx_power_mw``),
      drifting by this many dB²/s (temperature, antenna pattern; 1e-4: 1 dB in about 3 h).
      ``share_payload_bias``: one payload's readings of every jammer share its calibration, so each
      track also takes in what the payload's other tracks learnt of it (every
      ``bias_share_interval_s``, and exactly at the output, :meth:`JammerTracker._with_payload_bias`),
      each passing on its own readings only; a jammer moving past a vehicle that flies straight
      cannot separate its range from the bias by itself. ``jammer_eirp_sigma_db`` is how far one
      jammer's EIRP may differ from the mission's ``tx_power_mw`` (the planner takes it as exact).
      0.5 dB, chosen by ``bench.sensing`` over the shipped missions (20 seeds, default payload):
      without sharing multi-sensor ends 40 / 88 m off (median / p95), with 0.5 dB 20 / 46 m; 0.3 dB
      gains little more (17 / 43 m) and let one static-jamming seed end 242 m off on a wrong shared bias.
    * ``fading_log_mean`` -- in dB a Rician-faded reading averages below the path loss by
      :func:`~companion.estimation.ekf.rician_db_mean` of the mission's K (-0.41 dB at K = 10 dB);
      off for a payload that reports unfaded (or well averaged) power.

    Output:

    * ``radius_sigma`` -- ``radius_m`` = this many sigmas of the largest axis of the
      position covariance, at least ``radius_min_m``, at most ``radius_max_m``.
    """

    accel_psd_m2ps3: float = 4.0
    velocity_tau_s: float = 10.0
    speed_max_mps: float = 10.0
    static_prob: float = 0.5
    log_odds_max: float = 7.0
    reseed_sigma_m: float = 10.0
    static_walk_m2ps: float = 0.01
    turn_model: bool = True
    turn_accel_psd_m2ps3: float = 0.05
    turn_rate_psd_rad2ps3: float = 1e-4
    turn_rate_sigma_rps: float = 0.3
    prior_sigma_m: float = 100.0
    max_range_m: float = 5000.0
    min_range_m: float = 1.0

    tri_buffer_len: int = 48
    tri_min_interval_s: float = 0.2
    tri_window_s: float = 6.0
    tri_min_inliers: int = 5
    tri_min_inlier_fraction: float = 0.6
    tri_min_angle_deg: float = 8.0
    tri_max_sigma_m: float = 60.0
    tri_max_rel_sigma: float = 0.2
    tri_attempt_interval_s: float = 0.5

    gate_nis: float = 9.0
    bearing_outlier_prob: float = 0.05
    reacquire_after_n: int = 10
    reacquire_inflation: float = 4.0
    min_interval_s: float = 0.005
    max_predict_s: float = 60.0
    lost_after_s: float = 30.0
    time_confirm_n: int = 5
    stddev_min_deg: float = 0.2
    stddev_max_deg: float = 45.0
    bearing_abs_max_deg: float = 3600.0
    use_elevation: bool = True
    use_power: bool = True
    power_sigma_db: float = 3.0
    fading_log_mean: bool = True
    adapt_power_noise: bool = True
    power_sigma_min_db: float = 0.5
    power_sigma_max_db: float = 10.0
    power_noise_forgetting: float = 0.02
    power_bias_sigma_db: float = 3.0
    power_bias_walk_db2ps: float = 1e-4
    jammer_eirp_sigma_db: float = 0.5
    share_payload_bias: bool = True
    bias_share_interval_s: float = 1.0

    radius_sigma: float = 3.0
    radius_min_m: float = 1.0
    radius_max_m: float = 2000.0

    def __post_init__(self) -> None:
        positive = (
            "accel_psd_m2ps3", "speed_max_mps", "log_odds_max", "reseed_sigma_m", "static_walk_m2ps",
            "turn_accel_psd_m2ps3", "turn_rate_psd_rad2ps3", "turn_rate_sigma_rps",
            "prior_sigma_m", "max_range_m", "min_range_m", "tri_min_interval_s", "tri_window_s",
            "tri_min_angle_deg", "tri_max_sigma_m", "tri_max_rel_sigma", "gate_nis", "reacquire_inflation",
            "max_predict_s", "stddev_min_deg", "stddev_max_deg", "bearing_abs_max_deg", "power_sigma_db",
            "power_sigma_min_db", "power_sigma_max_db", "power_noise_forgetting", "power_bias_sigma_db",
            "jammer_eirp_sigma_db",
            "radius_sigma", "radius_min_m", "radius_max_m",
        )  # fmt: skip
        for name in positive:
            value = getattr(self, name)
            if not value > 0 or value != value or value == float("inf"):
                raise ValueError(f"TrackerConfig.{name} must be a finite number > 0, got {value!r}")
        for name in ("tri_buffer_len", "tri_min_inliers", "reacquire_after_n", "time_confirm_n"):
            if getattr(self, name) < 1:
                raise ValueError(f"TrackerConfig.{name} must be >= 1")
        if self.tri_min_inliers < 2 or self.tri_buffer_len < self.tri_min_inliers:
            raise ValueError("TrackerConfig: need 2 <= tri_min_inliers <= tri_buffer_len")
        if self.stddev_min_deg > self.stddev_max_deg or self.radius_min_m > self.radius_max_m:
            raise ValueError("TrackerConfig: minimum above maximum")
        if not self.velocity_tau_s > 0:  # inf: the nearly-constant-velocity model
            raise ValueError("TrackerConfig.velocity_tau_s must be > 0 (inf allowed)")
        if not 0 <= self.bearing_outlier_prob < 1:
            raise ValueError("TrackerConfig.bearing_outlier_prob must be in [0, 1)")
        if self.min_interval_s < 0 or self.tri_attempt_interval_s < 0 or not self.power_bias_walk_db2ps >= 0:
            raise ValueError("TrackerConfig: intervals must be >= 0")
        if self.power_sigma_min_db > self.power_sigma_max_db or self.power_noise_forgetting > 1:
            raise ValueError("TrackerConfig: power noise bounds inverted or forgetting factor above 1")
        if not 0 < self.static_prob < 1:
            raise ValueError("TrackerConfig.static_prob must be in (0, 1)")
        if not 0 < self.tri_min_inlier_fraction <= 1:
            raise ValueError("TrackerConfig.tri_min_inlier_fraction must be in (0, 1]")
