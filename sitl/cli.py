"""``uavdc-sitl``: the SITL alone, or only its payloads (docs/cli.md)."""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import signal
import sys
from collections.abc import Sequence

from sitl.link import Scheme, parse_link_url
from sitl.params import params_for
from sitl.payloads_only import PayloadsOnly, parse_udp_url
from sitl.server import Sitl
from uavdc.errors import UavdcError, UsageError, exit_code_for
from uavdc.mission import Faults, Mission, load_mission
from uavdc.signing import add_signing_argument, read_key_file

__all__ = ["build_parser", "main"]


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="uavdc-sitl", description="Pure-Python PX4/ArduPilot SITL with payloads.")
    p.add_argument("--mission", required=True, help="mission file (JSON)")
    p.add_argument("--listen", default="udp:127.0.0.1:14540",
                   help="udp:HOST:PORT to bind, or tcp:HOST:PORT to accept TCP clients (default %(default)s)")
    p.add_argument("--speedup", type=float, default=1.0, help="simulated seconds per wall second")
    p.add_argument("--autopilot", choices=("px4", "ardupilot"), default="px4")
    p.add_argument("--seed", type=int, default=None, help="overrides sim.seed")
    p.add_argument(
        "--peer",
        action="append",
        default=[],
        metavar="HOST:PORT",
        help="also stream to this address without waiting for it to send (repeatable)",
    )
    p.add_argument("--position-noise-m", type=float, default=0.0, help="1-sigma noise on reported positions")
    p.add_argument("--duration", type=float, default=None, help="stop after this many simulated seconds")
    p.add_argument("--exact-bearings", action="store_true",
                   help="every direction finder's readings exact: Gaussian bearing noise only, the expected power, "
                        "no bias, reflections or missed detections (the default is realistic: docs/sitl-fidelity.md)")
    p.add_argument("--power-fading", action="store_true",
                   help="accepted for older scripts: faded power readings are now the default")
    p.add_argument("--payloads-only", action="store_true", help="serve only SENSOR_LINK and JAMMER_BEARING")
    p.add_argument("--no-payloads", action="store_true",
                   help="the autopilot alone, no radio or bearing sensor (pair with a --payloads-only instance)")
    p.add_argument("--vehicle", default=None,
                   help="autopilot link URL for --payloads-only (udpout:, udpin:, tcp:, tcpin:, serial; docs/cli.md)")
    p.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                   help="boot value of an autopilot parameter, e.g. MPC_XY_VEL_MAX=8 (repeatable)")
    add_signing_argument(p)
    g = p.add_argument_group("faults (override mission sim.faults)")
    g.add_argument("--loss", type=float, default=None)
    g.add_argument("--loss-up", type=float, default=None)
    g.add_argument("--loss-down", type=float, default=None)
    g.add_argument("--latency-ms", type=float, default=None)
    g.add_argument("--jitter-ms", type=float, default=None)
    g.add_argument("--duplicate", type=float, default=None)
    return p


def _faults(mission: Mission, args: argparse.Namespace) -> Faults:
    base = mission.sim.faults if mission.sim is not None else Faults()
    updates = {
        k: v
        for k, v in {
            "loss": args.loss,
            "loss_up": args.loss_up,
            "loss_down": args.loss_down,
            "latency_ms": args.latency_ms,
            "latency_jitter_ms": args.jitter_ms,
            "duplicate": args.duplicate,
        }.items()
        if v is not None
    }
    try:
        return Faults.model_validate({**base.model_dump(), **updates})
    except ValueError as exc:
        raise UsageError(f"bad fault option: {exc}") from exc


def _host_port(text: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    if not host or not port.isdigit():
        raise UsageError(f"--peer {text!r}: expected HOST:PORT")
    return (host, int(port))


def _params(autopilot: str, items: list[str]) -> dict[str, float]:
    known = {spec.name for spec in params_for(autopilot)}
    out: dict[str, float] = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep or name not in known:
            raise UsageError(f"--param {item!r}: expected NAME=VALUE with a {autopilot} parameter name")
        try:
            out[name] = float(value)
        except ValueError as exc:
            raise UsageError(f"--param {item!r}: {value!r} is not a number") from exc
    return out


async def _run(args: argparse.Namespace) -> int:
    mission = load_mission(args.mission)
    listen_url = parse_link_url(args.listen)
    if listen_url.scheme not in (Scheme.UDPIN, Scheme.TCP, Scheme.TCPIN):
        raise UsageError(f"--listen {args.listen!r}: expected udp:HOST:PORT, udpin:HOST:PORT or tcp:HOST:PORT")
    tcp = listen_url.scheme is not Scheme.UDPIN
    listen = listen_url.address
    params = _params(args.autopilot, args.param)
    if args.speedup <= 0:
        raise UsageError("--speedup must be > 0")
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(NotImplementedError):
            loop.add_signal_handler(sig, stop.set)
    if args.payloads_only:
        if not args.vehicle:
            raise UsageError("--payloads-only needs --vehicle URL")
        if args.signing_key_file:
            raise UsageError("--signing-key-file is not supported with --payloads-only")
        parse_link_url(args.vehicle)
        _, listen = parse_udp_url(args.listen)
        async with PayloadsOnly(mission, vehicle_url=args.vehicle, listen=listen, seed=args.seed,
                                exact_bearings=args.exact_bearings):
            print(f"uavdc-sitl: payloads on udp:{listen[0]}:{listen[1]}", file=sys.stderr, flush=True)
            await stop.wait()
        return 0
    async with Sitl(
        mission,
        listen=None if tcp else listen,
        tcp_listen=listen if tcp else None,
        params=params,
        speedup=args.speedup,
        autopilot=args.autopilot,
        seed=args.seed,
        faults=_faults(mission, args),
        position_noise_m=args.position_noise_m,
        peers=[_host_port(p) for p in args.peer],
        payloads=not args.no_payloads,
        signing_key=read_key_file(args.signing_key_file) if args.signing_key_file else None,
        exact_bearings=args.exact_bearings,
    ) as sitl:
        where = f"tcp:{listen[0]}:{sitl.tcp_port}" if tcp else f"udp:{listen[0]}:{sitl.port}"
        print(f"uavdc-sitl: {args.autopilot} on {where}", file=sys.stderr, flush=True)
        if args.duration is not None:
            waiter = asyncio.create_task(sitl.sleep(args.duration))
            stopper = asyncio.create_task(stop.wait())
            await asyncio.wait({waiter, stopper}, return_when=asyncio.FIRST_COMPLETED)
            waiter.cancel()
            stopper.cancel()
        else:
            await stop.wait()
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return asyncio.run(_run(args))
    except UavdcError as exc:
        print(f"uavdc-sitl: {exc}", file=sys.stderr)
        return exit_code_for(exc)
    except OSError as exc:
        print(f"uavdc-sitl: {exc.strerror or exc}", file=sys.stderr)
        return 1
