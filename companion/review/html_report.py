"""The review's HTML report: one self-contained file (figures embedded as base64 PNGs).

A metrics table with pass/fail against the mission (bits collected >= required per sensor,
obstacle clearance >= 0, mission completed) and against the record's limits (setpoint
continuity, tracking error, replan latency: docs/flight-record.md; n/a when the log cannot
show them), the other numbers of ``summary.json``, the figures, and the notes and warnings that
say what could not be shown and why.
"""

from __future__ import annotations

import base64
import html
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from companion.review.figures import Rendered, Run
from companion.review.metrics import JUMP_MAX_M, LATENCY_LIMITS_MS, TRACKING_LIMITS_M

__all__ = ["Check", "checks", "info_rows", "report_html"]

PASS, FAIL, UNKNOWN = "PASS", "FAIL", "n/a"


@dataclass(frozen=True, slots=True)
class Check:
    name: str
    value: str
    status: str  # PASS, FAIL or n/a


def _fmt(x: Any, unit: str = "", digits: int = 1) -> str:
    if x is None:
        return "—"
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, int | float):
        return f"{x:.{digits}f}{(' ' + unit) if unit else ''}"
    return str(x)


def checks(summary: dict[str, Any]) -> list[Check]:
    """Pass/fail of a flight against its mission."""
    out: list[Check] = []
    done = summary.get("completed")
    out.append(Check("mission completed (landed at the goal)", _fmt(done), PASS if done else FAIL))
    for s in summary.get("sensors") or []:
        got, req = s.get("bits_collected"), s.get("bits_required")
        name = f"data from {s.get('id')}"
        value = f"{_fmt(None if got is None else got / 1e3)} / {_fmt(None if req is None else req / 1e3)} kbit"
        if s.get("servable") is False:
            out.append(Check(name, f"{value} (unservable: {s.get('reason') or 'no reason given'})", UNKNOWN))
        elif got is None or req is None:
            out.append(Check(name, value, UNKNOWN))
        else:
            out.append(Check(name, value, PASS if got >= req else FAIL))
    c = summary.get("min_clearance_m")
    out.append(Check("obstacle clearance (eq. 44 margin)", _fmt(c, "m", 2),
                     UNKNOWN if c is None else (PASS if c >= 0 else FAIL)))
    jump = summary.get("setpoint_jump_max_m")
    out.append(Check(f"setpoint continuity (largest jump, ≤ {JUMP_MAX_M:g} m)",
                     "no setpoints" if jump is None else _fmt(jump, "m", 2),
                     UNKNOWN if jump is None else (PASS if jump <= JUMP_MAX_M else FAIL)))
    out.append(_limits_check("tracking error", summary.get("tracking_error_m"), TRACKING_LIMITS_M, "m",
                             "no setpoints or LOCAL_POSITION_NED while airborne"))
    no_replan = "no replan after the first plan" if summary.get("replans") else "no planner log"
    # Latency: request to adoption decision (solve, transfer, handover); solve time: the worker's alone.
    out.append(_limits_check("replan latency after the first plan", summary.get("replan_latency_ms"),
                             LATENCY_LIMITS_MS, "ms", no_replan))
    out.append(_limits_check("replan solve time after the first plan", summary.get("replan_solve_ms"),
                             LATENCY_LIMITS_MS, "ms", no_replan))
    return out


def _limits_check(name: str, stats: Any, limits: dict[str, float], unit: str, missing: str) -> Check:
    """PASS when every statistic named in ``limits`` is within its limit; n/a without the statistics."""
    label = f"{name} ({', '.join(f'{k} ≤ {v:g}' for k, v in limits.items())} {unit})"
    if not isinstance(stats, dict) or not all(isinstance(stats.get(k), int | float) for k in limits):
        return Check(label, missing, UNKNOWN)
    value = ", ".join(f"{k} {stats[k]:.2f}" for k in limits) + f" {unit}"
    return Check(label, value, PASS if all(stats[k] <= v for k, v in limits.items()) else FAIL)


def info_rows(summary: dict[str, Any]) -> list[tuple[str, str]]:
    """Informational rows of the metrics table."""
    e = summary.get("energy") or {}
    rows = [
        ("mission time (take-off to goal)", _fmt(summary.get("mission_time_s"), "s")),
        ("flight time (take-off to touch-down)", _fmt(summary.get("flight_time_s"), "s")),
        ("distance flown", _fmt(summary.get("distance_m"), "m")),
        ("paper effort ∫(w1|v|²+w2|a|²+w3|j|²)dt", _fmt(e.get("paper_effort"), "", 0)),
        ("acceleration integral ∫|a|dt", _fmt(e.get("accel_integral"), "m/s")),
        ("propulsion energy", _fmt(None if e.get("propulsion_j") is None else e["propulsion_j"] / 1e3, "kJ", 2)),
        ("replans", _fmt(summary.get("replans"), "", 0)),
    ]
    for key, label, pcts in (("solve_ms", "replan solve time", ("p50", "p95", "max")),
                             ("setpoint_interval_ms", "setpoint interval", ("p50", "p99", "max"))):
        st = summary.get(key)
        rows.append((label, "—" if not st else ", ".join(f"{p} {st.get(p, float('nan')):.1f} ms" for p in pcts)))
    if summary.get("outcome") is not None:  # the companion's own account, merged from its summary
        rows.insert(0, ("outcome (companion)", str(summary["outcome"])))
    je = summary.get("jammer_error_m")
    rows.append(("final jammer error (horizontal)",
                 "—" if not je else ", ".join(f"{k} {v:.1f} m" for k, v in je.items())))
    return rows


