"""The ``companion`` command line (spec §3): subcommands, config, errors -> exit codes.

Each subcommand loads its inputs once and passes them down; errors from the
package's error tree become one readable line on stderr and the exit code of
:func:`companion.errors.exit_code_for` — never a traceback for bad input.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from companion import __version__
from companion.errors import MissionValidationError, UavdcError, exit_code_for

__all__ = ["build_parser", "main"]

Handler = Callable[[argparse.Namespace], int]


def _cmd_validate(args: argparse.Namespace) -> int:
    from companion.mission import load_mission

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
    from companion.mission import mission_json_schema

    print(json.dumps(mission_json_schema(), indent=2))
    return 0


def _cmd_plan(args: argparse.Namespace) -> int:
    from companion.mission import load_mission
    from companion.planning.planner import plan_mission, plan_to_json

    mission = load_mission(args.mission)
    initializer = args.initializer or mission.planner.initializer
    result = plan_mission(mission, initializer=initializer)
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
          f"({result.stats.iterations} it, {result.stats.status}) -> {out}")
    if not result.feasible:
        for reason in result.reasons:
            print(f"{args.mission}: infeasible: {reason}", file=sys.stderr)
        return 3
    return 0


def build_parser() -> argparse.ArgumentParser:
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

    pl = sub.add_parser("plan", help="one offline global plan of a mission (spec §5a)")
    pl.add_argument("mission", metavar="MISSION")
    pl.add_argument("--out", required=True, help="plan file to write (JSON)")
    pl.add_argument("--initializer", choices=["cfc", "astar"], default=None,
                    help="initial path (default: the mission's planner.initializer)")
    pl.add_argument("--plot", default=None, metavar="PNG", help="also draw the plan to this PNG")
    pl.set_defaults(handler=_cmd_plan)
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
