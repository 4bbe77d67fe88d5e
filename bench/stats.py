"""Aggregation of flight summaries for the benchmarks: metrics per flight, mean ± std per cell, markdown.

Pure functions over ``summary.json`` dicts (docs/flight-record.md), so they are tested on synthetic summaries.

Conventions, stated once here because every table uses them:

* ``completed`` is counted over every flight of a cell (a flight with no summary counts as not completed).
* Mission time, bits collected and the three energy measures are averaged over the *completed* flights
  only: an aborted flight stops early and would make time and energy look better.
* Min clearance and replan time are averaged over every flight that has a summary (a clearance
  violation or a slow solver on a failed flight is still a result).
* ``std`` is the sample standard deviation (ddof = 1); 0 for a single value.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

__all__ = [
    "METRICS",
    "CellStats",
    "MeanStd",
    "Metric",
    "aggregate",
    "flight_metrics",
    "format_mean_std",
    "markdown_table",
    "md_cell",
    "mean_std",
    "timing_markdown",
    "timing_summary",
]


@dataclass(frozen=True, slots=True)
class MeanStd:
    """Mean, sample standard deviation and count of the finite values of one metric."""

    mean: float
    std: float
    n: int

    def as_dict(self) -> dict[str, float | int]:
        return {"mean": self.mean, "std": self.std, "n": self.n}


@dataclass(frozen=True, slots=True)
class Metric:
    """One column of the tables: its key in :func:`flight_metrics`, header, and which flights count."""

    key: str
    header: str
    completed_only: bool
    digits: int


METRICS: tuple[Metric, ...] = (
    Metric("mission_time_s", "mission time [s]", True, 1),
    Metric("transit_s", "transit [s]", True, 1),
    Metric("bits_collected", "bits collected [kbit]", True, 1),
    Metric("paper_effort", "paper effort", True, 0),
    Metric("accel_integral", "∫|a|dt [m/s]", True, 1),
    Metric("propulsion_kj", "propulsion [kJ]", True, 2),
    Metric("min_clearance_m", "min clearance [m]", False, 1),
    Metric("replan_ms", "replan p50 [ms]", False, 1),
)


def mean_std(values: Iterable[float | None]) -> MeanStd | None:
    """Mean ± sample std of the finite values; None when there are none."""
    xs = [float(v) for v in values if v is not None and math.isfinite(float(v))]
    if not xs:
        return None
    mean = sum(xs) / len(xs)
    if len(xs) < 2:
        return MeanStd(mean, 0.0, len(xs))
    var = sum((x - mean) ** 2 for x in xs) / (len(xs) - 1)
    return MeanStd(mean, math.sqrt(var), len(xs))


def _num(value: Any) -> float | None:
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    return float(value) if math.isfinite(float(value)) else None


def flight_metrics(summary: Mapping[str, Any] | None) -> dict[str, float | None]:
    """The table metrics of one flight from its summary; every value None for a flight without one.

    ``bits_collected`` is in kbit, summed over the SNs; ``propulsion_kj`` is ``energy.propulsion_j`` / 1000;
    ``replan_ms`` is the median solve time (``solve_ms.p50``).
    """
    out: dict[str, float | None] = {m.key: None for m in METRICS}
    out["completed"] = None
    if summary is None:
        return out
    out["completed"] = 1.0 if summary.get("completed") else 0.0
    out["mission_time_s"] = _num(summary.get("mission_time_s"))
    out["transit_s"] = _num(summary.get("transit_s"))
    bits = [_num(s.get("bits_collected")) for s in summary.get("sensors") or [] if isinstance(s, Mapping)]
    out["bits_collected"] = sum(b or 0.0 for b in bits) / 1e3 if bits else 0.0
    energy = summary.get("energy") or {}
    out["paper_effort"] = _num(energy.get("paper_effort"))
    out["accel_integral"] = _num(energy.get("accel_integral"))
    prop = _num(energy.get("propulsion_j"))
    out["propulsion_kj"] = None if prop is None else prop / 1e3
    out["min_clearance_m"] = _num(summary.get("min_clearance_m"))
    solve = summary.get("solve_ms") or {}
    out["replan_ms"] = _num(solve.get("p50")) if isinstance(solve, Mapping) else None
    return out


@dataclass(frozen=True, slots=True)
class CellStats:
    """One table cell (a mission × planner): flights, completions, and mean ± std of every metric."""

    flights: int
    completed: int
    metrics: Mapping[str, MeanStd | None]

    def as_dict(self) -> dict[str, Any]:
        return {"flights": self.flights, "completed": self.completed,
                "metrics": {k: (v.as_dict() if v is not None else None) for k, v in self.metrics.items()}}

    def mean(self, key: str) -> float | None:
        v = self.metrics.get(key)
        return None if v is None else v.mean


def aggregate(summaries: Sequence[Mapping[str, Any] | None]) -> CellStats:
    """Mean ± std per metric of one cell's flights (conventions in the module docstring)."""
    rows = [flight_metrics(s) for s in summaries]
    done = [r for r in rows if r["completed"] == 1.0]
    flown = [r for r in rows if r["completed"] is not None]
    metrics = {m.key: mean_std(r[m.key] for r in (done if m.completed_only else flown)) for m in METRICS}
    return CellStats(flights=len(rows), completed=len(done), metrics=metrics)


