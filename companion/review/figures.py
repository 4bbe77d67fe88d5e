"""The review's figures, each drawn for one run or overlaid for several (``--compare``).

Every figure function takes the runs and returns a matplotlib figure, or raises :class:`Skipped`
with the reason (a missing message type, no mission, no planner log): the report then drops that
one figure and says why. Time axes are seconds since take-off, so runs overlay as in the paper's
Figs. 7 and 10-14. matplotlib is imported (with the Agg backend) only inside :func:`render`.
"""

from __future__ import annotations

import io
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.review.jammer_tracking import NEES_95, estimate_series, replay_bearings
from companion.review.metrics import (
    JUMP_MAX_M,
    TRACKING_LIMITS_M,
    EnergySeries,
    flight_window,
    handover_times_s,
    setpoint_jumps,
    tracking_error,
)
from companion.review.record import FlightRecord

__all__ = ["COMPARE_FIGURES", "FIGURES", "FigureSpec", "Rendered", "Run", "Skipped", "render"]

FloatArray = NDArray[np.float64]
_DPI = 100
_MAX_CORRIDOR_SNAPSHOTS = 4
_MAX_ESTIMATES_SHOWN = 150


class Skipped(Exception):
    """A figure cannot be drawn from this record; ``str(exc)`` says why."""


@dataclass(frozen=True)
class Run:
    """One reviewed flight: the record, its summary, its energy series and its legend label."""

    record: FlightRecord
    summary: dict[str, Any]
    energy: EnergySeries | None
    label: str
    t0_s: float  # take-off (or first sample): the zero of time axes

    @property
    def mission(self) -> Any:
        return self.record.mission


@dataclass(frozen=True)
class FigureSpec:
    key: str
    title: str
    draw: Callable[[Any, Sequence[Run]], Any]


@dataclass(frozen=True)
class Rendered:
    key: str
    title: str
    png: bytes


def _colors(n: int) -> list[Any]:
    import matplotlib

    cmap = matplotlib.colormaps["tab10"]
    return [cmap(i % 10) for i in range(n)]


def _label(run: Run, runs: Sequence[Run], what: str = "") -> str:
    if len(runs) == 1:
        return what or run.label
    return f"{run.label}: {what}" if what else run.label


def _top_view(plt: Any, runs: Sequence[Run]) -> Any:
    from matplotlib.patches import Circle, Polygon

    tracked = [r for r in runs if r.record.track is not None]
    if not tracked:
        raise Skipped("no position messages (GLOBAL_POSITION_INT / LOCAL_POSITION_NED) in the log")
    fig, ax = plt.subplots(figsize=(10, 8))
    mission = next((r.mission for r in runs if r.mission is not None), None)
    if mission is not None:
        sd = mission.vehicle.safe_distance_m
        for i, ob in enumerate(mission.obstacles):
            overfly = ob.height_m + sd <= mission.vehicle.h_max_m
            ax.add_patch(Circle((ob.center[1], ob.center[0]), ob.radius_m, color="0.45" if overfly else "0.2",
                                alpha=0.6, label="obstacle" if i == 0 else None))
            ax.add_patch(Circle((ob.center[1], ob.center[0]), ob.radius_m + sd, fill=False, ls=":", color="0.3",
                                label="safe distance" if i == 0 else None))
            ax.annotate(f"{ob.id}\n{ob.height_m:.0f} m", (ob.center[1], ob.center[0]), ha="center", va="center",
                        fontsize=7, color="white")
        for i, s in enumerate(mission.sensors):
            ax.plot(s.position[1], s.position[0], "^", color="tab:green", ms=11, mec="k",
                    label="sensor node" if i == 0 else None)
            ax.annotate(s.id, (s.position[1], s.position[0]), textcoords="offset points", xytext=(6, 6))
        ax.plot(mission.start[1], mission.start[0], "o", color="k", ms=8, label="start")
        ax.plot(mission.goal[1], mission.goal[0], "*", color="k", ms=14, label="goal")
    colors = _colors(len(runs))
    single = len(runs) == 1
    for run, col in zip(runs, colors, strict=True):
        tr = run.record.track
        if tr is None:
            continue
        ax.plot(tr.p[:, 1], tr.p[:, 0], "-", color="tab:blue" if single else col, lw=2.0,
                label=_label(run, runs, "flown path"))
    if single:
        _planned_and_corridors(ax, runs[0], Polygon)
        _jammers(ax, runs[0])
    ax.set_xlabel("east y [m]")
    ax.set_ylabel("north x [m]")
    ax.set_aspect("equal", adjustable="datalim")
    frame = tracked[0].record.track.frame if tracked[0].record.track is not None else ""
    names = {r.mission.name for r in runs if r.mission is not None}
    scene = f" (obstacles and sensors of {mission.name})" if len(names) > 1 and mission is not None else ""
    ax.set_title("Top view" + ("" if frame == "mission" else f" ({frame})") + scene)
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, borderaxespad=0)
    fig.tight_layout()
    return fig


