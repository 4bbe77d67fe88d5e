"""Did a robustness flight succeed? :func:`judge` a summary against its scenario's ground truth.

Success needs all of:

* a summary (the flight ran to an end) that says ``completed`` (landed at the goal);
* ``min_clearance_m`` ≥ 0 (eq. 44 never violated over the flown track);
* every SN the ground truth calls servable collected in full (``bits_collected`` ≥ ``bits_required``);
* every SN the ground truth calls unservable reported ``servable: false`` by the companion (or,
  should it happen, collected in full anyway).

Every failed condition gives one :class:`Failure`: a short ``category`` to group by and a
``detail`` with the numbers and the companion's own words (outcome, final phase, last events).
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

__all__ = ["Failure", "Verdict", "group_failures", "judge", "starvation_signs"]

# Event kinds worth quoting when a flight fails (phase changes are in final_phase already).
TELLING_EVENTS = ("sensor", "guard", "failsafe", "link", "error", "pilot")
# What a starved process looks like from the companion (on a loopback SITL no packet is really lost):
# telemetry older than the hold threshold, or the autopilot's offboard-loss fallback.
STARVATION_MARKERS = ("telemetry lost", "setpoints lost")


@dataclass(frozen=True, slots=True)
class Failure:
    category: str
    detail: str


@dataclass(frozen=True, slots=True)
class Verdict:
    success: bool
    failures: tuple[Failure, ...]
    shortfall_bits: int
    clearance_violated: bool

    def as_dict(self) -> dict[str, Any]:
        return {"success": self.success, "failures": [{"category": f.category, "detail": f.detail}
                                                      for f in self.failures],
                "shortfall_bits": self.shortfall_bits, "clearance_violated": self.clearance_violated}


def _telling(summary: Mapping[str, Any], limit: int = 4) -> str:
    events = [e for e in summary.get("events") or [] if isinstance(e, Mapping) and e.get("kind") in TELLING_EVENTS]
    texts = [f"t={e.get('t_s')}: {e.get('text')}" for e in events[-limit:]]
    warns = [str(w) for w in summary.get("warnings") or []][:2]
    return "; ".join(texts + [f"warning: {w}" for w in warns])


def starvation_signs(summary: Mapping[str, Any] | None) -> list[str]:
    """Events of a flight that say the machine, not the planner, was too slow (loopback cannot lose packets)."""
    if summary is None:
        return []
    return [f"t={e.get('t_s')}: {e.get('text')}" for e in summary.get("events") or []
            if isinstance(e, Mapping) and any(m in str(e.get("text")) for m in STARVATION_MARKERS)]


def judge(summary: Mapping[str, Any] | None, error: str | None, expected_servable: Mapping[str, bool]) -> Verdict:
    """The verdict of one flight; ``expected_servable`` maps SN id -> ground-truth servability."""
    if summary is None:
        return Verdict(False, (Failure("no summary (flight error)", str(error)),), 0, False)
    failures: list[Failure] = []
    if not summary.get("completed"):
        why = f"outcome '{summary.get('outcome')}', final phase {summary.get('final_phase')}"
        more = _telling(summary)
        # Numbers (timeouts, heights) would split one reason into many groups.
        reason = re.sub(r"\d+(\.\d+)?", "#", str(summary.get("outcome")))
        failures.append(Failure(f"not completed: {reason}", why + (f"; {more}" if more else "")))
    clearance = summary.get("min_clearance_m")
    violated = isinstance(clearance, int | float) and clearance < 0.0
    if violated:
        failures.append(Failure("clearance violated", f"min clearance {clearance:.1f} m (eq. 44)"))
    shortfall = 0
    by_id = {str(s.get("id")): s for s in summary.get("sensors") or [] if isinstance(s, Mapping)}
    for sid, servable in expected_servable.items():
        s = by_id.get(sid, {})
        need = int(s.get("bits_required") or 0)
        got = int(s.get("bits_collected") or 0)
        full = got >= need
        if servable and not full:
            shortfall += need - got
            said = "" if s.get("servable", True) else f"; reported unservable: {s.get('reason')}"
            failures.append(Failure("data shortfall (servable SN)",
                                    f"{sid}: {got / 1e3:.1f}/{need / 1e3:.1f} kbit{said}"))
        elif not servable and not full and s.get("servable") is not False:
            failures.append(Failure("unservable SN not reported unservable",
                                    f"{sid}: {got / 1e3:.1f}/{need / 1e3:.1f} kbit, reported servable"))
    return Verdict(not failures, tuple(failures), shortfall, violated)


def group_failures(items: Sequence[tuple[str, Verdict]]) -> dict[str, list[dict[str, str]]]:
    """category -> [{"scenario": key, "detail": ...}], categories by count (most first)."""
    groups: dict[str, list[dict[str, str]]] = {}
    for key, v in items:
        for f in v.failures:
            groups.setdefault(f.category, []).append({"scenario": key, "detail": f.detail})
    return dict(sorted(groups.items(), key=lambda kv: (-len(kv[1]), kv[0])))