def format_mean_std(v: MeanStd | None, digits: int) -> str:
    """``12.3 ± 0.4`` (or ``–`` when nothing was measured)."""
    if v is None:
        return "–"
    return f"{v.mean:.{digits}f} ± {v.std:.{digits}f}"


def md_cell(text: str) -> str:
    """Text made safe for a markdown table cell (a bare '|' would split the column)."""
    return text.replace("|", "\\|")


def markdown_table(rows: Sequence[tuple[str, str, CellStats]]) -> str:
    """A markdown table: one row per (mission, planner) cell, the columns of :data:`METRICS`."""
    head = ["mission", "planner", "completed", *(m.header for m in METRICS)]
    lines = ["| " + " | ".join(md_cell(h) for h in head) + " |", "|" + "---|" * len(head)]
    for mission, planner, cell in rows:
        cols = [mission, planner, f"{cell.completed}/{cell.flights}"]
        cols += [format_mean_std(cell.metrics.get(m.key), m.digits) for m in METRICS]
        lines.append("| " + " | ".join(md_cell(c) for c in cols) + " |")
    return "\n".join(lines) + "\n"


def timing_summary(timings: Iterable[Mapping[str, Any] | None]) -> dict[str, Any]:
    """Flights' timing (``FlightTiming.as_dict()``, None for a flight without one) over a set of flights.

    How many were within the limits, and the worst (and median) of each number over the flights.
    """
    ts = [t for t in timings if t is not None]

    def over(key: str) -> list[float]:
        return [float(t[key]) for t in ts if isinstance(t.get(key), int | float)]

    out: dict[str, Any] = {"flights": len(ts), "within_limits": sum(bool(t.get("within_limits")) for t in ts),
                           "late_replan_flights": sum(1 for t in ts if (t.get("late_replans") or 0) > 0)}
    for key in ("setpoint_p99_ms", "setpoint_max_ms", "solve_p95_ms", "solve_max_ms"):
        xs = sorted(over(key))
        out[f"{key}_max"] = xs[-1] if xs else None
        out[f"{key}_median"] = xs[len(xs) // 2] if xs else None
    return out


def timing_markdown(by_planner: Mapping[str, Mapping[str, Any]]) -> str:
    """Per planner: flights within the timing limits, and the worst setpoint interval and replan numbers."""
    lines = ["Wall-clock, at the flights' speed-up; limits: setpoint interval p99 ≤ 1.5 and max ≤ 5 setpoint "
             "periods, replan solve p95 within the replan lead, no replan discarded as late "
             "(`bench/judge.py`, `TimingLimits`).\n",
             "| planner | within limits | setpoint p99 (worst) [ms] | setpoint max (worst) [ms] "
             "| solve p95 (worst) [ms] | solve max (worst) [ms] | flights with late replans |",
             "|---|---|---|---|---|---|---|"]

    def num(x: Any) -> str:
        return f"{x:.1f}" if isinstance(x, int | float) else "–"

    for p, t in by_planner.items():
        lines.append(f"| {p} | {t['within_limits']}/{t['flights']} | {num(t['setpoint_p99_ms_max'])} | "
                     f"{num(t['setpoint_max_ms_max'])} | {num(t['solve_p95_ms_max'])} | {num(t['solve_max_ms_max'])} "
                     f"| {t['late_replan_flights']} |")
    return "\n".join(lines) + "\n"