def _planned_and_corridors(ax: Any, run: Run, polygon: Any) -> None:
    # Failed replans log the start state as a one-point path; show the plans the vehicle flew.
    plans = [r for r in run.record.planner if isinstance(r.get("path"), list) and len(r["path"]) >= 2
             and r.get("feasible") is not False]
    if plans:
        first, last = plans[0], plans[-1]
        for rec, style, what in ((first, "--", "first plan"), (last, ":", "last plan")):
            path = _array(rec["path"], 4)
            if path is not None:
                ax.plot(path[:, 2], path[:, 1], style, color="tab:purple", lw=1.5,
                        label=f"{what} (t={float(rec['t_s']):.0f} s)")
            if first is last:
                break
    with_corr = [r for r in run.record.planner if any(_polygon(c) is not None for c in r.get("corridors") or [])]
    if with_corr:
        picks = sorted({int(np.rint(i)) for i in np.linspace(0, len(with_corr) - 1,
                                                            min(_MAX_CORRIDOR_SNAPSHOTS, len(with_corr)))})
        greens = ["#1b7837", "#5aae61", "#a6dba0", "#00441b"]
        for n, i in enumerate(picks):
            rec = with_corr[i]
            first_poly = True
            for corr in rec["corridors"]:
                xy = _polygon(corr)
                if xy is None:
                    continue  # an unservable sensor has no corridor at this replan
                ax.add_patch(polygon(xy[:, ::-1], closed=True, fill=False, lw=1.4, ec=greens[n % len(greens)],
                                     label=f"corridor t={float(rec['t_s']):.0f} s" if first_poly else None))
                first_poly = False


def _polygon(corr: Any) -> FloatArray | None:
    """Vertices (V, 2) of a logged corridor (``{"polygon": [[x, y], ...]}`` or a bare list), None if none."""
    xy = _array(corr.get("polygon") if isinstance(corr, dict) else corr, 2)
    return xy if xy is not None and len(xy) >= 3 else None


def _array(value: Any, width: int) -> FloatArray | None:
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        return None
    if a.ndim != 2 or a.shape[1] < width or not np.all(np.isfinite(a[:, :width])):
        return None
    return a


