"""Dynamic window approach: the paper's second baseline (Section 4), for a holonomic multirotor.

Every replan (:meth:`DwaPlanner.replan`, the ``ReplannerLike`` protocol):

1. Corridors (Algorithm 1) at the flight height against the jammer estimates,
   exactly as the CFC planner cuts them; an SN without one is reported
   :class:`~companion.planning.types.Unservable` (the runtime skips it). So is
   an SN whose corridor lies wholly inside obstacle safety zones, and one the
   DWA made no progress towards for STUCK_S seconds (a local minimum is a known
   DWA failure; it is reported, never an endless hover).
2. Stage (:func:`choose_stage`): *approach* the next SN still needing data (the
   visit order of :mod:`companion.planning.ordering`; the target is kept until
   served), *collect* while inside its corridor, *goal* when none is left.
3. Dynamic window: horizontal velocity commands reachable within one slot
   under a_max (a disc of radius a_max·δ around the current velocity, polar
   samples, plus the stage's reference velocity and "stop"), |v| <= v_max; the
   vertical command steers to the stage's height.
4. Rollout on the slot grid with the jerk model of
   :mod:`companion.planning.dynamics` (eqs. 12-14): each slot picks the next
   acceleration that would reach the command in two slots, limited to
   |a| <= a_max and |Δa| <= a_max per slot (jerk <= a_max/δ, the jerk scale of
   the SCA's objective); the command is held for HOLD_SLOTS slots, then the
   same controller brakes to rest. The braking tail is part of every candidate,
   so each one is *admissible*: safe to stop on if no further replan arrives.
5. Hard constraints on the whole candidate (slots and the B-spline the runtime
   flies through them): |v| <= v_max, |a| <= a_max, heights within limits,
   clearance (44) >= CLEAR_EPS_M. Costs: :mod:`companion.planning.baselines.dwa_cost`.
6. The cheapest admissible candidate that passes the exact safety check
   (kinematic bounds, heights, obstacles at slots and along the B-spline,
   start) is returned, trimmed to end at rest. ``feasible`` means exactly that
   check; the data requirement is not judged on a few seconds of horizon (the
   sensors' bits along the plan are reported, informational).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from companion.planning.baselines.dwa_cost import (
    DwaWeights,
    Stage,
    collect_cost,
    heading_target,
    reference_speed,
    travel_cost,
)
from companion.planning.bspline import M4, state_controls
from companion.planning.channel import Channel
from companion.planning.check import (
    LIMIT_TOL,
    START_POSITION_TOL_M,
    CheckResult,
    check_trajectory,
    flown_samples,
    height_violation,
)
from companion.planning.context import context_for
from companion.planning.corridor import find_corridors, worst_case_jammers
from companion.planning.initial_path import flight_height_m
from companion.planning.obstacles import point_margins_m
from companion.planning.ordering import visit_order
from companion.planning.reasons import (
    AccelerationExceeded,
    InfeasibleReason,
    NoAdmissibleRollout,
    NotAtRest,
    ObstacleViolated,
    PlannerFailed,
    SpeedExceeded,
    StartOff,
)
from companion.planning.types import (
    Corridor,
    JammerEstimate,
    PlanResult,
    SolveStats,
    Trajectory,
    Unservable,
    VehicleState,
)
from uavdc.errors import PlanningError
from uavdc.mission import Mission

__all__ = ["DwaConfig", "DwaPlanner", "Rollouts", "choose_stage", "rollout_commands", "window_commands"]

FloatArray = NDArray[np.float64]

# Heights closer than this to the corridor height count as "at the corridor height" (m).
AT_HEIGHT_TOL_M = 1.0
# Below these the state counts as at rest (m/s, m/s²).
REST_TOL = 1e-6


@dataclass(frozen=True, slots=True)
class DwaConfig:
    """Sampling and safety parameters of the dynamic window."""

    hold_slots: int = 2  # slots the command is held before braking (the scored horizon)
    n_angles: int = 16  # directions of the polar window samples
    radii: tuple[float, ...] = (0.25, 0.5, 0.75, 1.0)  # fractions of a_max·δ
    max_slots: int = 60  # longest candidate (hold + braking)
    clear_eps_m: float = 1.0  # hard clearance margin on the sampled B-spline (the exact check samples elsewhere)
    spline_samples: int = 20  # B-spline samples per slot for the hard clearance test
    tau_z_s: float = 2.0  # vertical command: height error / tau_z
    vz_max_mps: float = 3.0
    stuck_s: float = 30.0  # approach without STUCK_PROGRESS_M of progress this long -> SN given up
    stuck_progress_m: float = 1.0
    exact_tries: int = 8  # best candidates tried against the exact check
    weights: DwaWeights = field(default_factory=DwaWeights)


@dataclass(frozen=True, slots=True)
class Rollouts:
    """C candidate trajectories on the slot grid: p, v, a (C, T+1, 3), j (C, T, 3); ``length`` slots to rest."""

    p: FloatArray
    v: FloatArray
    a: FloatArray
    j: FloatArray
    length: NDArray[np.int_]


def window_commands(
    v0_xy: FloatArray, v_max: float, a_max: float, slot_s: float, cfg: DwaConfig, extra: Sequence[FloatArray] = ()
) -> FloatArray:
    """Horizontal velocity commands (C, 2) of the dynamic window around v0: |v - v0| <= a_max δ, |v| <= v_max."""
    reach = a_max * slot_s
    ang = 2.0 * math.pi * np.arange(cfg.n_angles) / cfg.n_angles
    ring = np.column_stack([np.cos(ang), np.sin(ang)])
    cmds = [v0_xy[None, :]] + [v0_xy[None, :] + f * reach * ring for f in cfg.radii]
    for e in (np.zeros(2), *extra):
        step = np.asarray(e, dtype=float)[:2] - v0_xy
        n = float(np.hypot(step[0], step[1]))
        cmds.append((v0_xy + (step if n <= reach else step * reach / n))[None, :])
    out = np.vstack(cmds)
    speed = np.hypot(out[:, 0], out[:, 1])
    scale = np.where(speed > v_max, v_max / np.maximum(speed, 1e-12), 1.0)
    return np.asarray(out * scale[:, None], dtype=float)


def _clip_norm(x: FloatArray, limit: float) -> FloatArray:
    n = np.linalg.norm(x, axis=-1, keepdims=True)
    return np.asarray(np.where(n > limit, x * (limit / np.maximum(n, 1e-12)), x), dtype=float)


def rollout_commands(
    state: VehicleState, v_cmd: FloatArray, *, slot_s: float, v_max: float, a_max: float, cfg: DwaConfig
) -> Rollouts:
    """Hold each command (C, 3) for ``cfg.hold_slots`` slots, then brake to rest (recurrence (12)-(14))."""
    c = v_cmd.shape[0]
    d = float(slot_s)
    p = [np.broadcast_to(np.asarray(state.p, dtype=float), (c, 3)).copy()]
    v = [np.broadcast_to(np.asarray(state.v, dtype=float), (c, 3)).copy()]
    a = [np.broadcast_to(np.asarray(state.a, dtype=float), (c, 3)).copy()]
    jerks: list[FloatArray] = []
    length = np.full(c, cfg.max_slots, dtype=int)
    da_max = a_max  # |Δa| per slot: jerk <= a_max / δ
    for n in range(cfg.max_slots):
        cmd = v_cmd if n < cfg.hold_slots else np.zeros_like(v_cmd)
        vn, an = v[-1], a[-1]
        # Two-slot deadbeat: the acceleration that reaches cmd at slot n+2 with a = 0 there.
        a_next = (cmd - vn) / d - 0.5 * an
        a_next = an + _clip_norm(a_next - an, da_max)
        a_next = _clip_norm(a_next, a_max)
        v_next = vn + 0.5 * (an + a_next) * d
        speed = np.linalg.norm(v_next, axis=1, keepdims=True)
        over = speed > v_max
        if np.any(over):
            capped = v_next * (v_max / np.maximum(speed, 1e-12))
            a_cap = 2.0 * (capped - vn) / d - an
            a_next = np.where(over, a_cap, a_next)
            v_next = np.where(over, capped, v_next)
        jn = (a_next - an) / d
        p.append(vn * d + 0.5 * an * d * d + jn * d**3 / 6.0 + p[-1])
        v.append(v_next)
        a.append(a_next)
        jerks.append(jn)
        if n + 1 >= cfg.hold_slots:
            rest = (np.linalg.norm(v_next, axis=1) < REST_TOL) & (np.linalg.norm(a_next, axis=1) < REST_TOL)
            newly = rest & (length == cfg.max_slots)
            length[newly] = n + 1
            if np.all(length < cfg.max_slots):
                break
    return Rollouts(p=np.stack(p, axis=1), v=np.stack(v, axis=1), a=np.stack(a, axis=1),
                    j=np.stack(jerks, axis=1), length=length)


def _spline_points(r: Rollouts, state: VehicleState, slot_s: float, per_slot: int) -> FloatArray:
    """(C, S, 3) samples of the B-spline (64)-(67) the runtime flies through each candidate (ends at rest)."""
    c = r.p.shape[0]
    ctrl = state_controls(r.p, r.v, r.a, slot_s, (state.p, state.v, state.a))  # (C, M + 2, 3)
    n_seg = ctrl.shape[1] - 3
    s = np.arange(per_slot, dtype=float) / per_slot
    basis = np.stack([np.ones_like(s), s, s * s, s**3], axis=1) @ M4  # (S, 4)
    windows = np.stack([ctrl[:, i : i + n_seg] for i in range(4)], axis=2)  # (C, n_seg, 4, 3)
    pts = np.einsum("sk,cmkd->cmsd", basis, windows).reshape(c, n_seg * per_slot, 3)
    return np.asarray(pts, dtype=float)


def choose_stage(
    p: FloatArray, target: int | None, corridors: Sequence[Corridor | Unservable], height_m: float
) -> Stage:
    """approach / collect / goal for the vehicle at ``p`` serving ``target`` (None = nothing left to serve)."""
    if target is None:
        return "goal"
    cor = corridors[target]
    if (isinstance(cor, Corridor) and bool(cor.contains(np.asarray(p, dtype=float)[:2])[0])
            and abs(float(p[2]) - height_m) < AT_HEIGHT_TOL_M):
        return "collect"
    return "approach"


class DwaPlanner:
    """The DWA baseline: ``replan(state, jammers, bits_remaining) -> PlanResult``; never raises on infeasibility."""

    def __init__(
        self,
        mission: Mission,
        *,
        channel: Channel | None = None,
        clock: Callable[[], float] = time.perf_counter,
        config: DwaConfig | None = None,
    ) -> None:
        self.mission = mission
        self.channel = channel or Channel.from_mission(mission)
        self.clock = clock
        self.config = config or DwaConfig()
        self.height_m = flight_height_m(mission)
        sd = mission.vehicle.safe_distance_m
        tall = [o for o in mission.obstacles if o.height_m + sd > self.height_m]
        self._disc_xy = np.array([o.center for o in tall], dtype=float).reshape(-1, 2)
        self._disc_r = np.array([o.radius_m + sd for o in tall], dtype=float)
        self.replans = 0
        self.last_stage: Stage | None = None
        self._target: int | None = None
        self._best_dist = math.inf
        self._t_improved = -math.inf
        self._given_up: dict[int, str] = {}

    # ------------------------------------------------------------------ servability

    def _corridors(self, ctx_channel: Channel, jam: FloatArray, radius: FloatArray,
                   ids: Sequence[str]) -> tuple[Corridor | Unservable, ...]:
        m = self.mission
        found = find_corridors(
            ctx_channel, jam, self.height_m, box=m.box(), sensor_ids=[s.id for s in m.sensors],
            jammer_radius_m=radius if radius.size else None, jammer_ids=list(ids),
        )
        out: list[Corridor | Unservable] = []
        for c in found:
            if isinstance(c, Corridor) and c.sensor_index in self._given_up:
                out.append(Unservable(c.sensor_index, c.sensor_id, self._given_up[c.sensor_index]))
            elif isinstance(c, Corridor) and not self._reachable(c):
                out.append(Unservable(c.sensor_index, c.sensor_id, "corridor lies inside obstacle safety zones"))
            else:
                out.append(c)
        return tuple(out)

    def _reachable(self, c: Corridor) -> bool:
        """Whether some point of the corridor clears every obstacle at the flight height (eq. 44)."""
        if not self.mission.obstacles:
            return True
        lo, hi = c.polygon.min(axis=0), c.polygon.max(axis=0)
        gx, gy = np.meshgrid(np.linspace(lo[0], hi[0], 15), np.linspace(lo[1], hi[1], 15))
        pts = np.vstack([np.column_stack([gx.ravel(), gy.ravel()]), c.polygon])
        pts = pts[c.contains(pts, tol_m=1e-6)]
        if pts.shape[0] == 0:
            return False
        p3 = np.column_stack([pts, np.full(pts.shape[0], self.height_m)])
        return bool(np.any(np.min(point_margins_m(p3, self.mission), axis=1) > self.config.clear_eps_m))

    def _pick_target(self, p: FloatArray, bits: FloatArray, corridors: Sequence[Corridor | Unservable]) -> int | None:
        served = [k for k in range(bits.size) if bits[k] > 0.0 and isinstance(corridors[k], Corridor)]
        if self._target in served:
            return self._target
        if not served:
            return None
        order = visit_order(p[:2], np.asarray(self.mission.goal)[:2], self.channel.sensor_pos[served, :2], served)
        return order[0]

    def _watch_progress(self, target: int | None, stage: Stage, p: FloatArray, t_s: float) -> None:
        """Give up on an SN the approach made no progress towards for ``stuck_s`` (reported unservable)."""
        if target != self._target:
            self._target = target
            self._best_dist = math.inf
            self._t_improved = t_s
        if target is None or stage != "approach":
            self._t_improved = t_s
            return
        d = float(np.hypot(*(self.channel.sensor_pos[target, :2] - p[:2])))
        if d < self._best_dist - self.config.stuck_progress_m:
            self._best_dist = d
            self._t_improved = t_s
        elif t_s - self._t_improved > self.config.stuck_s:
            sid = self.mission.sensors[target].id
            self._given_up[target] = f"DWA made no progress towards {sid} for {self.config.stuck_s:.0f} s"
            self._target = None

    # ------------------------------------------------------------------ replan

    def plan_ahead(self, state: VehicleState, jammers: list[JammerEstimate], bits_remaining: ArrayLike, *,
                   budget_ms: float = math.inf) -> PlanResult:
        """A DWA step from the hover ``state``: the window has no horizon to plan ahead."""
        return self.replan(state, jammers, bits_remaining, budget_ms=budget_ms)

    def replan(self, state: VehicleState, jammers: list[JammerEstimate], bits_remaining: ArrayLike, *,
               budget_ms: float = math.inf) -> PlanResult:
        """One DWA step from ``state``; never raises on infeasibility (``feasible=False`` and reasons).

        ``budget_ms`` is accepted for the common replanner interface; a DWA step
        evaluates a fixed set of candidates (milliseconds) and does not need it.
        """
        t0 = self.clock()
        self.replans += 1
        try:
            return self._replan(state, jammers, bits_remaining, t0)
        except (PlanningError, ValueError, ArithmeticError) as exc:
            return self._failed(state, PlannerFailed("dwa", str(exc)), t0)

    def _replan(self, state: VehicleState, jammers: list[JammerEstimate], bits_remaining: ArrayLike,
                t0: float) -> PlanResult:
        m = self.mission
        cfg = self.config
        veh = m.vehicle
        slot = m.planner.slot_s
        bits = np.maximum(np.asarray(bits_remaining, dtype=float).reshape(-1), 0.0)
        if bits.size != self.channel.n_sensors:
            raise ValueError(f"bits_remaining has {bits.size} entries for {self.channel.n_sensors} sensors")
        ctx = context_for(m, jammers, channel=self.channel, initializer="dwa")
        corridors = self._corridors(ctx.channel, ctx.jammers_xyh, ctx.jammer_radius_m, ctx.jammer_ids)
        p0 = np.asarray(state.p, dtype=float)
        target = self._pick_target(p0, bits, corridors)
        stage = choose_stage(p0, target, corridors, self.height_m)
        self._watch_progress(target, stage, p0, float(state.t_s))
        if target is not None and self._target is None:  # just given up: report it and head on
            corridors = self._corridors(ctx.channel, ctx.jammers_xyh, ctx.jammer_radius_m, ctx.jammer_ids)
            target = self._pick_target(p0, bits, corridors)
            self._target = target
            stage = choose_stage(p0, target, corridors, self.height_m)
        self.last_stage = stage

        goal = np.asarray(m.goal, dtype=float)
        if target is None:
            aim = goal
        else:
            aim = np.array([*self.channel.sensor_pos[target, :2], self.height_m])
        head_xy = heading_target(p0[:2], aim[:2], self._disc_xy, self._disc_r)
        extra: list[FloatArray] = []
        if stage != "collect":
            to = head_xy - p0[:2]
            n = float(np.hypot(to[0], to[1]))
            dist = float(np.hypot(*(aim[:2] - p0[:2])))
            if n > 1e-9:
                extra.append(to / n * float(reference_speed(np.array(dist), veh.v_max_mps, veh.a_max_mps2)))
        cmd_xy = window_commands(np.asarray(state.v, dtype=float)[:2], veh.v_max_mps, veh.a_max_mps2, slot, cfg,
                                 extra)
        vz = float(np.clip((float(aim[2]) - p0[2]) / cfg.tau_z_s, -cfg.vz_max_mps, cfg.vz_max_mps))
        v_cmd = np.column_stack([cmd_xy, np.full(cmd_xy.shape[0], vz)])
        v_cmd = _clip_norm(v_cmd, veh.v_max_mps)
        ro = rollout_commands(state, v_cmd, slot_s=slot, v_max=veh.v_max_mps, a_max=veh.a_max_mps2, cfg=cfg)

        # Hard constraints on the whole candidate (slots and the flown B-spline).
        curve = _spline_points(ro, state, slot, cfg.spline_samples)
        pts_all = np.concatenate([ro.p, curve], axis=1)
        if m.obstacles:
            c = pts_all.shape[0]
            c_min = np.min(point_margins_m(pts_all.reshape(-1, 3), m), axis=1).reshape(c, -1).min(axis=1)
        else:
            c_min = np.full(pts_all.shape[0], math.inf)
        heights = pts_all[..., 2]
        ok = (
            (np.max(np.linalg.norm(ro.v, axis=2), axis=1) <= veh.v_max_mps * (1 + LIMIT_TOL))
            & (np.max(np.linalg.norm(ro.a, axis=2), axis=1) <= veh.a_max_mps2 * (1 + LIMIT_TOL))
            & (heights.min(axis=1) >= veh.h_min_m) & (heights.max(axis=1) <= veh.h_max_m)
            & (c_min >= cfg.clear_eps_m)
            & (ro.length < cfg.max_slots)
        )
        cost = self._cost(stage, target, ro, v_cmd, state, aim, head_xy, c_min, ctx.jammers_xyh,
                          ctx.jammer_radius_m, ctx.channel)
        cost = np.where(ok, cost, np.inf)
        unserv = {c.sensor_index: c.reason for c in corridors if isinstance(c, Unservable)}
        notes = (f"dwa stage {stage}" + (f" ({m.sensors[target].id})" if target is not None else ""),)
        last_reasons: tuple[InfeasibleReason, ...] = (NoAdmissibleRollout(),)
        for idx in np.argsort(cost, kind="stable")[: cfg.exact_tries]:
            if not math.isfinite(float(cost[idx])):
                break
            traj = _trajectory(ro, int(idx), float(state.t_s), slot)
            chk = self._exact(traj, state, ctx.channel, ctx.jammers_xyh, bits, unserv)
            if chk.feasible:
                return PlanResult(
                    trajectory=traj, feasible=True, why=(), sensors=chk.sensors, corridors=corridors,
                    min_clearance_m=chk.min_clearance_m,
                    stats=SolveStats(ms=(self.clock() - t0) * 1e3, iterations=int(v_cmd.shape[0]),
                                     status="converged", objective=float(cost[idx]), initializer="dwa"),
                    verified_until_s=float(traj.t_s[chk.verified_slots]),
                    notes=ctx.notes + notes,
                )
            last_reasons = chk.reasons
        # Nothing admissible: report the braking candidate (for the log); the runtime keeps its last plan.
        idx = int(np.argmin(np.linalg.norm(v_cmd[:, :2], axis=1)))
        traj = _trajectory(ro, idx, float(state.t_s), slot)
        chk = self._exact(traj, state, ctx.channel, ctx.jammers_xyh, bits, unserv)
        return PlanResult(
            trajectory=traj, feasible=False, why=last_reasons, sensors=chk.sensors, corridors=corridors,
            min_clearance_m=chk.min_clearance_m,
            stats=SolveStats(ms=(self.clock() - t0) * 1e3, iterations=int(v_cmd.shape[0]), status="infeasible",
                             objective=math.nan, initializer="dwa"),
            verified_until_s=float(traj.t_s[chk.verified_slots]),
            notes=ctx.notes + notes,
        )

    def _cost(self, stage: Stage, target: int | None, ro: Rollouts, v_cmd: FloatArray, state: VehicleState,
              aim: FloatArray, head_xy: FloatArray, c_min: FloatArray, jam: FloatArray, radius: FloatArray,
              channel: Channel) -> FloatArray:
        m = self.mission
        veh = m.vehicle
        cfg = self.config
        slot = m.planner.slot_s
        v0 = np.asarray(state.v, dtype=float)
        if stage != "collect" or target is None:
            return travel_cost(cfg.weights, p=ro.p, v=ro.v, hold=cfg.hold_slots, target=aim, heading_xy=head_xy,
                               v_cmd=v_cmd, v0=v0, c_min=c_min, v_max=veh.v_max_mps, a_max=veh.a_max_mps2,
                               slot_s=slot)
        c, t1 = ro.p.shape[0], ro.p.shape[1]
        flat = ro.p[:, 1:].reshape(-1, 3)
        worst = worst_case_jammers(flat, jam, radius) if jam.shape[0] else np.zeros((flat.shape[0], 0, 3))
        rate = channel.rate_bps(flat, target, worst).reshape(c, t1 - 1)
        rest = rate[np.arange(c), np.maximum(ro.length - 1, 0)][:, None]
        rate_hold = np.concatenate([rate[:, : cfg.hold_slots], rest], axis=1)
        sn = np.array([[*channel.sensor_pos[target, :2], self.height_m]])
        w_sn = worst_case_jammers(sn, jam, radius) if jam.shape[0] else np.zeros((1, 0, 3))
        r_peak = float(channel.rate_bps(sn, target, w_sn)[0])
        return collect_cost(cfg.weights, rate_hold=rate_hold, rate_all=rate, r_th=channel.min_rate_bps,
                            r_peak=r_peak, v=ro.v, hold=cfg.hold_slots, v_cmd=v_cmd, v0=v0, c_min=c_min,
                            v_max=veh.v_max_mps, a_max=veh.a_max_mps2, slot_s=slot)

    def _exact(self, traj: Trajectory, state: VehicleState, channel: Channel, jam: FloatArray, bits: FloatArray,
               unserv: dict[int, str]) -> CheckResult:
        """The exact safety check: |v|, |a| at slots, heights and eq. (44) at slots and along the B-spline, start.

        The data requirement is not judged (see the module docstring): the sensors' bits are informational.
        """
        m = self.mission
        veh = m.vehicle
        full = check_trajectory(m, channel, traj, jam, bits, start=state, unservable=unserv)
        clear = full.min_clearance_m
        reasons: list[InfeasibleReason] = []
        speed = np.linalg.norm(traj.v, axis=1)
        accel = np.linalg.norm(traj.a, axis=1)
        if float(np.max(speed)) > veh.v_max_mps * (1 + LIMIT_TOL):
            reasons.append(SpeedExceeded(float(np.max(speed)), veh.v_max_mps))
        if float(np.max(accel)) > veh.a_max_mps2 * (1 + LIMIT_TOL):
            reasons.append(AccelerationExceeded(float(np.max(accel)), veh.a_max_mps2))
        if (why := height_violation(traj.p, flown_samples(traj, 10.0), veh.h_min_m, veh.h_max_m)) is not None:
            reasons.append(why)
        if clear < 0.0:
            reasons.append(ObstacleViolated(-clear))
        if float(np.linalg.norm(traj.p[0] - state.p)) > START_POSITION_TOL_M:
            reasons.append(StartOff())
        if speed[-1] > REST_TOL * 10 or accel[-1] > REST_TOL * 10:
            reasons.append(NotAtRest())
        return CheckResult(reasons=tuple(reasons), sensors=full.sensors, min_clearance_m=clear,
                           verified_slots=full.verified_slots)

    def _failed(self, state: VehicleState, reason: PlannerFailed, t0: float) -> PlanResult:
        traj = Trajectory(t_s=np.array([state.t_s]), p=np.asarray(state.p, dtype=float)[None, :],
                          v=np.asarray(state.v, dtype=float)[None, :], a=np.asarray(state.a, dtype=float)[None, :],
                          j=np.zeros((0, 3)))
        return PlanResult(
            trajectory=traj, feasible=False, why=(reason,), sensors=(), corridors=(), min_clearance_m=math.nan,
            stats=SolveStats(ms=(self.clock() - t0) * 1e3, iterations=0, status="failed", objective=math.nan,
                             initializer="dwa"),
            verified_until_s=float(state.t_s),
        )


def _trajectory(ro: Rollouts, idx: int, t0_s: float, slot_s: float) -> Trajectory:
    """Candidate ``idx`` trimmed to end at rest (at least 3 slots)."""
    n = max(int(ro.length[idx]), 3)
    n = min(n, ro.j.shape[1])
    return Trajectory(
        t_s=t0_s + slot_s * np.arange(n + 1, dtype=float),
        p=ro.p[idx, : n + 1].copy(),
        v=ro.v[idx, : n + 1].copy(),
        a=ro.a[idx, : n + 1].copy(),
        j=ro.j[idx, :n].copy(),
    )
