"""Setpoint steps and what in the record explains them.

A fault-free flight sends no setpoint step above the continuity bar
(:data:`companion.review.metrics.JUMP_MAX_M`, each setpoint against the previous one advanced by
their mean velocity). Under faults a larger step may be right, when the record says why: the
guard stopped the command, the autopilot fell back to its own mode and the companion took it
back, the flight held or returned, the stream itself stalled. :func:`explain_steps` pairs each
step above the bar with the companion's event that explains it, from :data:`BEFORE_S` before the
step to :data:`AFTER_S` after it (the event says when the companion noticed; the step comes when
the stream resumes, or a little before the event is written). A step nothing explains is a finding.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from companion.review.metrics import JUMP_MAX_M, SetpointJumps, setpoint_jumps

__all__ = ["AFTER_S", "BEFORE_S", "Step", "explain_steps", "explains", "record_steps"]

BEFORE_S = 5.0  # vehicle s: an explaining event this long before the step
AFTER_S = 1.0  # vehicle s: ... or this long after it
# Event kinds that stand for a stop, a fall-back or a take-back of the command.
EXPLAINING_KINDS = frozenset({"guard", "failsafe", "setpoints"})
# Phases the command stops or is handed to the autopilot in, and "telemetry back" (a hold ends).
EXPLAINING_PHASES = ("HOLD", "RTL", "LAND", "ABORT")


@dataclass(frozen=True, slots=True)
class Step:
    """One setpoint step above the bar: when (vehicle s), how large (m), and the event that explains it."""

    t_s: float
    size_m: float
    explained_by: str | None  # "kind: text" of the explaining event; None when nothing does


def explains(event: Mapping[str, Any]) -> bool:
    """Whether ``event`` (a ``summary.json`` event) stands for a stop or a take-back of the command."""
    kind, text = str(event.get("kind", "")), str(event.get("text", ""))
    if kind in EXPLAINING_KINDS:
        return True
    if kind == "phase":
        return any(p in text for p in EXPLAINING_PHASES)
    return kind == "link" and "telemetry" in text


def explain_steps(jumps: SetpointJumps | None, events: Sequence[Mapping[str, Any]],
                  bar_m: float = JUMP_MAX_M) -> list[Step]:
    """Every step of ``jumps`` above ``bar_m``, each with the nearest explaining event in its window."""
    if jumps is None:
        return []
    telling = [(float(e["t_s"]), f"{e.get('kind')}: {e.get('text')}") for e in events
               if isinstance(e.get("t_s"), int | float) and explains(e)]
    out = []
    for i in np.flatnonzero(jumps.jump_m > bar_m):
        t = float(jumps.t_s[i])
        near = [(abs(te - t), text) for te, text in telling if t - BEFORE_S <= te <= t + AFTER_S]
        out.append(Step(t, float(jumps.jump_m[i]), min(near)[1] if near else None))
    return out


def record_steps(out: Path) -> list[Step]:
    """The steps of the record in ``out`` (flight.tlog, and summary.json's events)."""
    from companion.review.record import load_record

    record = load_record(out)
    events = record.extra.get("events")
    return explain_steps(setpoint_jumps(record.setpoints),
                         [e for e in events if isinstance(e, Mapping)] if isinstance(events, list) else [])
