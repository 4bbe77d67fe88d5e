"""The data-limited lower bound of a mission's time: :func:`data_time_bound`.

No plan collects SN k's Q_k bits faster than at the best rate (11) anywhere in
the flyable space, r*_k = max_p r_k(p) over h_min <= h <= h_max (with the
jammers where the plan assumes them). The bound used to judge a plan's length
is

    T_lb = T_transit + Σ_k Q_k / r*_k

with T_transit the time of the plan from the start to the goal that collects
nothing (the same planner, no data asked). It is the figure a plan's mission
time is compared with (``bench.data_volume``, docs/planning-at-scale.md): a plan
that hovers at the best point for exactly its data and adds only the transit
would meet it; collecting on the way can beat it, detours and stops cost on top.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from companion.planning.context import PlanContext, context_for
from companion.planning.sca import rate_and_gradient
from uavdc.mission import Mission

__all__ = ["DataBound", "best_rate_bps", "data_time_bound"]

FloatArray = NDArray[np.float64]

# The search for r*_k: a grid of GRID_POINTS² over ±GRID_HALF_M around the SN at GRID_HEIGHTS
# heights, then gradient ascent from the best grid points (the rate is smooth away from the SN).
GRID_HALF_M = 150.0
GRID_POINTS = 61
GRID_HEIGHTS = 6
ASCENT_STARTS = 3
ASCENT_STEPS = 200


@dataclass(frozen=True, slots=True)
class DataBound:
    """T_lb = transit_s + Σ data_s; ``best_rate_bps`` r*_k and where it is (x, y, h)."""

    transit_s: float
    data_s: tuple[float, ...]
    best_rate_bps: tuple[float, ...]
    best_at: tuple[tuple[float, float, float], ...]

    @property
    def total_s(self) -> float:
        return self.transit_s + float(sum(self.data_s))


def _clip_heights(p: FloatArray, mission: Mission) -> FloatArray:
    out = p.copy()
    out[:, 2] = np.clip(out[:, 2], mission.vehicle.h_min_m, mission.vehicle.h_max_m)
    return out


def best_rate_bps(ctx: PlanContext, k: int) -> tuple[float, FloatArray]:
    """r*_k: the best exact rate (11) of SN k over the flyable heights, and where it is reached."""
    mission = ctx.mission
    veh = mission.vehicle
    sn = ctx.channel.sensor_pos[k]
    xs = np.linspace(sn[0] - GRID_HALF_M, sn[0] + GRID_HALF_M, GRID_POINTS)
    ys = np.linspace(sn[1] - GRID_HALF_M, sn[1] + GRID_HALF_M, GRID_POINTS)
    hs = np.linspace(veh.h_min_m, min(veh.h_max_m, veh.h_min_m + GRID_HALF_M), GRID_HEIGHTS)
    gx, gy, gh = np.meshgrid(xs, ys, hs, indexing="ij")
    pts = np.column_stack([gx.ravel(), gy.ravel(), gh.ravel()])
    jam = np.broadcast_to(ctx.jammers_xyh[None], (pts.shape[0], *ctx.jammers_xyh.shape))
    rate = ctx.channel.rate_bps(pts, k, jam)
    starts = pts[np.argsort(rate)[-ASCENT_STARTS:]]
    best_r, best_p = float(np.max(rate)), pts[int(np.argmax(rate))]
    step = (xs[1] - xs[0]) / 2.0
    for p0 in starts:
        p = p0[None, :].copy()
        r, g = rate_and_gradient(ctx.channel, p, k, jam[:1])
        s = step
        for _ in range(ASCENT_STEPS):
            norm = float(np.linalg.norm(g[0]))
            if norm <= 0.0 or s < 1e-3:
                break
            trial = _clip_heights(p + s * g / norm, mission)
            r_t, g_t = rate_and_gradient(ctx.channel, trial, k, jam[:1])
            if r_t[0] > r[0]:
                p, r, g = trial, r_t, g_t
                s *= 1.5
            else:
                s /= 2.0
        if r[0] > best_r:
            best_r, best_p = float(r[0]), p[0]
    return best_r, np.asarray(best_p, dtype=float)


def data_time_bound(mission: Mission, transit_s: float, ctx: PlanContext | None = None) -> DataBound:
    """T_lb of ``mission`` (jammers at t0 unless ``ctx`` says otherwise) given the transit time ``transit_s``."""
    context = ctx or context_for(mission, None)
    rates: list[float] = []
    where: list[tuple[float, float, float]] = []
    data: list[float] = []
    for k, sensor in enumerate(mission.sensors):
        r, p = best_rate_bps(context, k)
        rates.append(r)
        where.append((float(p[0]), float(p[1]), float(p[2])))
        if sensor.data_bits <= 0:
            data.append(0.0)
        else:  # below r_th nothing is collected (11): no plan serves the SN
            data.append(float(sensor.data_bits) / r if r >= context.channel.min_rate_bps else float("inf"))
    return DataBound(transit_s=transit_s, data_s=tuple(data), best_rate_bps=tuple(rates), best_at=tuple(where))
