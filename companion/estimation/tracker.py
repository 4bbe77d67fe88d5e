"""Jammer tracking from JAMMER_BEARING messages (docs/mavlink.md): one bearing EKF per mission jammer.

The paper takes the jammers' positions as known from "location technology
according to the radiation source" (Section 2, refs. [26, 27]) and feeds them to
the SINR model (7) and the corridors of Algorithm 1; this module is that
technology for a direction-finding payload. Per jammer:

* two EKFs of (x, y, vx, vy) at the jammer's known height (:mod:`companion.estimation.ekf`),
  one static and one nearly-constant-velocity, weighed by how well each explains the
  bearings (:mod:`companion.estimation.multimodel`); the estimate is their mixture.
  Azimuths are the measurement; elevation and received power, when the payload
  reports them, add range information;
* initialised from the mission ``prior`` (σ = ``prior_sigma_m``, velocity 0 ± speed_max),
  or, without a prior, by robust triangulation (:mod:`companion.estimation.triangulation`)
  of bearings taken along the vehicle's path. Until then the track is
  :attr:`TrackStatus.UNKNOWN`;
* defended against bad input: every message is validated, and anything unusable
  is dropped and counted in :attr:`JammerTracker.counters` -- :meth:`JammerTracker.update_bearing`
  never raises.

Unknown jammers: :meth:`JammerTracker.estimates` still returns one
:class:`~companion.planning.types.JammerEstimate` per mission jammer, in mission
order. An unknown jammer's estimate sits at the centre of the mission box with a
``radius_m`` reaching every corner of the box (and a matching covariance), so a
planner that cuts corridors against ``radius_m`` is cautious without special
cases. Use :meth:`JammerTracker.status` (or :meth:`JammerTracker.known_estimates`)
to tell such a placeholder from a real track.

Times are vehicle seconds passed in by the caller (no clock inside).
"""

from __future__ import annotations

import enum
import math
import operator
from dataclasses import dataclass, fields
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.estimation.bearing import wrap_deg
from companion.estimation.config import TrackerConfig
from companion.estimation.ekf import bearing_innovation, elevation_innovation, power_innovation, rician_db_mean
from companion.estimation.multimodel import MultiModelFilter
from companion.estimation.triangulation import Bearings, Fix, TriangulationLimits, triangulate
from companion.estimation.turn import TurnEkf
from companion.planning.types import JammerEstimate
from uavdc.mission import MAX_COORD_M, Mission

__all__ = ["JammerTracker", "TrackInfo", "TrackStatus", "TrackerCounters", "source_of"]

FloatArray = NDArray[np.float64]


class TrackStatus(enum.Enum):
    """Whether a jammer's estimate comes from a filter or is the whole-box placeholder."""

    UNKNOWN = "unknown"  # no prior and no triangulation yet
    TRACKING = "tracking"  # the EKF runs (from the prior or a triangulation)
    # Its payload kept reporting other jammers but not this one for lost_after_s (switched off, gone):
    # left out of the plans like an UNKNOWN one, and started afresh when it is heard again.
    LOST = "lost"


@dataclass(frozen=True, slots=True)
class TrackerCounters:
    """How many messages went where (a snapshot; every rejection has its own reason).

    ``received`` = ``accepted`` + ``buffered`` + every rejection counter.
    ``wrapped`` (bearings outside [0, 360) that were folded in), the elevation and
    power counters (optional fields of a message), ``triangulated``, ``dropped``,
    ``reacquired`` and ``time_rebased`` count events, not messages.
    """

    received: int = 0
    accepted: int = 0  # fused into an EKF
    buffered: int = 0  # kept for the triangulation of an unknown jammer
    thinned: int = 0  # unknown jammer, too soon after the last kept bearing
    bad_id: int = 0
    bad_time: int = 0  # NaN, inf or negative time stamp
    bad_bearing: int = 0  # NaN (without a power reading), inf or absurdly large
    bad_stddev: int = 0  # NaN, inf, < 0 or above stddev_max_deg (0 is raised to stddev_min_deg)
    bad_vehicle: int = 0  # vehicle position not 3 finite numbers within the mission range
    time_backwards: int = 0
    time_jump: int = 0  # ahead by more than max_predict_s, not (yet) confirmed
    rate_limited: int = 0  # closer than min_interval_s to the last used bearing (duplicates, floods)
    gated: int = 0  # innovation outside the NIS gate (outliers)
    degenerate: int = 0  # the vehicle is on top of the estimate: no bearing geometry
    internal_error: int = 0  # a numerical failure inside the filter; the message is dropped
    wrapped: int = 0
    bad_elevation: int = 0  # elevation not NaN but unusable (inf, beyond ±90): the field is ignored
    bad_power: int = 0  # power not NaN but unusable (inf, absurd): the field is ignored
    elevation_fused: int = 0
    elevation_gated: int = 0
    power_fused: int = 0
    power_gated: int = 0
    power_other_source: int = 0  # power of a second payload (the track's bias is the first one's): not fused
    # An RSSI-only reading (no bearing) dropped: no track yet (no prior), or a second payload's power.
    power_only_unused: int = 0
    triangulated: int = 0
    dropped: int = 0  # triangulated tracks the bearings kept contradicting, back to UNKNOWN
    reacquired: int = 0
    time_rebased: int = 0
    lost: int = 0  # tracks ended: their payload heard the other jammers but not them for lost_after_s
    found_again: int = 0  # lost tracks heard again (started afresh)

    @property
    def rejected(self) -> int:
        """Messages not used at all (everything but ``accepted`` and ``buffered``)."""
        return self.received - self.accepted - self.buffered