def _jammers(ax: Any, run: Run) -> None:
    """True tracks over the flight (mission sim) and the planner's estimates; the truth is marked
    (x) at the time of the last estimate, so the gap drawn is the ``jammer_error_m`` reported."""
    mission = run.mission
    colors = ["tab:red", "tab:orange", "tab:pink", "tab:brown", "tab:olive"]
    ids = [j.id for j in mission.jammers] if mission is not None else []
    est: dict[str, list[tuple[float, float, float]]] = {}
    last_cov: dict[str, FloatArray] = {}
    for rec in run.record.planner:
        for e in rec.get("jammers") or []:
            if not isinstance(e, dict):
                continue
            pos = e.get("position")
            ident = e.get("id")
            key = ids[ident] if isinstance(ident, int) and 0 <= ident < len(ids) else str(ident)
            if isinstance(pos, list | tuple) and len(pos) >= 2:
                est.setdefault(key, []).append((float(rec["t_s"]), float(pos[0]), float(pos[1])))
                cov = _array(e.get("cov"), 2)
                if cov is not None and cov.shape == (2, 2):
                    last_cov[key] = cov
    if mission is not None and mission.sim is not None and mission.jammers:
        from companion.motion import jammers_xy

        tr = run.record.track
        t_a = float(tr.t_s[0]) if tr is not None else 0.0
        t_b = float(tr.t_s[-1]) if tr is not None else 60.0
        ts = np.linspace(t_a, t_b, max(int(t_b - t_a) * 2, 2))
        xy = np.array([jammers_xy(mission, float(t)) for t in ts])  # (T, J, 2)
        for j, jid in enumerate(ids):
            col = colors[j % len(colors)]
            ax.plot(xy[:, j, 1], xy[:, j, 0], "-", color=col, lw=1.2, alpha=0.9, zorder=4, label=f"{jid} true track")
            t_mark = est[jid][-1][0] if jid in est else t_b
            truth = jammers_xy(mission, t_mark)[j]
            ax.plot(truth[1], truth[0], "x", color=col, ms=10, mew=2.5, zorder=5,
                    label=f"{jid} true at t={t_mark:.0f} s")
    for n, (key, pts) in enumerate(est.items()):
        j = ids.index(key) if key in ids else n
        col = colors[j % len(colors)]
        arr = np.array(pts)
        shown = arr[:: max(1, len(arr) // _MAX_ESTIMATES_SHOWN)]  # an hour of 1 Hz replans would hide the truth
        ax.plot(shown[:, 2], shown[:, 1], ".", color=col, ms=4, alpha=0.5, label=f"{key} estimates")
        ax.plot(arr[-1, 2], arr[-1, 1], "P", color=col, ms=10, mec="k", label=f"{key} last estimate")
        if key in last_cov:
            ex, ey = _ellipse(arr[-1, 1:3], last_cov[key], 2.0)
            ax.plot(ey, ex, "--", color=col, lw=1.0, label=f"{key} last estimate, 2σ")


def _ellipse(centre_xy: FloatArray, cov: FloatArray, n_sigma: float) -> tuple[FloatArray, FloatArray]:
    """x and y (mission frame) of the ``n_sigma`` ellipse of a 2×2 position covariance."""
    vals, vecs = np.linalg.eigh(0.5 * (cov + cov.T))
    a = np.linspace(0.0, 2.0 * np.pi, 73)
    circle = np.stack([np.cos(a), np.sin(a)])
    pts = vecs @ (np.sqrt(np.maximum(vals, 0.0))[:, None] * circle) * n_sigma
    return centre_xy[0] + pts[0], centre_xy[1] + pts[1]


def _jammer_tracking(plt: Any, runs: Sequence[Run]) -> Any:
    """The estimates the planner used against the truth: error with the 2σ the tracker claimed, NEES with
    its 95 % interval, and every bearing's error against the truth with those the tracker rejected."""
    run = runs[0]
    mission = run.mission
    if mission is None or mission.sim is None or not mission.jammers:
        raise Skipped("jammer tracking needs the mission's sim block (the true jammers)")
    series = estimate_series(run.record, mission)
    if not series:
        raise Skipped("no jammer estimates with a covariance in the planner log")
    replay = replay_bearings(run.record, mission)
    fig, axes = plt.subplots(3 if replay is not None else 2, 1, figsize=(10, 9), sharex=True)
    colors = ["tab:red", "tab:orange", "tab:pink", "tab:brown", "tab:olive"]
    t0 = run.t0_s
    for n, es in enumerate(series):
        col = colors[n % len(colors)]
        axes[0].plot(es.t_s - t0, es.error_m, "-", color=col, lw=1.2, label=f"{es.jammer_id} error")
        axes[0].plot(es.t_s - t0, 2.0 * es.sigma_m, ":", color=col, lw=1.0, label=f"{es.jammer_id} 2σ claimed")
        axes[1].semilogy(es.t_s - t0, np.maximum(es.nees, 1e-4), ".", ms=3, color=col,
                         label=f"{es.jammer_id}: {100 * es.nees_inside_fraction:.0f} % inside")  # fmt: skip
    for bound in NEES_95:
        axes[1].axhline(bound, color="k", ls="--", lw=0.8)
    axes[0].set_ylabel("estimate − truth [m]")
    axes[0].set_title("Jammer estimates as the planner used them (predicted to each plan's start)")
    axes[1].set_ylabel("NEES (2 dof)")
    axes[1].set_title("Normalised estimation error squared; dashed: its 95 % interval")
    if replay is not None:
        ok = ~replay.gated
        axes[2].plot(replay.t_s[ok] - t0, replay.error_deg[ok], ".", ms=2, color="tab:blue", label="fused")
        axes[2].plot(replay.t_s[replay.gated] - t0, replay.error_deg[replay.gated], "x", ms=4, color="tab:red",
                     label=f"rejected as outliers ({int(replay.gated.sum())})")  # fmt: skip
        axes[2].set_ylabel("bearing − true bearing [deg]")
        axes[2].set_title("Every JAMMER_BEARING against the truth (the tracker replayed over the tlog)")
    axes[-1].set_xlabel("time since take-off [s]")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="upper right")
    fig.tight_layout()
    return fig


def _data_remaining(plt: Any, runs: Sequence[Run]) -> Any:
    if not any(r.record.sensors for r in runs):
        raise Skipped("no SENSOR_LINK in the log: data plots skipped")
    fig, ax = plt.subplots(figsize=(9, 5))
    colors = _colors(sum(len(r.record.sensors) for r in runs))
    k = 0
    for run in runs:
        for s in run.record.sensors:
            remaining = np.maximum(s.bits_required - s.bits_received, 0.0) / 1e3
            ax.plot(s.t_s - run.t0_s, remaining, color=colors[k], lw=1.8, label=_label(run, runs, s.sensor_id))
            k += 1
    ax.set_xlabel("time since take-off [s]")
    ax.set_ylabel("data remaining [kbit]")
    ax.set_title("Data remaining per sensor node")
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def _rate(plt: Any, runs: Sequence[Run]) -> Any:
    if not any(r.record.sensors for r in runs):
        raise Skipped("no SENSOR_LINK in the log: rate plot skipped")
    fig, ax = plt.subplots(figsize=(9, 5))
    colors = _colors(sum(len(r.record.sensors) for r in runs))
    k = 0
    thresholds = set()
    for run in runs:
        if run.mission is not None:
            thresholds.add(float(run.mission.radio.min_rate_bps))
        for s in run.record.sensors:
            ax.plot(s.t_s - run.t0_s, s.rate_bps / 1e3, color=colors[k], lw=1.4, label=_label(run, runs, s.sensor_id))
            k += 1
    for i, r_th in enumerate(sorted(thresholds)):
        ax.axhline(r_th / 1e3, ls="--", color="skyblue", lw=2, label="r_th (minimum rate)" if i == 0 else None)
        ax.annotate(f"r_th = {r_th / 1e3:g} kbit/s", (0.01, r_th / 1e3), xycoords=("axes fraction", "data"),
                    textcoords="offset points", xytext=(0, 3), color="tab:cyan", fontsize=8)
    ax.set_xlabel("time since take-off [s]")
    ax.set_ylabel("instantaneous rate [kbit/s]")
    ax.set_title("Instantaneous communication rate" + ("" if thresholds else " (no mission: r_th unknown)"))
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def _speed_height(plt: Any, runs: Sequence[Run]) -> Any:
    tracked = [r for r in runs if r.record.track is not None]
    if not tracked:
        raise Skipped("no position messages in the log: speed and height plots skipped")
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(9, 7), sharex=True)
    colors = _colors(len(runs))
    vmax: set[float] = set()
    for run, col in zip(runs, colors, strict=True):
        tr = run.record.track
        if tr is None:
            continue
        t = tr.t_s - run.t0_s
        ax1.plot(t, np.linalg.norm(tr.v, axis=1), color=col, lw=1.4, label=_label(run, runs, "speed"))
        ax2.plot(t, tr.p[:, 2], color=col, lw=1.4, label=_label(run, runs, "height"))
        if run.mission is not None:
            vmax.add(float(run.mission.vehicle.v_max_mps))
    for i, v in enumerate(sorted(vmax)):
        ax1.axhline(v, ls="--", color="0.4", lw=1, label="v_max" if i == 0 else None)
    ax1.set_ylabel("speed [m/s]")
    ax1.set_title("Flight speed")
    ax2.set_ylabel("height above home [m]")
    ax2.set_xlabel("time since take-off [s]")
    ax2.set_title("Flight height")
    for ax in (ax1, ax2):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def _energy(plt: Any, runs: Sequence[Run]) -> Any:
    with_e = [r for r in runs if r.energy is not None]
    if not with_e:
        raise Skipped("no position messages in the log (or no flight): energy plots skipped")
    fig, axes = plt.subplots(1, 3, figsize=(14, 4.5))
    colors = _colors(len(runs))
    for run, col in zip(runs, colors, strict=True):
        e = run.energy
        if e is None:
            continue
        t = e.t_s - run.t0_s
        axes[0].plot(t, e.paper_effort, color=col, lw=1.6, label=run.label)
        axes[1].plot(t, e.accel_integral, color=col, lw=1.6, label=run.label)
        axes[2].plot(t, e.propulsion_j / 1e3, color=col, lw=1.6, label=run.label)
    titles = ["Paper effort ∫(w1|v|²+w2|a|²+w3|j|²)dt", "Acceleration integral ∫|a|dt", "Propulsion energy"]
    ylabels = ["effort [m²/s, weighted]", "∫|a| dt [m/s]", "energy [kJ]"]
    for ax, title, yl in zip(axes, titles, ylabels, strict=True):
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("time since take-off [s]")
        ax.set_ylabel(yl)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def _timing(plt: Any, runs: Sequence[Run]) -> Any:
    solve = [(r, [float(x["solve_ms"]) for x in r.record.planner if isinstance(x.get("solve_ms"), int | float)])
             for r in runs]
    sp = [(r, np.diff(r.record.setpoint_tlog_s) * 1e3) for r in runs if len(r.record.setpoint_tlog_s) > 1]
    has_solve = any(v for _, v in solve)
    if not has_solve and not sp:
        raise Skipped("no planner log and no SET_POSITION_TARGET_LOCAL_NED: timing histograms skipped")
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(12, 4.5))
    colors = _colors(len(runs))
    col_of = {id(r): c for r, c in zip(runs, colors, strict=True)}
    if has_solve:
        for r, v in solve:
            if v:
                ax1.hist(v, bins=30, alpha=0.6, color=col_of[id(r)], label=_label(r, runs, f"{len(v)} replans"))
        ax1.legend(fontsize=8)
    else:
        ax1.text(0.5, 0.5, "no planner log", ha="center", va="center", transform=ax1.transAxes)
    ax1.set_xlabel("replan solve time [ms]")
    ax1.set_ylabel("replans")
    ax1.set_title("Replan solve time")
    if sp:
        for r, d in sp:
            # At least twice the median wide, so a steady 20 ms stream shows as one bar, not an offset axis.
            hi = max(float(np.percentile(d, 99.9)), 2.0 * float(np.median(d)), 1.0)
            ax2.hist(np.clip(d, 0, hi), bins=60, range=(0.0, hi), alpha=0.6, color=col_of[id(r)],
                     label=_label(r, runs, f"{len(d) + 1} setpoints"))
        ax2.set_yscale("log")
        ax2.legend(fontsize=8)
    else:
        ax2.text(0.5, 0.5, "no SET_POSITION_TARGET_LOCAL_NED", ha="center", va="center", transform=ax2.transAxes)
    ax2.set_xlabel("setpoint interval [ms, tlog clock] (clipped at p99.9)")
    ax2.set_ylabel("intervals")
    ax2.set_title("Setpoint interval")
    for ax in (ax1, ax2):
        ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def _tracking(plt: Any, runs: Sequence[Run]) -> Any:
    """Tracking error and setpoint jumps over time, with the handovers to new plans marked."""
    series = []
    reasons: list[str] = []
    for run in runs:
        rec = run.record
        err = tracking_error(rec.setpoints, rec.local_positions, flight_window(rec))
        if err is None or not len(err.t_s):
            missing = [name for name, have in (("SET_POSITION_TARGET_LOCAL_NED", rec.setpoints is not None),
                                               ("LOCAL_POSITION_NED", rec.local_positions is not None)) if not have]
            reasons.append("no " + " / ".join(missing) + " in the log" if missing else
                           "no setpoint in force while airborne")
            continue
        series.append((run, err, setpoint_jumps(rec.setpoints), handover_times_s(rec)))
    if not series:
        raise Skipped(f"tracking error needs setpoints and positions: {reasons[0]}")
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(10, 7), sharex=True)
    colors = _colors(len(runs))
    col_of = {id(r): c for r, c in zip(runs, colors, strict=True)}
    single = len(runs) == 1
    for run, err, jumps, handovers in series:
        col = "tab:blue" if single else col_of[id(run)]
        ax1.plot(err.t_s - run.t0_s, err.error_m, color=col, lw=1.2, label=_label(run, runs, "tracking error"))
        if jumps is not None:
            ax2.semilogy(jumps.t_s - run.t0_s, np.maximum(jumps.jump_m, 1e-4), ".", ms=2, color=col,
                         label=_label(run, runs, "setpoint jump"))
        for i, t in enumerate(handovers):
            for ax in (ax1, ax2):
                ax.axvline(t - run.t0_s, color="0.6" if single else col, lw=0.6, ls=":",
                           label=_label(run, runs, "handover (adopted replan)") if i == 0 and ax is ax1 else None)
    ax1.axhline(TRACKING_LIMITS_M["p99"], color="tab:orange", ls="--", lw=1, label="p99 limit")
    ax1.axhline(TRACKING_LIMITS_M["max"], color="tab:red", ls="--", lw=1, label="max limit")
    ax2.axhline(JUMP_MAX_M, color="tab:red", ls="--", lw=1, label="jump limit")
    ax1.set_ylabel("|commanded − reported| [m]")
    ax1.set_title("Tracking error (setpoint interpolated at each LOCAL_POSITION_NED)")
    ax2.set_ylabel("|p_i − p_i−1 − ½(v_i−1+v_i)Δt| [m]")
    ax2.set_xlabel("time since take-off [s]")
    ax2.set_title("Setpoint continuity")
    for ax in (ax1, ax2):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="upper right")
    fig.tight_layout()
    return fig


