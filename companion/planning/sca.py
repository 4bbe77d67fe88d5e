"""The SCA subproblem P1 (Section 3.2) and its iteration, Algorithm 4.

One SCA subproblem is a convex QP around a reference trajectory p^r; every
backend of :mod:`companion.planning.qp` (the condensed dense DAQP form, the
sparse PIQP model and the CVXPY reference; contract in
:mod:`~companion.planning.qp.protocol`) solves exactly the QP described here,
from the same :class:`Linearization`.

Objective (24)/(25), per axis and applied to the three axes::

    f1 = ω1 Σ_{n=1..N} |v[n]|² + ω2 Σ_{n=1..N} |a[n]|² + ω3 Σ_{n=0..N-1} |j[n]|²

(the linear term 2(ω1 B_vᵀT_v + ω2 B_aᵀT_a)J of docs/paper-corrections.md, (25), is what f1 expands to in
the condensed form the reference model uses), scaled by ``obj_scale``, plus a
proximal term on the data slots (it keeps the linearised rate valid, like a
trust region that never makes the QP infeasible) and linear penalties on the
slacks. Constraints:

- start state (26g) and end state p[N] = goal, v[N] = a[N] = 0 (26h), hard;
- |v| <= v_max and |a| <= a_max (26d)/(26e) as an *inscribed* polytope of the
  ball (conservative): a regular F-gon of radius r_h in the horizontal plane and
  |v_z| <= v_z_max with r_h² + v_z_max² = v_max², so every point of the polytope
  has norm <= v_max. Same for a;
- h_min <= h <= h_max (26f), hard;
- data (26i)-(26j), (28)-(43): the indicator κ is kept binary. (43) linearised
  at a binary κ^r admits only κ = κ^r (2κ^rκ - κ - κ^r² >= 0), so within one
  subproblem κ is a fixed 0/1 mask; it is updated *between* iterations by
  rounding on the exact rate (11), then re-checked exactly. With κ fixed,
  (41) reduces to ε_k[n] >= r_th on the κ-slots and (42) to
  Σ_n κ ε δ >= Q_th. The rate ε is the first-order Taylor expansion of the
  exact rate (11) in p at p^r, in units of r_th (docs/paper-corrections.md, "Scaling"). It is exact
  at the SCA fixed point but not a global lower bound, so the rows ask for a
  margin and every plan is re-checked with the exact rate (11).
  Soft: slack σ_k (rate rows, ∞-norm per SN) and s_k (data), penalised;
- obstacles (44)-(52): λ is kept binary in the same way (docs/paper-corrections.md, (47): λ = 1
  switches its constraint off, λ_xy + λ_z <= 1); the "on" row is the tangent
  (49) of the convex ‖p_xy - p_m‖ (a conservative linearisation: the tangent
  under-estimates the distance) or p_z >= h_m + d_safe (46); the "off" row
  is relaxed by the big-M C, sized from the mission box. Rows of obstacles
  far from p^r are relaxed to ±inf (same structure). Soft: one slack per slot.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from companion.planning.channel import MIN_DISTANCE_M, Channel
from companion.planning.qp.protocol import QpSolution
from companion.planning.reasons import SlackActive, SlackKind
from companion.planning.types import VehicleState
from uavdc.mission import Mission

if TYPE_CHECKING:
    from companion.planning.qp.protocol import QpSolver

__all__ = [
    "Linearization",
    "ScaConfig",
    "ScaOutcome",
    "ScaProblem",
    "effort",
    "linearize",
    "polytope_limits",
    "rate_and_gradient",
    "run_sca",
    "stopping_heights_m",
    "update_masks",
]

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


@dataclass(frozen=True, slots=True)
class ScaConfig:
    """Tuning of the subproblem; every number is in the subproblem's scaled units."""

    facets: int = 16  # horizontal facets of the inscribed v/a polytope (even)
    vz_fraction: float = 0.2  # v_z_max = vz_fraction * v_max (and a_z likewise)
    penalty_obstacle: float = 50.0  # per metre of obstacle-row violation (per slot)
    penalty_rate: float = 50.0  # per r_th of rate-row violation (per SN)
    penalty_data: float = 5.0  # per r_th·s of missing data (per SN)
    prox_data: float = 2e-3  # proximal weight (per m²) on slots with data rows
    prox_all: float = 1e-8  # proximal weight (per m²) on every slot
    prox_growth: float = 4.0  # prox multiplier when the exact rate falls short of the model
    prox_max: float = 1.0
    prox_shrink: float = 4.0  # prox divisor when the exact rate meets the model (1 = never shrink)
    prox_min: float = 2e-5
    rate_margin: float = 0.05  # rate rows ask for r_th (1 + margin)
    data_margin: float = 0.03  # data rows ask for Q_th (1 + margin)
    clearance_margin_m: float = 0.5  # extra radius beyond the chord/curvature allowance
    prune_m: float = 60.0  # obstacle rows relaxed beyond this horizontal gap from p^r
    kappa_free_iters: int = 4  # iterations in which κ / λ may still be re-rounded
    # The SCA keeps this far inside [h_min, h_max] (the exact check uses the mission's bounds): room
    # for a vehicle's tracking error below a plan that hugs h_min; less where the start must come closer.
    height_margin_m: float = 0.0


