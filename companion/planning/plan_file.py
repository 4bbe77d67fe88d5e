"""The plan file of ``companion plan --out plan.json`` (docs/flight-record.md, section "Plan file").

Mission frame (x north, y east, h up), SI units; bits and clearance come from the
exact check; the reasons are the words of
:attr:`~companion.planning.types.PlanResult.reasons`.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.planning.types import Corridor, PlanResult
from uavdc.mission import Mission

__all__ = ["plan_to_json"]

FloatArray = NDArray[np.float64]


def _num(x: float) -> float | None:
    return None if not math.isfinite(x) else round(float(x), 6)


def _rows(a: FloatArray) -> list[list[float]]:
    return np.round(np.asarray(a, dtype=float), 6).tolist()


def plan_to_json(result: PlanResult, mission: Mission) -> dict[str, Any]:
    """The plan file's document for ``result`` (JSON-ready)."""
    tr = result.trajectory
    jerk = np.vstack([tr.j, np.zeros((1, 3))]) if tr.j.shape[0] == tr.p.shape[0] - 1 else np.zeros_like(tr.p)
    corridors = [
        {"sensor_id": c.sensor_id, "height_m": c.height_m, "polygon": _rows(c.polygon)}
        for c in result.corridors
        if isinstance(c, Corridor)
    ]
    return {
        "mission": mission.name,
        "feasible": bool(result.feasible),
        "slot_s": mission.planner.slot_s,
        "trajectory": {
            "t_s": np.round(tr.t_s, 6).tolist(),
            "position": _rows(tr.p),
            "velocity": _rows(tr.v),
            "acceleration": _rows(tr.a),
            "jerk": _rows(jerk),
        },
        "sensors": [
            {
                "id": s.sensor_id,
                "servable": s.servable,
                "reason": s.reason,
                "bits_required": s.bits_required,
                "bits_collected": round(float(s.bits_collected), 1),
            }
            for s in result.sensors
        ],
        "corridors": corridors,
        "min_clearance_m": _num(result.min_clearance_m),
        "solve": {
            "ms": round(result.stats.ms, 3),
            "iterations": result.stats.iterations,
            "status": result.stats.status,
            "objective": _num(result.stats.objective),
            "initializer": result.stats.initializer,
            "gap": _num(result.stats.gap),
        },
        "reasons": list(result.reasons),
        "notes": list(result.notes),
    }
