"""``planner.jsonl``: one JSON line per replan (docs/flight-record.md, "Flight record").

``companion/review``, ``bench/`` and the tests read these records; their fields and
rounding are the format.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Any, TextIO

import numpy as np

from companion.planning.types import Corridor, JammerEstimate, PlanResult, VehicleState
from companion.runtime.planner_worker import ReplanFailure, ReplanOutcome
from uavdc.mission import Mission

__all__ = ["PlannerLog", "ReplanPacing"]


@dataclass(frozen=True, slots=True)
class ReplanPacing:
    """How one replan was paced: the planner's time budget (wall ms), how far ahead of the request its start
    lay (vehicle s), the vehicle clock's rate then (vehicle s per wall s) and the end-to-end latency from the
    request to the adoption decision (wall ms: the worker's solve, the transfer both ways, the handover)."""

    budget_ms: float
    lead_s: float
    clock_rate: float
    latency_ms: float


class PlannerLog:
    """Writes replan records to ``stream`` (line-buffered); with no stream, records are dropped."""

    def __init__(self, mission: Mission, stream: TextIO | None) -> None:
        self._mission = mission
        self._stream = stream

    def record(self, start: VehicleState, res: PlanResult | None, jammers: list[JammerEstimate],
               outcome: ReplanOutcome | ReplanFailure, *, tracked: tuple[float, dict[int, list[float]]],
               bits_remaining: np.ndarray, bits_requested: np.ndarray, adopted: bool = False,
               ahead: bool = False, pacing: ReplanPacing | None = None) -> None:
        """One replan from ``start``: its result (None when the worker failed), the jammers it was given,
        the tracker's estimates when it was made (``tracked``), the data missing / asked for, whether the
        setpoint stream took it over (``adopted``: false for a failed, infeasible or discarded plan) and
        whether it was the flight's first plan, the whole mission from the hover (``ahead``), and how it was
        paced (``pacing``)."""
        if self._stream is None:
            return
        tracked_t, tracked_pos = tracked
        doc: dict[str, Any] = {
            "t_s": round(start.t_s, 3),
            "kind": "ahead" if ahead else "replan",
            "solve_ms": round(res.stats.ms if res else outcome.wall_ms, 3),
            "adopted": adopted,
            "iterations": res.stats.iterations if res else 0,
            "status": (res.stats.status if res.feasible else "infeasible") if res else "failed",
            "objective": res.stats.objective if res and math.isfinite(res.stats.objective) else None,
            "initializer": res.stats.initializer if res else self._mission.planner.initializer,
            "feasible": bool(res.feasible) if res else False,
            "reasons": list(res.reasons) if res else [getattr(outcome, "reason", "")],
            "corridors": [
                {"sensor_id": c.sensor_id, "height_m": c.height_m, "polygon": np.round(c.polygon, 2).tolist()}
                if isinstance(c, Corridor) else {"sensor_id": c.sensor_id, "unservable": c.reason, "polygon": []}
                for c in (res.corridors if res else ())
            ],
            "path": np.round(np.column_stack([res.trajectory.t_s, res.trajectory.p]), 3).tolist() if res else [],
            # Estimates predicted to t_s (the plan's start, a lead ahead), as the planner used them, and
            # the tracker's estimate at the time the replan was made ("tracked", what tracking is judged on).
            "jammers": [
                {"id": self._mission.jammers[j.index].id, "position": np.round(j.position, 2).tolist(),
                 "velocity": np.round(j.velocity, 3).tolist(), "radius_m": round(float(j.radius_m), 2),
                 "cov": np.round(j.cov[:2, :2], 3).tolist(),
                 **({"tracked": {"t_s": round(tracked_t, 3), "position": tracked_pos[j.index]}}
                    if j.index in tracked_pos else {})}
                for j in jammers
            ],
            "bits_remaining": bits_remaining.tolist(),
            "bits_requested": bits_requested.tolist(),  # what the planner was asked for (skipped SNs = 0)
        }
        if pacing is not None:
            # worker_ms: the worker's own wall time for the request (solve_ms and what the worker did around it).
            doc |= {"latency_ms": round(pacing.latency_ms, 3), "worker_ms": round(outcome.wall_ms, 3),
                    "budget_ms": round(pacing.budget_ms, 3),
                    "lead_s": round(pacing.lead_s, 3), "clock_rate": round(pacing.clock_rate, 4)}
        self._stream.write(json.dumps(doc, allow_nan=False) + "\n")