def polytope_limits(mission: Mission, config: ScaConfig | None = None) -> tuple[float, float, float, float]:
    """(v_h, v_z, a_h, a_z): the inscribed polytope of |v| <= v_max and |a| <= a_max (26d)/(26e).

    Every point with horizontal norm <= v_h and |v_z| <= v_z is inside the F-gon
    prism, and every point of the prism has norm <= v_max (a likewise).
    """
    cfg = config or ScaConfig()
    veh = mission.vehicle
    shrink = math.cos(math.pi / cfg.facets)  # facet distance of an inscribed regular F-gon
    horiz = math.sqrt(max(1.0 - cfg.vz_fraction**2, 0.0))
    v_z = veh.v_max_mps * cfg.vz_fraction
    if veh.v_z_max_mps is not None:
        v_z = min(v_z, veh.v_z_max_mps)  # the vehicle's own climb/descent limit (the flight envelope)
    return (
        veh.v_max_mps * horiz * shrink,
        v_z,
        veh.a_max_mps2 * horiz * shrink,
        veh.a_max_mps2 * cfg.vz_fraction,
    )


def stopping_heights_m(state: VehicleState, a_z_mps2: float, slot_s: float) -> tuple[float, float]:
    """(lowest, highest) height the state must reach when its vertical motion is stopped at ``a_z_mps2``.

    In the jerk-input model (12)-(14) the acceleration can be turned to ±a_z by
    the end of the first slot (the jerk is free), which is flown with the start's
    acceleration blending into it; from then on the vertical speed is stopped at a_z.
    """
    z, vz, az = float(state.p[2]), float(state.v[2]), float(state.a[2])
    out = []
    for sign in (1.0, -1.0):  # stopping a descent (a towards +a_z), a climb (towards -a_z)
        a1 = sign * a_z_mps2
        z1 = z + vz * slot_s + (2.0 * az + a1) * slot_s**2 / 6.0
        v1 = vz + (az + a1) * slot_s / 2.0
        stop = v1 * abs(v1) / (2.0 * a_z_mps2) if sign * v1 < 0.0 and a_z_mps2 > 0.0 else 0.0
        out.append(min(z, z1, z1 + stop) if sign > 0 else max(z, z1, z1 + stop))
    return out[0], out[1]


# The heights at the slots of the jerk-input model fall a little short of the continuous stop.
STOP_ALLOWANCE_M = 0.2


def _height_bounds(
    mission: Mission, state: VehicleState, margin_m: float, a_z_mps2: float, slot_s: float
) -> tuple[float, float]:
    """[h_min, h_max] moved ``margin_m`` inwards, but never past where the start state must go anyway."""
    veh = mission.vehicle
    if margin_m <= 0.0:
        return veh.h_min_m, veh.h_max_m
    margin = min(margin_m, 0.25 * (veh.h_max_m - veh.h_min_m))
    low, high = stopping_heights_m(state, a_z_mps2, slot_s)
    h_lo = min(veh.h_min_m + margin, max(veh.h_min_m, low - STOP_ALLOWANCE_M))
    h_hi = max(veh.h_max_m - margin, min(veh.h_max_m, high + STOP_ALLOWANCE_M))
    return h_lo, h_hi


