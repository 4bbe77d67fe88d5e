"""The paper's comparison claims (Section 4, Figs. 7, 8, 10, 11) checked against measured cells.

Each claim is a pure function of the cells (``(mission, planner) -> CellStats``) and yields a
:class:`Claim` with the numbers it used and a verdict: ``holds``, ``does not hold`` or
``not measured`` (a cell is missing or none of its flights completed).

Energy is the paper's own measure in Fig. 8, the acceleration integral ∫|a|dt; the other two
measures are listed next to it in ``numbers``. "About the same time" means within
``SAME_TIME_REL`` of each other (the paper reads 25 s vs 25 s off a plot).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from bench.stats import CellStats

__all__ = [
    "DATA_MISSIONS",
    "ENVIRONMENTS",
    "SAME_TIME_REL",
    "Claim",
    "check_claims",
]

Cells = Mapping[tuple[str, str], CellStats]

ENVIRONMENTS = {"no": "paper-no-jamming", "static": "paper-static-jamming", "dynamic": "paper-dynamic-jamming"}
DATA_MISSIONS = ("paper-data-0", "paper-data-100k", "paper-data-500k", "paper-data-1m")
# Relative difference of two mean mission times still called "about the same".
SAME_TIME_REL = 0.15
ENERGY = "accel_integral"
ENERGY_ALL = ("accel_integral", "paper_effort", "propulsion_kj")

HOLDS = "holds"
FAILS = "does not hold"
UNMEASURED = "not measured"


@dataclass(frozen=True, slots=True)
class Claim:
    """One claim of the paper, the measured numbers behind it, and the verdict."""

    key: str
    statement: str
    verdict: str
    numbers: Mapping[str, Any] = field(default_factory=dict)
    detail: str = ""

    def as_dict(self) -> dict[str, Any]:
        return {"key": self.key, "statement": self.statement, "verdict": self.verdict,
                "numbers": dict(self.numbers), "detail": self.detail}


def _means(cells: Cells, mission: str, planners: Sequence[str], key: str) -> dict[str, float] | None:
    out: dict[str, float] = {}
    for p in planners:
        cell = cells.get((mission, p))
        v = None if cell is None else cell.mean(key)
        if v is None:
            return None
        out[p] = v
    return out


def _numbers(cells: Cells, missions: Sequence[str], planners: Sequence[str], keys: Sequence[str]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for m in missions:
        for p in planners:
            cell = cells.get((m, p))
            if cell is None:
                continue
            entry: dict[str, Any] = {"completed": f"{cell.completed}/{cell.flights}"}
            for k in keys:
                v = cell.metrics.get(k)
                entry[k] = None if v is None else {"mean": round(v.mean, 3), "std": round(v.std, 3), "n": v.n}
            out[f"{m}/{p}"] = entry
    return out


def _unmeasured(key: str, statement: str, numbers: Mapping[str, Any]) -> Claim:
    return Claim(key, statement, UNMEASURED, numbers, "a cell is missing or has no completed flight")


def _same_time(cells: Cells) -> Claim:
    m = ENVIRONMENTS["no"]
    statement = "Jamming-free, CFC and A* finish in about the same time (paper: both ≈ 25 s)."
    nums = _numbers(cells, [m], ["cfc", "astar"], ["mission_time_s"])
    t = _means(cells, m, ["cfc", "astar"], "mission_time_s")
    if t is None:
        return _unmeasured("no_jamming_same_time", statement, nums)
    rel = abs(t["cfc"] - t["astar"]) / max(0.5 * (t["cfc"] + t["astar"]), 1e-9)
    verdict = HOLDS if rel <= SAME_TIME_REL else FAILS
    return Claim("no_jamming_same_time", statement, verdict, nums,
                 f"CFC {t['cfc']:.1f} s vs A* {t['astar']:.1f} s: {100 * rel:.0f}% apart "
                 f"(tolerance {100 * SAME_TIME_REL:.0f}%)")


def _dwa_slower(cells: Cells) -> Claim:
    m = ENVIRONMENTS["no"]
    statement = "Jamming-free, DWA is slower than CFC and A* (paper: 30 s vs 25 s)."
    nums = _numbers(cells, [m], ["cfc", "astar", "dwa"], ["mission_time_s"])
    t = _means(cells, m, ["cfc", "astar", "dwa"], "mission_time_s")
    if t is None:
        return _unmeasured("no_jamming_dwa_slower", statement, nums)
    verdict = HOLDS if t["dwa"] > max(t["cfc"], t["astar"]) else FAILS
    return Claim("no_jamming_dwa_slower", statement, verdict, nums,
                 f"DWA {t['dwa']:.1f} s, CFC {t['cfc']:.1f} s, A* {t['astar']:.1f} s")


def _cfc_le_astar(env: str) -> Callable[[Cells], Claim]:
    def claim(cells: Cells) -> Claim:
        m = ENVIRONMENTS[env]
        key = f"{env}_jamming_cfc_energy_le_astar"
        statement = f"Under {env} jamming, CFC uses no more energy (∫|a|dt, Fig. 8) than A*."
        nums = _numbers(cells, [m], ["cfc", "astar"], ENERGY_ALL)
        e = _means(cells, m, ["cfc", "astar"], ENERGY)
        if e is None:
            return _unmeasured(key, statement, nums)
        verdict = HOLDS if e["cfc"] <= e["astar"] else FAILS
        return Claim(key, statement, verdict, nums, f"∫|a|dt: CFC {e['cfc']:.1f} vs A* {e['astar']:.1f} m/s")

    return claim


def _dwa_most_energy(env: str) -> Callable[[Cells], Claim]:
    def claim(cells: Cells) -> Claim:
        m = ENVIRONMENTS[env]
        key = f"{env}_jamming_dwa_most_energy"
        statement = f"With {env} jamming, DWA uses the most energy (∫|a|dt) of the three planners."
        nums = _numbers(cells, [m], ["cfc", "astar", "dwa"], ENERGY_ALL)
        e = _means(cells, m, ["cfc", "astar", "dwa"], ENERGY)
        if e is None:
            return _unmeasured(key, statement, nums)
        verdict = HOLDS if e["dwa"] > max(e["cfc"], e["astar"]) else FAILS
        return Claim(key, statement, verdict, nums,
                     f"∫|a|dt: DWA {e['dwa']:.1f}, CFC {e['cfc']:.1f}, A* {e['astar']:.1f} m/s")

    return claim


def _grows(metric: str, label: str) -> Callable[[Cells], Claim]:
    def claim(cells: Cells) -> Claim:
        key = f"data_{metric}_grows"
        statement = f"With CFC, {label} grows with the data volume (0 → 100 kbit → 500 kbit → 1 Mbit)."
        nums = _numbers(cells, DATA_MISSIONS, ["cfc"], [metric])
        vals = [None if cells.get((m, "cfc")) is None else cells[(m, "cfc")].mean(metric) for m in DATA_MISSIONS]
        if any(v is None for v in vals):
            return _unmeasured(key, statement, nums)
        xs = [float(v) for v in vals if v is not None]
        bad = [f"{DATA_MISSIONS[i]} → {DATA_MISSIONS[i + 1]}" for i in range(len(xs) - 1) if xs[i + 1] < xs[i]]
        verdict = HOLDS if not bad else FAILS
        detail = " → ".join(f"{x:.1f}" for x in xs)
        if bad:
            detail += f" (decreases at {', '.join(bad)})"
        return Claim(key, statement, verdict, nums, detail)

    return claim


CLAIMS: tuple[Callable[[Cells], Claim], ...] = (
    _same_time,
    _dwa_slower,
    _cfc_le_astar("static"),
    _cfc_le_astar("dynamic"),
    _dwa_most_energy("no"),
    _dwa_most_energy("static"),
    _dwa_most_energy("dynamic"),
    _grows("mission_time_s", "mission time"),
    _grows(ENERGY, "energy (∫|a|dt)"),
)


def check_claims(cells: Cells) -> list[Claim]:
    """Every claim of :data:`CLAIMS`, in order."""
    return [c(cells) for c in CLAIMS]