_CSS = """
body{font-family:system-ui,sans-serif;margin:2em;max-width:1200px;color:#222}
table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #bbb;padding:4px 10px;text-align:left}
th{background:#eee}.PASS{background:#c8f0c8;font-weight:bold}.FAIL{background:#f7c0c0;font-weight:bold}
.na{background:#eee}.warn{background:#fff3cd;border:1px solid #e0c060;padding:6px 10px;margin:4px 0}
.note{background:#e8f0fb;border:1px solid #9ab;padding:6px 10px;margin:4px 0}
figure{margin:1.5em 0}figcaption{font-weight:bold;margin-bottom:.3em}img{max-width:100%}
"""


def _esc(x: Any) -> str:
    return html.escape(str(x))


def _status_cell(status: str) -> str:
    cls = "na" if status == UNKNOWN else status
    return f'<td class="{cls}">{_esc(status)}</td>'


def _figures_html(figures: Sequence[Rendered]) -> list[str]:
    parts = []
    for f in figures:
        data = base64.b64encode(f.png).decode("ascii")
        parts.append(f'<figure id="{_esc(f.key)}"><figcaption>{_esc(f.title)}</figcaption>'
                     f'<img alt="{_esc(f.title)}" src="data:image/png;base64,{data}"></figure>')
    return parts


def _messages(parts: list[str], title: str, items: Sequence[str], cls: str) -> None:
    if items:
        parts.append(f"<h2>{_esc(title)}</h2>")
        parts += [f'<div class="{cls}">{_esc(x)}</div>' for x in items]


def report_html(runs: Sequence[Run], figures: Sequence[Rendered], notes: Sequence[str]) -> str:
    """The report of one run, or the comparison of several."""
    single = len(runs) == 1
    title = f"Flight review: {runs[0].label}" if single else f"Flight comparison: {len(runs)} runs"
    parts = [f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{_esc(title)}</title>"
             f"<style>{_CSS}</style></head><body><h1>{_esc(title)}</h1>"]
    parts.append("<table><tr><th>run</th><th>source</th><th>position frame</th><th>MAVLink frames</th>"
                 "<th>CRC errors</th><th>replans logged</th><th>bearings</th></tr>")
    for r in runs:
        rec = r.record
        frame = rec.track.frame if rec.track is not None else "—"
        parts.append(f"<tr><td>{_esc(r.label)}</td><td>{_esc(rec.source)}</td><td>{_esc(frame)}</td>"
                     f"<td>{rec.tlog.frames}</td><td>{rec.tlog.crc_errors}</td><td>{len(rec.planner)}</td>"
                     f"<td>{rec.bearings}</td></tr>")
    parts.append("</table><h2>Metrics</h2>")
    if single:
        parts.append("<table><tr><th>check</th><th>value</th><th>result</th></tr>")
        for c in checks(runs[0].summary):
            parts.append(f"<tr><td>{_esc(c.name)}</td><td>{_esc(c.value)}</td>{_status_cell(c.status)}</tr>")
        for name, value in info_rows(runs[0].summary):
            parts.append(f"<tr><td>{_esc(name)}</td><td>{_esc(value)}</td><td></td></tr>")
        parts.append("</table>")
    else:
        parts.append("<table><tr><th>metric</th>" + "".join(f"<th>{_esc(r.label)}</th>" for r in runs) + "</tr>")
        per_run = [checks(r.summary) for r in runs]
        names = list(dict.fromkeys(c.name for cs in per_run for c in cs))
        for name in names:
            cells = []
            for cs in per_run:
                found = next((x for x in cs if x.name == name), None)
                cells.append("<td class='na'>—</td>" if found is None else
                             f'<td class="{"na" if found.status == UNKNOWN else found.status}">{_esc(found.value)} '
                             f"({_esc(found.status)})</td>")
            parts.append(f"<tr><td>{_esc(name)}</td>{''.join(cells)}</tr>")
        info = [dict(info_rows(r.summary)) for r in runs]
        for name in info[0]:
            parts.append(f"<tr><td>{_esc(name)}</td>" + "".join(f"<td>{_esc(i.get(name, '—'))}</td>" for i in info)
                         + "</tr>")
        parts.append("</table>")
    warnings = [f"{r.label}: {w}" if not single else w for r in runs for w in r.record.warnings]
    rec_notes = [f"{r.label}: {n}" if not single else n for r in runs for n in r.record.notes]
    _messages(parts, "Warnings", warnings, "warn")
    _messages(parts, "Notes", [*notes, *rec_notes], "note")
    parts.append("<h2>Figures</h2>")
    parts += _figures_html(figures)
    cmds = [(r.label, c) for r in runs for c in r.record.commands]
    if cmds:
        parts.append("<h2>Commands</h2><table><tr><th>run</th><th>vehicle time [s]</th><th>message</th>"
                     "<th>command</th></tr>")
        for label, (t, kind, text) in cmds[:200]:
            parts.append(f"<tr><td>{_esc(label)}</td><td>{t:.1f}</td><td>{kind}</td><td>{_esc(text)}</td></tr>")
        parts.append("</table>")
    texts = [(r.label, t) for r in runs for t in r.record.statustext]
    if texts:
        parts.append("<h2>Status texts</h2><table><tr><th>run</th><th>vehicle time [s]</th><th>severity</th>"
                     "<th>text</th></tr>")
        for label, (t, sev, text) in texts[:200]:
            parts.append(f"<tr><td>{_esc(label)}</td><td>{t:.1f}</td><td>{sev}</td><td>{_esc(text)}</td></tr>")
        parts.append("</table>")
    parts.append("</body></html>\n")
    return "\n".join(parts)