@dataclass(frozen=True, slots=True)
class ScaProblem:
    """Everything fixed during one SCA run (one plan or replan)."""

    n_slots: int
    slot_s: float
    p0: FloatArray
    v0: FloatArray
    a0: FloatArray
    goal: FloatArray
    weights: FloatArray  # (3,) ω1, ω2, ω3
    v_max: float
    a_max: float
    h_min: float
    h_max: float
    facet_normals: FloatArray  # (F/2, 2): rows c_f with |c_f · v_xy| <= v_h_lim
    v_h_lim: float
    v_z_lim: float
    a_h_lim: float
    a_z_lim: float
    obs_center: FloatArray  # (M, 2)
    obs_radius_plan: FloatArray  # (M,) radius + safe distance + discretisation allowance
    obs_top: FloatArray  # (M,) height + safe distance
    obs_over_ok: BoolArray  # (M,) flying over is possible within h_max
    big_m: float
    channel: Channel
    jammers: FloatArray  # (N+1, J, 3)
    bits_required: FloatArray  # (K,) still to collect
    obj_scale: float
    config: ScaConfig = field(default_factory=ScaConfig)
    # End state at slot N: the mission goal at rest (26h), or — for a receding horizon whose
    # fixed tail continues beyond N — the tail's first state (goal holds its position).
    v_end: FloatArray = field(default_factory=lambda: np.zeros(3))
    a_end: FloatArray = field(default_factory=lambda: np.zeros(3))

    @property
    def moving_end(self) -> bool:
        """True when slot N is not at rest: a receding-horizon head (the CVXPY reference model ends at rest)."""
        return bool(np.any(self.v_end != 0.0) or np.any(self.a_end != 0.0))

    @property
    def n_sensors(self) -> int:
        return int(self.bits_required.shape[0])

    @property
    def n_obstacles(self) -> int:
        return int(self.obs_center.shape[0])

    @property
    def r_th(self) -> float:
        return self.channel.min_rate_bps

    @classmethod
    def build(
        cls,
        mission: Mission,
        channel: Channel,
        state: VehicleState,
        n_slots: int,
        jammers_xyh: FloatArray,
        bits_required: FloatArray,
        *,
        config: ScaConfig | None = None,
        clearance_scale: float = 1.0,
        end: tuple[FloatArray, FloatArray, FloatArray] | None = None,
    ) -> ScaProblem:
        """Problem data from the mission, the current state and the jammer positions.

        ``jammers_xyh`` is (J, 3) fixed or (N+1, J, 3) per slot. ``end`` = (p, v, a)
        replaces the goal at rest as the state at slot N (receding-horizon head).
        """
        cfg = config or ScaConfig()
        veh = mission.vehicle
        slot = mission.planner.slot_s
        jam = np.asarray(jammers_xyh, dtype=float)
        if jam.ndim == 2:
            jam = np.broadcast_to(jam.reshape(1, -1, 3), (n_slots + 1, jam.shape[0], 3)).copy()
        half = cfg.facets // 2
        ang = np.pi * np.arange(half) / half
        normals = np.column_stack([np.cos(ang), np.sin(ang)])
        v_h_lim, v_z_lim, a_h_lim, a_z_lim = polytope_limits(mission, cfg)
        h_lo, h_hi = _height_bounds(mission, state, cfg.height_margin_m, a_z_lim, slot)
        m_obs = len(mission.obstacles)
        centers = np.array([o.center for o in mission.obstacles], dtype=float).reshape(m_obs, 2)
        radius = np.array([o.radius_m + veh.safe_distance_m for o in mission.obstacles], dtype=float)
        # Slots are joined by chords of length <= v_max δ and by a spline that
        # rounds corners by about v²δ²/(6R): the planned radius covers both.
        chord = np.sqrt(radius**2 + (veh.v_max_mps * slot / 2.0) ** 2) - radius
        curve = (veh.v_max_mps * slot) ** 2 / (6.0 * np.maximum(radius, 1.0))
        allowance = (np.maximum(chord, curve) + cfg.clearance_margin_m) * clearance_scale
        top = np.array([o.height_m + veh.safe_distance_m for o in mission.obstacles], dtype=float)
        box = mission.box()
        diag = math.hypot(box.x_m[1] - box.x_m[0], box.y_m[1] - box.y_m[0])
        big_m = diag + float(np.max(radius + allowance, initial=0.0)) + veh.h_max_m
        w = np.asarray(mission.planner.weights, dtype=float)
        jerk_scale = veh.a_max_mps2 / slot
        obj_scale = 1.0 / max(
            1.0, n_slots * (w[0] * veh.v_max_mps**2 + w[1] * veh.a_max_mps2**2 + w[2] * jerk_scale**2)
        )
        return cls(
            n_slots=n_slots,
            slot_s=slot,
            p0=np.asarray(state.p, dtype=float).copy(),
            v0=np.asarray(state.v, dtype=float).copy(),
            a0=np.asarray(state.a, dtype=float).copy(),
            goal=np.asarray(mission.goal if end is None else end[0], dtype=float).copy(),
            weights=w,
            v_max=veh.v_max_mps,
            a_max=veh.a_max_mps2,
            h_min=h_lo,
            h_max=h_hi,
            facet_normals=normals,
            v_h_lim=v_h_lim,
            v_z_lim=v_z_lim,
            a_h_lim=a_h_lim,
            a_z_lim=a_z_lim,
            obs_center=centers,
            obs_radius_plan=radius + allowance,
            obs_top=top,
            obs_over_ok=top <= veh.h_max_m,
            big_m=big_m,
            channel=channel,
            jammers=jam,
            bits_required=np.asarray(bits_required, dtype=float).reshape(-1),
            obj_scale=obj_scale,
            config=cfg,
            v_end=np.zeros(3) if end is None else np.asarray(end[1], dtype=float).copy(),
            a_end=np.zeros(3) if end is None else np.asarray(end[2], dtype=float).copy(),
        )