def _view3d(plt: Any, runs: Sequence[Run]) -> Any:
    tracked = [r for r in runs if r.record.track is not None]
    if not tracked:
        raise Skipped("no position messages in the log: 3-D view skipped")
    fig = plt.figure(figsize=(10, 8))
    ax = fig.add_subplot(projection="3d")
    mission = next((r.mission for r in runs if r.mission is not None), None)
    h_top = max(float(np.max(r.record.track.p[:, 2])) for r in tracked if r.record.track is not None)
    if mission is not None:
        ang = np.linspace(0, 2 * np.pi, 30)
        for i, ob in enumerate(mission.obstacles):
            hz = np.array([0.0, min(ob.height_m, max(h_top * 1.5, 50.0))])  # tall towers cut at the view's top
            a, z = np.meshgrid(ang, hz)
            ax.plot_surface(ob.center[1] + ob.radius_m * np.sin(a), ob.center[0] + ob.radius_m * np.cos(a), z,
                            color="0.5", alpha=0.35, linewidth=0, label="obstacle" if i == 0 else None)
        for i, s in enumerate(mission.sensors):
            ax.scatter([s.position[1]], [s.position[0]], [0.0], marker="^", s=80, color="tab:green",
                       label="sensor node" if i == 0 else None)
    colors = _colors(len(runs))
    for run, col in zip(runs, colors, strict=True):
        tr = run.record.track
        if tr is None:
            continue
        c = "tab:blue" if len(runs) == 1 else col
        ax.plot(tr.p[:, 1], tr.p[:, 0], tr.p[:, 2], color=c, lw=2, label=_label(run, runs, "flown path"))
        # The ground shadow gives the eye the depth a 3-D projection hides.
        ax.plot(tr.p[:, 1], tr.p[:, 0], np.zeros(len(tr.p)), color=c, lw=0.8, ls="--", alpha=0.5,
                label=_label(run, runs, "ground track"))
    lims = [ax.get_xlim3d(), ax.get_ylim3d(), ax.get_zlim3d()]
    spans = [hi - lo for lo, hi in lims]
    # Heights are ~10x smaller than distances: exaggerate h so the climb is visible, say so on the axis.
    ax.set_box_aspect((spans[0], spans[1], max(spans[2], 0.3 * max(spans[0], spans[1]))))
    ax.set_xlabel("east y [m]")
    ax.set_ylabel("north x [m]")
    ax.set_zlabel("height h [m] (exaggerated)")
    ax.set_title("3-D view of the flight")
    ax.legend(fontsize=8, loc="upper left")
    fig.tight_layout()
    return fig