_COUNTER_NAMES = tuple(f.name for f in fields(TrackerCounters))
_POWER_ABS_MAX_DBM = 250.0  # a power reading beyond this magnitude is garbage
# A payload that reported nothing for this long had a gap (its link, a reboot): the silence of a
# jammer is counted only from when the payload was heard again.
PAYLOAD_GAP_S = 5.0


@dataclass(frozen=True, slots=True)
class TrackInfo:
    """What a status page or a log wants to know about one jammer's track."""

    index: int
    status: TrackStatus
    origin: str  # "prior", "triangulation" or "none" (UNKNOWN)
    static_probability: float  # weight of the static hypothesis (NaN while UNKNOWN)
    last_bearing_s: float | None  # time of the last bearing that passed the time checks
    power_sigma_db: float = math.nan  # the power noise learnt so far (NaN: no power fused yet)


def source_of(msg: Any) -> int:
    """The payload a reading came from: its MAVLink component (0 when the message does not say)."""
    get = getattr(msg, "get_srcComponent", None)
    return int(get()) if callable(get) else 0


def _is_number(value: Any) -> bool:
    """A finite real number (an optional field that was measured)."""
    v = _as_float(value, None)
    return v is not None and math.isfinite(v)


def _as_float(value: Any, default: float | None = math.nan) -> Any:
    """``float(value)``, or ``default`` for anything that is not a number (strings, None, objects)."""
    if isinstance(value, str | bytes):
        return default  # float("2") would parse, but a sensor sends numbers, never text
    try:
        return float(value)
    except (TypeError, ValueError, OverflowError):
        return default


class _Track:
    """Mutable per-jammer state: the filter, or the triangulation ring buffer before it."""

    __slots__ = (
        "bias_prior",
        "bias_shared_t",
        "ekf",
        "gate_streak",
        "height_m",
        "index",
        "last_attempt_t",
        "last_kept_t",
        "last_t",
        "last_t_of",
        "lost",
        "power_source",
        "power_var_db2",
        "prior",
        "ring_b",
        "ring_len",
        "ring_next",
        "ring_o",
        "ring_s",
        "ring_t",
        "time_streak",
        "time_streak_last",
        "triangulated",
    )  # fmt: skip

    def __init__(self, index: int, height_m: float, buffer_len: int) -> None:
        self.index = index
        self.height_m = height_m
        self.ekf: MultiModelFilter | None = None
        self.prior: tuple[float, float] | None = None
        self.last_t_of: dict[int, float] = {}  # per payload (MAVLink component): its last reading's time
        # The payload whose power the track's bias state describes (one bias per track).
        self.power_source: int | None = None
        # The (mean dB, variance) the bias state started from: what the track knew of it before its own readings.
        self.bias_prior = (0.0, 1.0)
        self.bias_shared_t = -math.inf  # when the other tracks' evidence on the bias was last taken in
        self.last_t: float | None = None  # time of the last message that passed the time checks
        self.time_streak = 0
        self.time_streak_last = math.nan
        self.gate_streak = 0
        self.triangulated = False  # the filter started from a triangulation (not a mission prior)
        self.lost = False  # TrackStatus.LOST (see JammerTracker._end_silent_tracks)
        self.power_var_db2 = math.nan  # learnt variance of the power measurement (see _power_sigma_db)
        self.ring_o = np.zeros((buffer_len, 2))
        self.ring_b = np.zeros(buffer_len)
        self.ring_s = np.zeros(buffer_len)
        self.ring_t = np.zeros(buffer_len)
        self.ring_len = 0
        self.ring_next = 0
        self.last_kept_t = -math.inf
        self.last_attempt_t = -math.inf

    def clear_ring(self) -> None:
        # Refill from slot 0, so that the first ring_len slots are always the valid ones.
        self.ring_len = 0
        self.ring_next = 0
        self.last_kept_t = -math.inf
        self.last_attempt_t = -math.inf