@dataclass(frozen=True, slots=True)
class Linearization:
    """The numbers of one subproblem: P1 linearised at p^r with κ, λ fixed binary."""

    p_ref: FloatArray  # (N+1, 3)
    kappa: BoolArray  # (K, N+1): data slots (only n >= 1 are used)
    lam_xy: FloatArray  # (N+1, M): 1 = xy row off (big-M)
    lam_z: FloatArray  # (N+1, M): 1 = z row off
    obs_active: BoolArray  # (N+1, M): False = both rows relaxed to -inf (pruned)
    obs_normal: FloatArray  # (N+1, M, 2): unit normal of the tangent (49)
    obs_rhs: FloatArray  # (N+1, M): normal·p_xy >= rhs when on
    rate_grad: FloatArray  # (K, N+1, 3): gradient of rate/r_th at p^r (per m)
    rate_const: FloatArray  # (K, N+1): rate/r_th ≈ const + grad·p
    prox: FloatArray  # (N+1,): proximal weight per slot (scaled units per m²)

    def obstacle_rows(self, problem: ScaProblem) -> tuple[FloatArray, FloatArray]:
        """Lower bounds of the xy rows (normal·p_xy + s >= lb) and z rows (p_z + s >= lb)."""
        lb_xy = np.where(self.obs_active, self.obs_rhs - self.lam_xy * problem.big_m, -np.inf)
        lb_z = np.where(self.obs_active, problem.obs_top[None, :] - self.lam_z * problem.big_m, -np.inf)
        return lb_xy, lb_z

    def rate_rows(self, problem: ScaProblem) -> FloatArray:
        """Lower bounds of grad·p_n + σ_k >= lb on κ-slots (-inf elsewhere), (K, N+1)."""
        need = 1.0 + problem.config.rate_margin
        lb = need - self.rate_const
        return np.where(self.kappa, lb, -np.inf)

    def data_rows(self, problem: ScaProblem) -> tuple[FloatArray, FloatArray]:
        """Coefficients (K, N+1, 3) and lower bounds (K,) of Σ_n δ grad·p_n + s_k >= lb."""
        k_mask = self.kappa.astype(float)
        k_mask[:, 0] = 0.0
        coef = problem.slot_s * self.rate_grad * k_mask[:, :, None]
        need = problem.bits_required / problem.r_th * (1.0 + problem.config.data_margin)
        lb = need - problem.slot_s * np.sum(self.rate_const * k_mask, axis=1)
        active = problem.bits_required > 0
        return coef, np.where(active, lb, -np.inf)