def _energy_bars(plt: Any, runs: Sequence[Run]) -> Any:
    """Final energies normalised by the largest run, as the paper's Figs. 8 and 11 present them."""
    keys = (("paper_effort", "paper effort"), ("accel_integral", "∫|a|dt"), ("propulsion_j", "propulsion"))
    vals = np.array([[float((r.summary.get("energy") or {}).get(k) or np.nan) for k, _ in keys] for r in runs])
    if not np.any(np.isfinite(vals)):
        raise Skipped("no run has energy figures (no position messages)")
    top = np.nanmax(vals, axis=0)
    norm = np.where(top > 0, vals / np.where(top > 0, top, 1.0), 0.0)
    fig, ax = plt.subplots(figsize=(max(7, 2.2 * len(runs) + 3), 4.5))
    width = 0.8 / len(runs)
    x = np.arange(len(keys))
    for i, (run, col) in enumerate(zip(runs, _colors(len(runs)), strict=True)):
        ax.bar(x + (i - (len(runs) - 1) / 2) * width, norm[i], width, color=col, label=run.label)
    ax.set_xticks(x, [label for _, label in keys])
    ax.set_ylabel("normalised to the largest run")
    ax.set_ylim(0, 1.15)
    ax.set_title("Energy per run (normalised)")
    ax.grid(alpha=0.3, axis="y")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


