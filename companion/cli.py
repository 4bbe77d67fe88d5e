"""The ``companion`` command line (docs/cli.md): subcommands, config, errors -> exit codes.

Each subcommand loads its inputs once and passes them down; errors from the
package's error tree become one readable line on stderr and the exit code of
:func:`uavdc.errors.exit_code_for` — never a traceback for bad input.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Coroutine, Sequence
from pathlib import Path
from typing import Any

from companion import __version__
from uavdc.errors import MissionValidationError, UavdcError, UsageError, exit_code_for

__all__ = ["build_parser", "main"]

Handler = Callable[[argparse.Namespace], int]


def _cmd_validate(args: argparse.Namespace) -> int:
    from uavdc.mission import load_mission

    status = 0
    for path in args.missions:
        try:
            m = load_mission(path)
        except MissionValidationError as exc:
            status = 2
            for line in exc.errors:
                print(f"{path}: {line}", file=sys.stderr)
        except UavdcError as exc:
            status = max(status, exit_code_for(exc))
            print(str(exc), file=sys.stderr)
        else:
            print(f"{path}: ok ({m.name}: {len(m.sensors)} sensors, {len(m.jammers)} jammers, "
                  f"{len(m.obstacles)} obstacles)")
    return status


def _cmd_schema(args: argparse.Namespace) -> int:
    from uavdc.mission import mission_json_schema

    print(json.dumps(mission_json_schema(), indent=2))
    return 0


def _cmd_plan(args: argparse.Namespace) -> int:
    from companion.planning.plan_file import plan_to_json
    from companion.planning.planner import plan_mission
    from uavdc.mission import load_mission

    mission = load_mission(args.mission)
    initializer = args.initializer or mission.planner.initializer
    result = plan_mission(mission, initializer=initializer, oracle=args.oracle)
    doc = plan_to_json(result, mission)
    out = Path(args.out)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(doc, indent=1) + "\n")
    except OSError as exc:
        raise UavdcError(f"{out}: cannot write ({exc.strerror or exc})") from exc
    if args.plot:
        from companion.review.plan_plot import plot_plan

        plot_plan(mission, result, Path(args.plot))
    bits = ", ".join(f"{s.sensor_id} {s.bits_collected / 1e3:.0f}/{s.bits_required / 1e3:.0f} kbit"
                     for s in result.sensors)
    print(f"{mission.name}: feasible={result.feasible} T={result.trajectory.n_slots * result.trajectory.slot_s:.0f} s "
          f"clearance={result.min_clearance_m:.1f} m {bits} solve={result.stats.ms:.0f} ms "
          f"({result.stats.iterations} it, {result.stats.status}{_gap(result.stats)}) -> {out}")
    if not result.feasible:
        for reason in result.reasons:
            print(f"{args.mission}: infeasible: {reason}", file=sys.stderr)
        return 3
    return 0


def _gap(stats: Any) -> str:
    """", gap 3.1e-03" for a plan whose SCA stopped before its tolerance (docs/flight-record.md, "Plan file")."""
    gap = float(stats.gap)
    return f", gap {gap:.1e}" if stats.status == "max_iters" and gap == gap else ""


def _add_planner_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--planner", choices=["cfc", "astar", "dwa"], default=None,
                        help="cfc (the paper's corridors + SCA), astar (A*-initialised SCA) or dwa "
                             "(dynamic window); default: the mission's planner.initializer")


def _with_planner(mission: Any, planner: str | None) -> Any:
    """The mission flown with ``--planner`` (the one place it overrides ``planner.initializer``)."""
    if planner is None:
        return mission
    return mission.model_copy(update={"planner": mission.planner.model_copy(update={"initializer": planner})})


def _cmd_simulate(args: argparse.Namespace) -> int:
    from companion.runtime.simulate import simulate
    from uavdc.mission import load_mission

    mission = _with_planner(load_mission(args.mission), args.planner)
    if args.speedup <= 0:
        raise UsageError("--speedup must be > 0")
    out = Path(args.out)
    if args.mqtt is not None:
        from companion.ground.cli_support import settings_from_args
        from companion.runtime.supervisor import simulate_with_ground

        key = Path(args.signing_key_file) if args.signing_key_file else None
        record = simulate_with_ground(Path(args.mission), mission, out, settings_from_args(args, vehicle="1"),
                                      speedup=args.speedup, autopilot=args.autopilot,
                                      progress=None if args.quiet else sys.stderr, signing_key_file=key)
        outcome, summary = record.outcome, record.summary
    else:
        key = Path(args.signing_key_file) if args.signing_key_file else None
        outcome, summary = simulate(Path(args.mission), mission, out, speedup=args.speedup,
                                    autopilot=args.autopilot, progress=None if args.quiet else sys.stderr,
                                    signing_key_file=key)
    _print_outcome(mission.name, outcome, summary, out)
    if not args.no_report:
        _report(out)
    return 0 if outcome.completed else 1


def _cmd_run(args: argparse.Namespace) -> int:
    import asyncio

    from companion.runtime.config import RuntimeConfig
    from companion.runtime.simulate import fly_and_record
    from uavdc.mission import load_mission

    if args.mission is None and args.mqtt is None:
        raise UsageError("give --mission, or --mqtt to receive missions from the ground")
    mission = _with_planner(load_mission(args.mission), args.planner) if args.mission is not None else None
    from companion.link.url import parse_link_url

    for url in args.connect:
        parse_link_url(url)  # bad URLs are bad input (exit 2) before anything starts
    out = Path(args.out) if args.out else None
    if args.time_scale <= 0:
        raise UsageError("--time-scale must be > 0")
    from uavdc.signing import signing_from_key_file

    config = RuntimeConfig(connect=tuple(args.connect), out_dir=out, target_system=args.system,
                           time_scale=args.time_scale, progress=None if args.quiet else sys.stderr,
                           signing=signing_from_key_file(args.signing_key_file))
    if args.check:
        if mission is None:
            raise UsageError("--check needs --mission")
        from companion.runtime.vehicle_check import check_vehicle

        report = asyncio.run(check_vehicle(mission, config))
        for line in report.lines():
            print(line)
        return 0 if report.can_fly else 1
    if args.mqtt is not None:
        return _run_with_ground(args, config, mission)
    assert mission is not None
    outcome, summary = asyncio.run(fly_and_record(mission, config))
    _print_outcome(mission.name, outcome, summary, out)
    return 0 if outcome.completed else 1


def _run_with_ground(args: argparse.Namespace, config: Any, mission: Any) -> int:
    """``run --mqtt``: with --mission fly it at once, else serve missions from the ground until interrupted."""
    import asyncio

    from companion.ground.cli_support import settings_from_args
    from companion.runtime.supervisor import serve_ground

    settings = settings_from_args(args, vehicle=str(args.system))
    if mission is None:
        asyncio.run(_serve_until_stopped(serve_ground(config, settings)))
        return 0  # serving missions ends on the operator's Ctrl-C or the service manager's SIGTERM
    records = asyncio.run(serve_ground(config, settings, mission=mission))
    for r in records:
        _print_outcome(r.mission, r.outcome, r.summary, r.out_dir)
    return 0 if all(r.outcome.completed for r in records) else 1


async def _serve_until_stopped(serving: Coroutine[Any, Any, object]) -> None:
    """Serve until SIGINT or SIGTERM, then shut down cleanly (the ground hears the vehicle go offline).

    Both are handled on the loop rather than left to Python's default: a process started in the
    background inherits SIGINT ignored (and would never stop on it), and SIGTERM is how a service
    manager stops a companion computer's service.
    """
    import asyncio
    import contextlib
    import signal

    loop = asyncio.get_running_loop()
    task = asyncio.ensure_future(serving)
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(NotImplementedError):
            loop.add_signal_handler(sig, task.cancel)
    try:
        await task
    except asyncio.CancelledError:
        me = asyncio.current_task()
        if not task.cancelled() or (me is not None and me.cancelling()):
            raise  # not our signal: cancelled from outside


def _print_outcome(name: str, outcome: Any, summary: dict[str, Any] | None, out: Path | None) -> None:
    bits = ", ".join(f"{s['id']} {s['bits_collected'] / 1e3:.0f}/{s['bits_required'] / 1e3:.0f} kbit"
                     + ("" if s["servable"] else " (unservable)") for s in outcome.sensors)
    line = f"{name}: {'completed' if outcome.completed else 'NOT completed'} ({outcome.reason}); {bits}"
    if summary is not None:
        t = summary.get("mission_time_s")
        c = summary.get("min_clearance_m")
        line += f"; time {t:.1f} s" if isinstance(t, int | float) else "; time n/a"
        line += f", min clearance {c:.1f} m" if isinstance(c, int | float) else ", min clearance n/a"

    if out is not None:
        line += f"; record in {out}"
    print(line)


def _report(out: Path) -> None:
    from companion.review.report import review

    result = review(out, out)
    for note in result.notes:
        print(f"review: {note}", file=sys.stderr)
    print(f"report: {result.report}")


def _cmd_review(args: argparse.Namespace) -> int:
    from companion.review.report import review

    paths = ([Path(args.path)] if args.path else []) + [Path(p) for p in args.compare or []]
    if not paths:
        raise UsageError("give a record directory or tlog, or --compare DIR...")
    base = paths[0]
    default_out = base if base.is_dir() else base.with_name(base.stem + "_review")
    out = Path(args.out) if args.out else default_out
    try:
        result = review(base, out, compare=paths[1:] or None)
    except UavdcError as exc:
        print(f"companion review: {exc}", file=sys.stderr)
        return 2
    for w in result.warnings:
        print(f"warning: {w}", file=sys.stderr)
    for note in result.notes:
        print(f"note: {note}", file=sys.stderr)
    print(f"report: {result.report} ({len(result.figures)} figures)")
    return 0


def build_parser() -> argparse.ArgumentParser:
    from companion.ground.cli_support import add_mqtt_options, add_upload_parser, add_watch_parser
    from uavdc.signing import add_signing_argument

    p = argparse.ArgumentParser(
        prog="companion",
        description="uavdc flight companion: UAV data collection from ground sensor nodes under jamming.",
    )
    p.add_argument("--version", action="version", version=f"uavdc {__version__}")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    v = sub.add_parser("validate", help="validate mission files and list every error")
    v.add_argument("missions", nargs="+", metavar="MISSION")
    v.set_defaults(handler=_cmd_validate)

    s = sub.add_parser("schema", help="print the JSON Schema of the mission format")
    s.set_defaults(handler=_cmd_schema)

    pl = sub.add_parser("plan", help="one offline global plan of a mission (the plan file: docs/flight-record.md)")
    pl.add_argument("mission", metavar="MISSION")
    pl.add_argument("--out", required=True, help="plan file to write (JSON)")
    pl.add_argument("--initializer", choices=["cfc", "astar"], default=None,
                    help="initial path (default: the mission's planner.initializer)")
    pl.add_argument("--plot", default=None, metavar="PNG", help="also draw the plan to this PNG")
    pl.add_argument("--oracle", action="store_true",
                    help="plan with the simulator's true jammer trajectories (the mission's sim block)")
    pl.set_defaults(handler=_cmd_plan)

    sm = sub.add_parser("simulate", help="fly a mission closed-loop against the SITL and write its record")
    sm.add_argument("mission", metavar="MISSION")
    sm.add_argument("--out", required=True, help="flight record directory")
    sm.add_argument("--speedup", type=float, default=1.0, help="simulation speed-up factor (default 1)")
    sm.add_argument("--autopilot", choices=["px4", "ardupilot"], default="px4")
    sm.add_argument("--no-report", action="store_true", help="skip the HTML report")
    sm.add_argument("--quiet", action="store_true", help="no progress line")
    _add_planner_argument(sm)
    add_mqtt_options(sm, required=False, vehicle_help="vehicle id on the ground link (default: 1)")
    add_signing_argument(sm)
    sm.set_defaults(handler=_cmd_simulate)

    rn = sub.add_parser("run", help="fly a mission against a real autopilot (and payload links)")
    rn.add_argument("--connect", action="append", required=True, metavar="URL",
                    help="MAVLink link, repeatable: udpin:0.0.0.0:14540, udpout:HOST:PORT, tcp:HOST:PORT, "
                         "/dev/ttyAMA0,921600")
    rn.add_argument("--mission", default=None, metavar="MISSION")
    rn.add_argument("--out", default=None, help="flight record directory")
    rn.add_argument("--system", type=int, default=1, help="the autopilot's MAVLink system id (default 1)")
    rn.add_argument("--time-scale", type=float, default=1.0, metavar="K",
                    help="the autopilot is a simulator running K x real time (default 1: a real vehicle)")
    rn.add_argument("--quiet", action="store_true")
    rn.add_argument("--check", action="store_true",
                    help="fly nothing: connect, read the autopilot's limits and the payloads, plan the mission "
                         "within them and say whether this vehicle can fly it (exit 0 yes, 1 no)")
    _add_planner_argument(rn)
    add_mqtt_options(rn, required=False)
    add_signing_argument(rn)
    rn.set_defaults(handler=_cmd_run)

    rv = sub.add_parser("review", help="figures and an HTML report from a flight record or any tlog")
    rv.add_argument("path", nargs="?", metavar="DIR|FILE.tlog")
    rv.add_argument("--compare", nargs="+", metavar="DIR", help="overlay several flights")
    rv.add_argument("--out", default=None, help="output directory (default: the record directory)")
    rv.set_defaults(handler=_cmd_review)

    add_upload_parser(sub)
    add_watch_parser(sub)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    handler: Handler = args.handler
    try:
        return handler(args)
    except MissionValidationError as exc:
        for line in exc.errors:
            print(f"{exc.source + ': ' if exc.source else ''}{line}", file=sys.stderr)
        return 2
    except UavdcError as exc:
        print(f"companion {args.command}: {exc}", file=sys.stderr)
        return exit_code_for(exc)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