def effort(weights: FloatArray, v: FloatArray, a: FloatArray, j: FloatArray) -> float:
    """f1 of eq. (24): ω1 Σ|v[n]|² + ω2 Σ|a[n]|² + ω3 Σ|j[n]|² (n = 1..N for v, a)."""
    return float(weights[0] * np.sum(v[1:] ** 2) + weights[1] * np.sum(a[1:] ** 2) + weights[2] * np.sum(j**2))


def rate_and_gradient(channel: Channel, p: FloatArray, k: int, jammers: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Exact rate (11) of SN k at positions p (N, 3) and its gradient (N, 3), jammers (N, J, 3)."""
    pts = np.atleast_2d(np.asarray(p, dtype=float))
    dk = pts - channel.sensor_pos[k]
    d2k = np.maximum(np.sum(dk * dk, axis=1), MIN_DISTANCE_M**2)
    alpha = channel.alpha
    sig = channel.sensor_power_w[k] * channel.mu0 * d2k ** (-alpha / 2.0)
    dsig = -alpha * (sig / d2k)[:, None] * dk
    itot = np.full(pts.shape[0], channel.noise_w)
    ditot = np.zeros_like(pts)
    if jammers.shape[1] > 0:
        dj = pts[:, None, :] - jammers
        d2j = np.maximum(np.sum(dj * dj, axis=2), MIN_DISTANCE_M**2)
        ij = channel.jammer_power_w[None, :] * channel.mu0 * d2j ** (-alpha / 2.0)
        itot = itot + ij.sum(axis=1)
        ditot = np.sum((-alpha * ij / d2j)[:, :, None] * dj, axis=1)
    rate = channel.share_hz * np.log2(1.0 + sig / itot)
    grad = (
        channel.share_hz
        / math.log(2.0)
        * (dsig * itot[:, None] - sig[:, None] * ditot)
        / (itot * (itot + sig))[:, None]
    )
    return rate, grad


def _exact_rates(problem: ScaProblem, p: FloatArray) -> FloatArray:
    """(K, N+1) exact rates (11) in units of r_th."""
    out = np.empty((problem.n_sensors, p.shape[0]))
    for k in range(problem.n_sensors):
        out[k] = problem.channel.rate_bps(p, k, problem.jammers) / problem.r_th
    return out


def update_masks(
    problem: ScaProblem, p: FloatArray, kappa: BoolArray | None, lam_xy: FloatArray | None
) -> tuple[BoolArray, FloatArray, FloatArray]:
    """Round κ and λ on the trajectory p (docs/paper-corrections.md, (43), (52)).

    κ_k[n] = 1 where the exact rate reaches r_th (1 + margin) — kept where it was
    already 1 and still holds; new slots are added only while SN k still needs
    data, so a satisfied SN does not tie more slots down. λ picks, per slot and
    obstacle, the side of the "or" (44) that p satisfies or violates least.
    """
    cfg = problem.config
    rates = _exact_rates(problem, p)
    ok = rates >= 1.0 + cfg.rate_margin
    if kappa is None:
        new_kappa = ok
    else:
        promised = problem.slot_s * np.sum(np.where(kappa[:, 1:] & ok[:, 1:], rates[:, 1:], 0.0), axis=1)
        short = promised < problem.bits_required / problem.r_th * (1.0 + cfg.data_margin)
        new_kappa = (kappa & ok) | (ok & short[:, None])
    new_kappa = new_kappa & (problem.bits_required[:, None] > 0)
    new_kappa[:, 0] = False
    new_lam_xy, new_lam_z = _obstacle_masks(problem, p, lam_xy)
    return new_kappa, new_lam_xy, new_lam_z


def _obstacle_masks(problem: ScaProblem, p: FloatArray, lam_xy: FloatArray | None) -> tuple[FloatArray, FloatArray]:
    """λ of :func:`update_masks` alone (no rates needed)."""
    n1 = p.shape[0]
    m_obs = problem.n_obstacles
    dist = np.linalg.norm(p[:, None, :2] - problem.obs_center[None, :, :], axis=2) if m_obs else np.zeros((n1, 0))
    def_xy = problem.obs_radius_plan[None, :] - dist
    def_z = np.where(problem.obs_over_ok[None, :], problem.obs_top[None, :] - p[:, 2:3], np.inf)
    use_z = (def_z < def_xy) & (def_xy > 0)
    if lam_xy is not None:
        # Keep the side already chosen unless the other one is now clearly better.
        prev_z = lam_xy > 0.5
        use_z = np.where(prev_z, ~((def_xy <= 0) & (def_z > 0)), use_z)
        use_z &= problem.obs_over_ok[None, :]
    new_lam_xy = use_z.astype(float)
    return new_lam_xy, 1.0 - new_lam_xy


def linearize(
    problem: ScaProblem,
    p_ref: FloatArray,
    kappa: BoolArray,
    lam_xy: FloatArray,
    lam_z: FloatArray,
    prox_data: float,
) -> Linearization:
    """Tangents (49) and the Taylor-expanded rate (11) at p^r."""
    n1 = p_ref.shape[0]
    m_obs = problem.n_obstacles
    k_sn = problem.n_sensors
    diff = p_ref[:, None, :2] - problem.obs_center[None, :, :]
    dist = np.linalg.norm(diff, axis=2)
    # Direction of travel gives the normal when p^r sits on an obstacle's axis.
    travel = np.gradient(p_ref[:, :2], axis=0) if n1 > 1 else np.zeros((n1, 2))
    perp = np.column_stack([-travel[:, 1], travel[:, 0]])
    perp_norm = np.linalg.norm(perp, axis=1, keepdims=True)
    perp = np.where(perp_norm > 1e-9, perp / np.maximum(perp_norm, 1e-12), np.array([[0.0, 1.0]]))
    normal = np.where(
        (dist > 1e-6)[:, :, None], diff / np.maximum(dist, 1e-12)[:, :, None], perp[:, None, :] * np.ones((1, m_obs, 1))
    )
    rhs = problem.obs_radius_plan[None, :] + np.einsum("nmi,mi->nm", normal, problem.obs_center)
    active = dist < problem.obs_radius_plan[None, :] + problem.config.prune_m
    active[0, :] = False
    grad = np.zeros((k_sn, n1, 3))
    const = np.zeros((k_sn, n1))
    for k in range(k_sn):
        r, g = rate_and_gradient(problem.channel, p_ref, k, problem.jammers)
        grad[k] = g / problem.r_th
        const[k] = r / problem.r_th - np.sum(grad[k] * p_ref, axis=1)
    data_slots = np.any(kappa, axis=0)
    prox = np.where(data_slots, prox_data, 0.0) + problem.config.prox_all
    prox[0] = 0.0
    return Linearization(
        p_ref=p_ref,
        kappa=kappa.copy(),
        lam_xy=lam_xy,
        lam_z=lam_z,
        obs_active=active,
        obs_normal=normal,
        obs_rhs=rhs,
        rate_grad=grad,
        rate_const=const,
        prox=prox,
    )


@dataclass(frozen=True, slots=True)
class ScaOutcome:
    """Result of Algorithm 4: the last iterate and how the iteration went.

    ``best``: the iterate ``accept`` took with the least effort f1 (24) (the
    first one when the run stopped there), None when it took none or there was
    no ``accept``. ``out_of_time``: ``stop`` ended the run before ``max_iters``.
    """

    solution: QpSolution
    linearization: Linearization
    iterations: int
    converged: bool
    objectives: tuple[float, ...]
    slacks: tuple[SlackActive, ...]  # slacks of the last iterate that were needed
    history: tuple[QpSolution, ...] = ()
    accepted: bool = False  # stopped early: ``accept`` took this iterate
    best: QpSolution | None = None
    out_of_time: bool = False

    @property
    def gap(self) -> float:
        """Relative change of the objective in the last iteration (NaN after a single one)."""
        if len(self.objectives) < 2:
            return 0.0 if self.converged else math.nan
        prev, last = self.objectives[-2], self.objectives[-1]
        return abs(last - prev) / max(abs(prev), 1e-9)


def _active_slacks(sol: QpSolution, tol: float = 1e-4) -> tuple[SlackActive, ...]:
    """The slacks of ``sol`` above ``tol``: the linearised rows they soften did not hold."""
    out: list[SlackActive] = []
    if np.max(sol.slack_obstacle, initial=0.0) > tol:
        out.append(SlackActive(SlackKind.OBSTACLE, float(np.max(sol.slack_obstacle))))
    for k, s in enumerate(sol.slack_rate):
        if s > tol:
            out.append(SlackActive(SlackKind.RATE, float(s), k))
    for k, s in enumerate(sol.slack_data):
        if s > tol:
            out.append(SlackActive(SlackKind.DATA, float(s), k))
    return tuple(out)


def run_sca(
    problem: ScaProblem,
    p_init: FloatArray,
    kappa_init: BoolArray,
    solver: QpSolver,
    *,
    max_iters: int,
    tol: float,
    keep_history: bool = False,
    accept: Callable[[QpSolution], bool] | None = None,
    stop_at_first: bool = True,
    stop: Callable[[], bool] | None = None,
) -> ScaOutcome:
    """Algorithm 4: solve P1 at p^r, move p^r to the solution, until the objective settles.

    Stops when the relative change of the subproblem objective is below ``tol``
    (after κ and λ have stopped changing) or after ``max_iters`` iterations.
    With ``accept`` (the exact check) every iterate is offered to it: with
    ``stop_at_first`` the run ends at the first one it takes (a receding-horizon
    planner takes the first plan that passes the exact check; the following
    replans keep iterating from it), otherwise it goes on and remembers the one
    with the least effort (``best``). ``stop`` (the time budget) is asked before
    every iteration after the first; a QP solve is never interrupted.
    """
    cfg = problem.config
    p_ref = np.asarray(p_init, dtype=float).copy()
    kappa = np.asarray(kappa_init, dtype=bool).copy() & (problem.bits_required[:, None] > 0)
    kappa[:, 0] = False
    lam_xy, lam_z = _obstacle_masks(problem, p_ref, None)
    prox = cfg.prox_data
    objectives: list[float] = []
    history: list[QpSolution] = []
    sol: QpSolution | None = None
    lin: Linearization | None = None
    best: QpSolution | None = None
    converged = False
    accepted = False
    out_of_time = False
    it = 0
    while it < max_iters:
        if it >= 1 and stop is not None and stop():
            out_of_time = True
            break
        it += 1
        lin = linearize(problem, p_ref, kappa, lam_xy, lam_z, prox)
        sol = solver.solve(problem, lin)
        objectives.append(sol.objective)
        if keep_history:
            history.append(sol)
        if accept is not None and accept(sol):
            if best is None or sol.effort < best.effort:
                best = sol
            if stop_at_first:
                # Accepted: the mask and proximal updates below would only shape a next iteration.
                accepted = True
                p_ref = sol.p
                break
        masks_changed = False
        if it <= cfg.kappa_free_iters:
            new_kappa, new_lxy, new_lz = update_masks(problem, sol.p, kappa, lam_xy)
            masks_changed = bool(np.any(new_kappa != kappa) or np.any(new_lxy != lam_xy))
            kappa, lam_xy, lam_z = new_kappa, new_lxy, new_lz
        # Where the exact rate falls short of the linear model, tighten the proximal term.
        if np.any(lin.kappa):
            model = np.einsum("kni,ni->kn", lin.rate_grad, sol.p) + lin.rate_const
            exact = _exact_rates(problem, sol.p)
            if np.any((exact < model - 0.1 * cfg.rate_margin) & lin.kappa):
                prox = min(prox * cfg.prox_growth, cfg.prox_max)
            elif cfg.prox_shrink > 1.0:
                # The model held everywhere: a looser trust region lets the next step go further.
                prox = max(prox / cfg.prox_shrink, cfg.prox_min)
        if len(objectives) >= 2 and not masks_changed:
            prev = objectives[-2]
            if abs(sol.objective - prev) <= tol * max(abs(prev), 1e-9):
                converged = True
                p_ref = sol.p
                break
        p_ref = sol.p
    assert sol is not None and lin is not None  # max_iters >= 1
    return ScaOutcome(
        solution=sol,
        linearization=replace(lin, p_ref=lin.p_ref),
        iterations=it,
        converged=converged,
        objectives=tuple(objectives),
        slacks=_active_slacks(sol),
        history=tuple(history),
        accepted=accepted,
        best=best,
        out_of_time=out_of_time,
    )