FIGURES: tuple[FigureSpec, ...] = (
    FigureSpec("top_view", "Top view: flown and planned paths, obstacles, corridors, jammers", _top_view),
    FigureSpec("data_remaining", "Data remaining per sensor node (cf. paper Figs. 7, 10)", _data_remaining),
    FigureSpec("rate", "Instantaneous rate with the minimum rate r_th (cf. Fig. 12)", _rate),
    FigureSpec("speed_height", "Speed and height (cf. Figs. 13, 14)", _speed_height),
    FigureSpec("energy", "Cumulative energy measures (cf. Figs. 8, 11)", _energy),
    FigureSpec("timing", "Replan solve time and setpoint interval", _timing),
    FigureSpec("tracking", "Tracking error and setpoint continuity, handovers marked", _tracking),
    FigureSpec("jammer_tracking", "Jammer tracking: error against the truth, NEES, rejected bearings",
               _jammer_tracking),
    FigureSpec("view3d", "3-D view of the flight", _view3d),
)
# Only for --compare: one bar per run makes no sense alone.
COMPARE_FIGURES: tuple[FigureSpec, ...] = (
    FigureSpec("energy_bars", "Normalised energy per run (cf. Figs. 8, 11)", _energy_bars),
)


def render(runs: Sequence[Run], specs: Sequence[FigureSpec] = FIGURES) -> tuple[list[Rendered], list[str]]:
    """Draw every figure that the runs allow; returns the PNGs and one note per skipped figure."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out: list[Rendered] = []
    notes: list[str] = []
    for spec in specs:
        try:
            fig = spec.draw(plt, runs)
        except Skipped as exc:
            notes.append(f"{spec.key}: {exc}")
            continue
        try:
            buf = io.BytesIO()
            fig.savefig(buf, format="png", dpi=_DPI)
        finally:
            plt.close(fig)
        out.append(Rendered(spec.key, spec.title, buf.getvalue()))
    return out, notes