class JammerTracker:
    """Bearing-only trackers of a mission's jammers.

    ``JammerTracker(mission, config=TrackerConfig())``; feed
    :meth:`update_bearing` (or :meth:`update_message`) and read
    :meth:`estimates` at the planner's time.
    """

    def __init__(self, mission: Mission, *, config: TrackerConfig | None = None) -> None:
        self.config = config if config is not None else TrackerConfig()
        cfg = self.config
        self._counts = dict.fromkeys(_COUNTER_NAMES, 0)
        self._tri_limits = TriangulationLimits(
            speed_max_mps=cfg.speed_max_mps, min_angle_deg=cfg.tri_min_angle_deg, min_inliers=cfg.tri_min_inliers,
            min_inlier_fraction=cfg.tri_min_inlier_fraction, max_sigma_m=cfg.tri_max_sigma_m,
            max_range_m=cfg.max_range_m, max_rel_sigma=cfg.tri_max_rel_sigma, gate_sigma=math.sqrt(cfg.gate_nis),
        )
        self._tracks: list[_Track] = []
        # Per payload: its last reading of any jammer, and since when it has reported without a gap.
        self._payload_last_t: dict[int, float] = {}
        self._payload_since: dict[int, float] = {}
        for i, jammer in enumerate(mission.jammers):
            track = _Track(i, float(jammer.height_m), cfg.tri_buffer_len)
            track.prior = None if jammer.prior is None else (float(jammer.prior[0]), float(jammer.prior[1]))
            self._restart(track, 0.0)
            self._tracks.append(track)
        # Received power at 1 m, dBm: P_j μ0 of (7); the path loss is d^-α.
        # In dB a faded reading averages below that by the fading's log-moment (-0.41 dB at K = 10 dB).
        fade_db = rician_db_mean(mission.radio.rician_k_db) if cfg.fading_log_mean else 0.0
        self._ref_dbm = [10.0 * math.log10(j.tx_power_mw * mission.radio.mu0) + fade_db for j in mission.jammers]
        self._alpha = float(mission.radio.path_loss_exponent)
        box = mission.box()
        self._box_centre = np.array([0.5 * (box.x_m[0] + box.x_m[1]), 0.5 * (box.y_m[0] + box.y_m[1])])
        self._box_radius_m = 0.5 * math.hypot(box.x_m[1] - box.x_m[0], box.y_m[1] - box.y_m[0])

    # -- input --------------------------------------------------------------

    @property
    def n_jammers(self) -> int:
        return len(self._tracks)

    @property
    def counters(self) -> TrackerCounters:
        return TrackerCounters(**self._counts)

    def update_message(self, msg: Any, vehicle_xyh: Any) -> bool:
        """Fuse a decoded JAMMER_BEARING message (``time_usec`` -> seconds); see :meth:`update_bearing`."""
        try:
            t_s = float(msg.time_usec) * 1e-6
            args = (msg.jammer_id, msg.bearing_deg, msg.stddev_deg)
        except (AttributeError, TypeError, ValueError, OverflowError):
            self._counts["received"] += 1
            self._counts["bad_time"] += 1
            return False
        source = source_of(msg)
        return self.update_bearing(
            t_s, args[0], args[1], args[2], vehicle_xyh,
            elevation_deg=getattr(msg, "elevation_deg", math.nan), power_dbm=getattr(msg, "power_dbm", math.nan),
            source=source,
        )  # fmt: skip

    def update_bearing(
        self, t_s: Any, jammer_id: Any, bearing_deg: Any, stddev_deg: Any, vehicle_xyh: Any, *,
        elevation_deg: Any = math.nan, power_dbm: Any = math.nan, source: int = 0,
    ) -> bool:  # fmt: skip
        """Fuse one bearing (deg, from north clockwise, vehicle to jammer) taken at ``t_s`` from ``vehicle_xyh``.

        ``elevation_deg`` and ``power_dbm`` (NaN = not measured, as in JAMMER_BEARING)
        add range information when present; they are fused only with an accepted bearing.
        A NaN bearing with a power is an RSSI-only reading. ``source`` names the payload
        (its MAVLink component): readings of several payloads at one time stamp are all used,
        and the power of the first payload that reports one for a track is fused (each track
        learns one bias, :mod:`companion.estimation.ekf`).
        Returns True when the bearing was used (fused, or kept for triangulation).
        Never raises: unusable input is counted in :attr:`counters` and dropped.
        """
        c = self._counts
        c["received"] += 1
        cfg = self.config
        # Cheap checks first, so a flood of garbage costs a few comparisons per message.
        try:
            idx = operator.index(jammer_id)
        except TypeError:
            idx = -1
        if isinstance(jammer_id, bool) or not 0 <= idx < len(self._tracks):
            c["bad_id"] += 1
            return False
        t = _as_float(t_s)
        if not (math.isfinite(t) and t >= 0.0):
            c["bad_time"] += 1
            return False
        b = _as_float(bearing_deg)
        # An RSSI receiver (power, no direction) reports a NaN bearing: its power alone is fused.
        rssi_only = (isinstance(b, float) and math.isnan(b) and cfg.use_power and _is_number(power_dbm)
                     and abs(float(power_dbm)) <= _POWER_ABS_MAX_DBM)  # fmt: skip
        if not rssi_only and not (math.isfinite(b) and abs(b) <= cfg.bearing_abs_max_deg):
            c["bad_bearing"] += 1
            return False
        sd = _as_float(stddev_deg)
        if not rssi_only and not (math.isfinite(sd) and 0.0 <= sd <= cfg.stddev_max_deg):  # 0 gets the floor
            c["bad_stddev"] += 1
            return False
        try:
            vx, vy, vh = vehicle_xyh  # plain unpacking: cheap, and any (3,) sequence or array works
            vx, vy, vh = float(vx), float(vy), float(vh)
        except (TypeError, ValueError, OverflowError):
            c["bad_vehicle"] += 1
            return False
        if not (abs(vx) <= MAX_COORD_M and abs(vy) <= MAX_COORD_M and abs(vh) <= MAX_COORD_M):  # NaN fails <=
            c["bad_vehicle"] += 1
            return False
        if not rssi_only and not 0.0 <= b < 360.0:
            c["wrapped"] += 1
            b = wrap_deg(b)
        track = self._tracks[idx]
        if not self._time_ok(track, t, source):
            return False
        if track.lost:
            track.lost = False
            c["found_again"] += 1
            self._restart(track, t)  # it may be anywhere now: from its prior, or triangulated afresh
        track.last_t_of[source] = t
        self._end_silent_tracks(track, t, source)
        if track.last_t is None and track.ekf is not None:
            track.ekf.set_time(t)  # a mission prior describes the jammer when its bearings start
        track.last_t = t
        xyh = np.array([vx, vy, vh])
        if cfg.use_power and _is_number(power_dbm):
            if track.power_source is None:
                track.power_source = source
            elif track.power_source != source:
                c["power_other_source"] += 1
                if rssi_only:
                    c["power_only_unused"] += 1
                    return False
                power_dbm = math.nan
        bearing_rad = math.radians(b)
        sigma_rad = math.radians(max(sd, cfg.stddev_min_deg))
        el = self._optional(elevation_deg, 90.0, "bad_elevation") if cfg.use_elevation else math.nan
        pw = self._optional(power_dbm, _POWER_ABS_MAX_DBM, "bad_power") if cfg.use_power else math.nan
        try:
            if rssi_only:
                return self._fuse_rssi(track, t, xyh, pw)
            if track.ekf is None:
                return self._buffer(track, t, bearing_rad, sigma_rad, xyh[0:2])
            return self._fuse(track.ekf, track, t, bearing_rad, sigma_rad, xyh, math.radians(el), pw)
        except (ArithmeticError, ValueError, np.linalg.LinAlgError):
            # The filter may be half-updated: restart it rather than keep a poisoned state.
            c["internal_error"] += 1
            self._restart(track, t)
            return False

    def _end_silent_tracks(self, heard: _Track, t: float, source: int) -> None:
        """End the tracks that payload ``source`` has stopped hearing while it still hears ``heard``.

        A jammer that is switched off (or leaves) sends nothing, and a track kept alive on its last
        estimate would keep cutting corridors around a jammer that is not there. Silence of the whole
        payload (its link, its power) says nothing about one jammer: only a payload that keeps
        reporting others ends a track. A silent track is only ended, not trusted to be gone for good:
        the next reading of that jammer starts it afresh.
        """
        limit = self.config.lost_after_s
        prev = self._payload_last_t.get(source)
        if prev is None or not prev <= t <= prev + PAYLOAD_GAP_S:
            self._payload_since[source] = t  # the payload was silent (or its clock moved): hearing resumes now
        self._payload_last_t[source] = t
        since = self._payload_since[source]
        for other in self._tracks:
            if other is heard or other.lost or (other.ekf is None and not other.ring_len):
                continue
            last = other.last_t_of.get(source)
            if last is None or t - max(last, since) <= limit:
                continue
            if any(t - u <= limit for u in other.last_t_of.values()):
                continue  # another payload still hears it (same clock: the vehicle's)
            other.lost = True
            other.ekf = None
            other.triangulated = False
            other.clear_ring()
            self._counts["lost"] += 1

    def _restart(self, track: _Track, t: float) -> None:
        """Back to the mission prior (or UNKNOWN without one)."""
        cfg = self.config
        track.triangulated = False
        track.gate_streak = 0
        track.power_source = None
        track.clear_ring()
        if track.prior is None:
            track.ekf = None
            return
        x0 = np.array([track.prior[0], track.prior[1], 0.0, 0.0])
        p0 = np.diag([cfg.prior_sigma_m**2] * 2 + [cfg.speed_max_mps**2] * 2)
        track.ekf = self._bank(x0, p0, t)
        track.bias_prior = (0.0, cfg.power_bias_sigma_db**2)
        track.bias_shared_t = -math.inf

    def _time_ok(self, track: _Track, t: float, source: int) -> bool:
        """Order, rate and jump checks on one jammer's time stamps; re-bases on a confirmed new clock."""
        cfg = self.config
        c = self._counts
        last = track.last_t
        if last is None:
            return True
        if last <= t <= last + cfg.max_predict_s:
            track.time_streak = 0
            if t - track.last_t_of.get(source, -math.inf) < cfg.min_interval_s:
                c["rate_limited"] += 1
                return False
            return True
        # Inconsistent with this track's clock: a bad stamp, or a new time base (reboot, long pause)
        # which we believe once time_confirm_n messages in a row agree with each other.
        prev = track.time_streak_last
        consistent = track.time_streak > 0 and prev <= t <= prev + cfg.max_predict_s
        track.time_streak = track.time_streak + 1 if consistent else 1
        track.time_streak_last = t
        if track.time_streak < cfg.time_confirm_n:
            c["time_backwards" if t < last else "time_jump"] += 1
            return False
        c["time_rebased"] += 1
        track.time_streak = 0
        track.last_t_of.clear()  # the payloads' times of the old clock
        if track.ekf is not None:
            # The real elapsed time is unknown (or too long to predict through): keep the
            # position, forget the velocity.
            track.ekf.forget_velocity(cfg.prior_sigma_m, cfg.speed_max_mps, cfg.static_prob)
            track.ekf.set_time(t)
        track.clear_ring()  # bearings of an older clock cannot be triangulated with new ones
        return True

    def _optional(self, value: Any, abs_max: float, counter: str) -> float:
        """An optional message field: NaN = not measured; anything else unusable is counted and ignored."""
        v = _as_float(value, None)
        if v is None:
            self._counts[counter] += 1
            return math.nan
        if math.isnan(v):
            return v
        if not abs(v) <= abs_max:
            self._counts[counter] += 1
            return math.nan
        return v

    def _fuse(self, ekf: MultiModelFilter, track: _Track, t: float, bearing_rad: float, sigma_rad: float,
              xyh: FloatArray, elevation_rad: float, power_dbm: float) -> bool:  # fmt: skip
        cfg = self.config
        c = self._counts
        ekf.predict_to(t, cfg.accel_psd_m2ps3, cfg.static_walk_m2ps)
        r_min = cfg.min_range_m
        gates = (cfg.gate_nis, cfg.log_odds_max, cfg.reacquire_after_n, cfg.reseed_sigma_m)
        density = cfg.bearing_outlier_prob / (2.0 * math.pi)  # a reflection comes from anywhere around
        out = ekf.update(lambda x: bearing_innovation(x, bearing_rad, sigma_rad, xyh, r_min), *gates, density)
        if out == "accepted":
            if not math.isnan(elevation_rad):
                h_j = track.height_m
                el = ekf.update(lambda x: elevation_innovation(x, elevation_rad, sigma_rad, xyh, h_j, r_min),
                                *gates)  # fmt: skip
                c["elevation_fused" if el == "accepted" else "elevation_gated"] += 1
            if not math.isnan(power_dbm):
                self._fuse_power(ekf, track, power_dbm, xyh)
            if not ekf.is_finite():
                raise ArithmeticError("non-finite EKF state")
            ekf.limit_speed(cfg.speed_max_mps)
            track.gate_streak = 0
            c["accepted"] += 1
            return True
        if out == "degenerate":
            c["degenerate"] += 1
            return False
        c["gated"] += 1
        track.gate_streak += 1
        if track.gate_streak >= cfg.reacquire_after_n and track.triangulated:
            # A triangulated track that the bearings keep contradicting was a wrong fix
            # (outliers that agreed by chance): forget it and triangulate afresh.
            track.ekf = None
            track.triangulated = False
            track.gate_streak = 0
            c["dropped"] += 1
        elif track.gate_streak >= cfg.reacquire_after_n:
            # A run of "outliers" this long is the filter being wrong (e.g. a manoeuvre):
            # widen the covariance until the bearings fit again.
            ekf.inflate(cfg.reacquire_inflation, cfg.radius_max_m / cfg.radius_sigma, cfg.speed_max_mps)
            track.gate_streak = 0
            c["reacquired"] += 1
        return False

    def _fuse_power(self, ekf: MultiModelFilter, track: _Track, power_dbm: float, xyh: FloatArray) -> str:
        """The received power through the path loss of (6)-(7) and the power bias (:mod:`companion.estimation.ekf`)."""
        cfg = self.config
        h_j, ref, alpha, r_min = track.height_m, self._ref_dbm[track.index], self._alpha, cfg.min_range_m
        s_db = self._power_sigma_db(ekf, track, power_dbm, xyh)
        gates = (cfg.gate_nis, cfg.log_odds_max, cfg.reacquire_after_n, cfg.reseed_sigma_m)
        out = ekf.update(lambda x: power_innovation(x, power_dbm, s_db, xyh, h_j, ref, alpha, r_min, x[-1]), *gates)
        if ekf.t_s - track.bias_shared_t >= cfg.bias_share_interval_s:
            track.bias_shared_t = ekf.t_s
            self._share_bias(ekf, track)
        self._counts["power_fused" if out == "accepted" else "power_gated"] += 1
        return out

    def _fuse_rssi(self, track: _Track, t: float, xyh: FloatArray, power_dbm: float) -> bool:
        """An RSSI-only reading: the power updates a track that exists (a mission prior); nothing starts one yet."""
        c = self._counts
        ekf = track.ekf
        if ekf is None:
            c["power_only_unused"] += 1
            return False
        ekf.predict_to(t, self.config.accel_psd_m2ps3, self.config.static_walk_m2ps)
        out = self._fuse_power(ekf, track, power_dbm, xyh)
        if not ekf.is_finite():
            raise ArithmeticError("non-finite EKF state")
        if out == "accepted":
            ekf.limit_speed(self.config.speed_max_mps)
            c["accepted"] += 1
            return True
        c["degenerate" if out == "degenerate" else "gated"] += 1
        return False

    def _bank(self, x0: FloatArray, p0: FloatArray, t: float) -> MultiModelFilter:
        cfg = self.config
        b_sigma, b_walk = cfg.power_bias_sigma_db, cfg.power_bias_walk_db2ps
        turn = None
        if cfg.turn_model:
            turn = TurnEkf(x0, p0, t, q_turn=cfg.turn_accel_psd_m2ps3, q_omega=cfg.turn_rate_psd_rad2ps3,
                           omega_sigma_rps=cfg.turn_rate_sigma_rps, bias_sigma_db=b_sigma,
                           bias_walk_db2ps=b_walk)  # fmt: skip
        return MultiModelFilter(x0, p0, t, static_prob=cfg.static_prob, speed_max_mps=cfg.speed_max_mps, turn=turn,
                                bias_sigma_db=b_sigma, bias_walk_db2ps=b_walk,
                                velocity_tau_s=cfg.velocity_tau_s)  # fmt: skip

    def _power_sigma_db(self, ekf: MultiModelFilter, track: _Track, power_dbm: float, xyh: FloatArray) -> float:
        """The power measurement's 1-sigma, learnt from the innovations (Sage-Husa, Mehra 1970).

        ``power_sigma_db`` is only the starting guess: payloads differ (averaging window,
        antenna pattern, fading), and a guess that is too large throws away most of the
        range information. Each innovation gives a sample ν² - H P H^T of the noise
        variance; an exponential average (``power_noise_forgetting``) of the samples,
        clipped to [``power_sigma_min_db``, ``power_sigma_max_db``], is the variance used.
        """
        cfg = self.config
        if not cfg.adapt_power_noise:
            return cfg.power_sigma_db
        if math.isnan(track.power_var_db2):
            track.power_var_db2 = cfg.power_sigma_db**2
        x, p = ekf.combined()
        b, b_var = ekf.bias()
        inn = power_innovation(x, power_dbm, cfg.power_sigma_db, xyh, track.height_m, self._ref_dbm[track.index],
                               self._alpha, cfg.min_range_m, b)  # fmt: skip
        if inn is not None:
            # (The range-bias correlation is left out: the sample only sizes the noise.)
            hph = inn.hx * inn.hx * p[0, 0] + 2.0 * inn.hx * inn.hy * p[0, 1] + inn.hy * inn.hy * p[1, 1] + b_var
            lo, hi = cfg.power_sigma_min_db**2, cfg.power_sigma_max_db**2
            sample = min(max(inn.nu * inn.nu - float(hph), 0.0), hi)
            d = cfg.power_noise_forgetting
            track.power_var_db2 = min(max((1.0 - d) * track.power_var_db2 + d * sample, lo), hi)
        return math.sqrt(track.power_var_db2)

    def _buffer(self, track: _Track, t: float, bearing_rad: float, sigma_rad: float, vehicle_xy: FloatArray) -> bool:
        cfg = self.config
        c = self._counts
        if t - track.last_kept_t < cfg.tri_min_interval_s:
            c["thinned"] += 1
            return False
        k = track.ring_next
        track.ring_o[k] = vehicle_xy
        track.ring_b[k] = bearing_rad
        track.ring_s[k] = sigma_rad
        track.ring_t[k] = t
        track.ring_next = (k + 1) % cfg.tri_buffer_len
        track.ring_len = min(track.ring_len + 1, cfg.tri_buffer_len)
        track.last_kept_t = t
        c["buffered"] += 1
        if t - track.last_attempt_t >= cfg.tri_attempt_interval_s:
            track.last_attempt_t = t
            self._try_triangulate(track, t)
        return True

    def _try_triangulate(self, track: _Track, t: float) -> None:
        cfg = self.config
        n = track.ring_len
        sel = np.nonzero(track.ring_t[:n] >= t - cfg.tri_window_s)[0]
        result = triangulate(
            Bearings(track.ring_o[sel], track.ring_b[sel], track.ring_s[sel], track.ring_t[sel]),
            self._tri_limits,
        )
        if not isinstance(result, Fix):
            return
        p0 = np.zeros((5, 5))
        p0[0:2, 0:2] = result.cov
        p0[2, 2] = p0[3, 3] = cfg.speed_max_mps**2
        x0 = np.array([result.position[0], result.position[1], 0.0, 0.0, 0.0])
        p0[4, 4] = cfg.power_bias_sigma_db**2
        known = self._payload_evidence(track)
        if known is not None:
            # The payload's bias is known from its other tracks (this jammer's EIRP may differ from the
            # mission's: the evidence says so); with the prior, it is where this track's bias starts.
            var0 = cfg.power_bias_sigma_db**2
            p0[4, 4] = 1.0 / (1.0 / var0 + 1.0 / known[1])
            x0[4] = p0[4, 4] * known[0] / known[1]
        track.ekf = self._bank(x0, p0, t)
        track.bias_prior = (float(x0[4]), float(p0[4, 4]))
        track.bias_shared_t = -math.inf
        track.triangulated = True
        track.clear_ring()
        self._counts["triangulated"] += 1

    def _payload_evidence(self, track: _Track) -> tuple[float, float] | None:
        """What the other tracks of ``track``'s payload say about its bias: (mean dB, variance), if anything.

        A track's bias b_j is the payload's calibration β plus its jammer's EIRP error e_j
        (``jammer_eirp_sigma_db``). Given β the tracks are independent (other jammers, other fades),
        so each track's own readings give a likelihood of b_j: its posterior over the prior it
        started from (information 1/v - 1/v0). Each becomes evidence on β widened by e_j, these add
        up, and widened again by e_i they say what b_i should be. No track's own readings are counted
        twice: a track's prior is taken out before its evidence is passed on.
        """
        if track.power_source is None or not self.config.share_payload_bias:
            return None
        eirp_var = self.config.jammer_eirp_sigma_db**2
        info_sum = weighted = 0.0
        for other in self._tracks:
            if other is track or other.ekf is None or other.power_source != track.power_source:
                continue
            b, b_var = other.ekf.bias()
            m0, v0 = other.bias_prior
            info = 1.0 / b_var - 1.0 / v0
            if not info > 0.1 / v0:
                continue  # its readings have told it little about the bias yet (and the ratio is ill-conditioned)
            mean = (b / b_var - m0 / v0) / info
            w = info / (1.0 + info * eirp_var)
            info_sum += w
            weighted += w * mean
        if info_sum == 0.0:
            return None
        return weighted / info_sum, 1.0 / info_sum + eirp_var

    def _share_bias(self, ekf: MultiModelFilter, track: _Track) -> None:
        """Take the payload's other tracks' evidence on the bias into the filter: its bias prior is replaced.

        The filters linearise the path loss and gate the readings around their own bias; a moving
        jammer's track left to itself keeps a wrong one (the range takes the blame). The prior the
        track started from, N(m0, v0), becomes the mission prior combined with the other tracks'
        evidence now (:meth:`_payload_evidence`), applied as the one scalar update that turns one
        into the other; ``bias_prior`` records it, so the evidence this track passes on stays its own.
        Only gains are taken in (evidence that has grown); a shrinking one leaves the prior as it is.
        """
        evidence = self._payload_evidence(track)
        if evidence is None:
            return
        mean_o, var_o = evidence
        v_new = 1.0 / (1.0 / self.config.power_bias_sigma_db**2 + 1.0 / var_o)
        b_new = v_new * mean_o / var_o
        m0, v0 = track.bias_prior
        d_info = 1.0 / v_new - 1.0 / v0
        if not d_info > 1e-9:
            return
        ekf.observe_bias((b_new / v_new - m0 / v0) / d_info, 1.0 / d_info)
        track.bias_prior = (b_new, v_new)

    def _with_payload_bias(self, track: _Track, x: FloatArray, p: FloatArray) -> tuple[FloatArray, FloatArray]:
        """(x, y, vx, vy) of a (x, y, vx, vy, b) estimate, conditioned on what the payload's other tracks know of b.

        One payload's readings of every jammer share its calibration; a moving jammer seen from a
        vehicle flying straight cannot tell its range from that bias (a 3 dB error is 41 % of the range
        at α = 2), while other jammers may. The track's bias marginal is replaced by the one that uses
        all the evidence (its own readings, the prior, the other tracks'), and the kinematic state follows
        it through the cross-covariance: x + k (b* - b), P - k kᵀ (v - v*), k = P_xb / v. Applied to the
        output only: the filters keep their own readings, so nothing is fused twice.
        """
        evidence = self._payload_evidence(track)
        b, v = float(x[4]), float(p[4, 4])
        if evidence is None or not v > 0.0:
            return x[:4].copy(), p[:4, :4].copy()
        mean_o, var_o = evidence
        m0, v0 = track.bias_prior
        info = max(1.0 / v - 1.0 / v0, 0.0)
        eta = b / v - m0 / v0
        v_new = 1.0 / (1.0 / self.config.power_bias_sigma_db**2 + info + 1.0 / var_o)
        b_new = v_new * (eta + mean_o / var_o)
        k = p[:4, 4] / v
        p4 = p[:4, :4] - np.outer(k, k) * (v - v_new)
        return x[:4] + k * (b_new - b), 0.5 * (p4 + p4.T)

    # -- output -------------------------------------------------------------

    def status(self, index: int) -> TrackStatus:
        track = self._tracks[index]
        if track.lost:
            return TrackStatus.LOST
        return TrackStatus.UNKNOWN if track.ekf is None else TrackStatus.TRACKING

    def info(self, index: int) -> TrackInfo:
        track = self._tracks[index]
        ekf = track.ekf
        if ekf is None:
            return TrackInfo(index, self.status(index), "none", math.nan, track.last_t)
        origin = "triangulation" if track.triangulated else "prior"
        return TrackInfo(index, TrackStatus.TRACKING, origin, float(ekf.mu[0]), track.last_t,
                         math.sqrt(track.power_var_db2))  # fmt: skip

    def estimate(self, index: int, t_s: float, *, horizon_s: float = 0.0) -> JammerEstimate:
        """Jammer ``index`` predicted to ``t_s`` (never retrodicted: an older ``t_s`` gives the latest state).

        ``radius_m`` = ``radius_sigma`` sigmas of the largest axis of the position
        covariance predicted to ``t_s + horizon_s``, so it also covers the constant-velocity
        prediction ``xyh(dt)`` for any 0 <= dt <= ``horizon_s``; clamped to
        [``radius_min_m``, ``radius_max_m``]. An UNKNOWN jammer gets the whole-box placeholder.
        """
        if not (math.isfinite(t_s) and math.isfinite(horizon_s) and horizon_s >= 0.0):
            raise ValueError(f"estimate needs finite t_s and horizon_s >= 0, got {t_s!r}, {horizon_s!r}")
        cfg = self.config
        track = self._tracks[index]
        ekf = track.ekf
        if ekf is None:
            r = self._box_radius_m
            s = r / cfg.radius_sigma
            cov = np.diag([s * s, s * s, cfg.speed_max_mps**2, cfg.speed_max_mps**2])
            return JammerEstimate(index=index, position=self._box_centre.copy(), velocity=np.zeros(2),
                                  height_m=track.height_m, cov=cov, radius_m=r)  # fmt: skip
        x, p = self._predicted(track, ekf, t_s)
        p_h = self._predicted(track, ekf, t_s + horizon_s)[1] if horizon_s > 0 else p
        sigma_max = math.sqrt(max(float(np.max(np.linalg.eigvalsh(p_h[0:2, 0:2]))), 0.0))
        radius = min(max(cfg.radius_sigma * sigma_max, cfg.radius_min_m), cfg.radius_max_m)
        return JammerEstimate(index=index, position=x[0:2].copy(), velocity=x[2:4].copy(),
                              height_m=track.height_m, cov=p, radius_m=radius)  # fmt: skip

    def _predicted(self, track: _Track, ekf: MultiModelFilter, t_s: float) -> tuple[FloatArray, FloatArray]:
        cfg = self.config
        dt = t_s - ekf.t_s
        if dt <= 0.0 or track.last_t is None:  # a prior does not age before the jammer's first bearing
            return self._with_payload_bias(track, *ekf.combined(with_bias=True))
        if dt > cfg.max_predict_s:
            x, p = ekf.combined()
            pos_var = max(cfg.prior_sigma_m**2, float(np.max(np.linalg.eigvalsh(p[0:2, 0:2]))))
            return np.array([x[0], x[1], 0.0, 0.0]), np.diag([pos_var, pos_var] + [cfg.speed_max_mps**2] * 2)
        return self._with_payload_bias(
            track, *ekf.combined(dt, cfg.accel_psd_m2ps3, cfg.static_walk_m2ps, with_bias=True))

    def estimates(self, t_s: float, *, horizon_s: float = 0.0) -> list[JammerEstimate]:
        """One estimate per mission jammer, in mission order (UNKNOWN ones are placeholders)."""
        return [self.estimate(i, t_s, horizon_s=horizon_s) for i in range(len(self._tracks))]

    def known_estimates(self, t_s: float, *, horizon_s: float = 0.0) -> list[JammerEstimate]:
        """Estimates of the TRACKING jammers only (``index`` tells which)."""
        return [
            self.estimate(i, t_s, horizon_s=horizon_s)
            for i in range(len(self._tracks))
            if self._tracks[i].ekf is not None
        ]

    def error_m(self, t_s: float, true_xy: Any) -> FloatArray:
        """Horizontal error (J,) of each estimate at ``t_s`` against ``true_xy`` (J, 2); NaN while UNKNOWN."""
        truth = np.asarray(true_xy, dtype=float).reshape(len(self._tracks), 2)
        out = np.full(len(self._tracks), math.nan)
        for i, track in enumerate(self._tracks):
            if track.ekf is not None:
                out[i] = float(np.hypot(*(self.estimate(i, t_s).position - truth[i])))
        return out
