"""The `flightrl` command line: train | eval | fly | replay | sweep | manoeuvres | aircraft.

Bad input (an unknown aircraft, manoeuvre, key or file) and OS errors (a full or read-only disk)
print one line, `flightrl: error: ...`, and exit with code 2, without a traceback.
"""

from __future__ import annotations

import argparse
import sys

EXIT_USAGE = 2


class CliError(ValueError):
    """An error the user can fix; printed as one line."""


def _cmd_fly(args: argparse.Namespace) -> int:
    from flightrl.evaluation.fly import fly

    fly(aircraft=args.aircraft, manoeuvre=args.manoeuvre, controller=args.controller,
        wind=args.wind, seed=args.seed, duration=args.duration, rerun=args.rerun,
        out=args.out, port=args.port, web=args.web)
    return 0


def _cmd_manoeuvres(args: argparse.Namespace) -> int:
    from flightrl.manoeuvres import describe

    print(describe())
    return 0


def _cmd_aircraft(args: argparse.Namespace) -> int:
    from flightrl.sim.aircraft import AIRCRAFT
    from flightrl.sim.jsbsim import bundled_models

    print("Aircraft flightrl can fly (--aircraft):")
    for spec in AIRCRAFT.values():
        print(f"  {spec.name:12s} {spec.description}")
        print(f"  {'':12s} controls: {', '.join(spec.control_names)} ({', '.join(spec.control_props)})")
    print(f"\nJSBSim models bundled with jsbsim (loadable with flightrl.sim.jsbsim.Simulator): "
          f"{', '.join(bundled_models())}")
    return 0


def add_rerun_args(p: argparse.ArgumentParser, default: str = "off") -> None:
    p.add_argument("--rerun", choices=["off", "save", "serve", "connect"], default=default,
                   help="record to logs/<run>/rerun/*.rrd (save), host a gRPC viewer server "
                        "(serve) or stream to a running viewer (connect URL); default %(default)s")
    p.add_argument("--rerun-url", default=None, metavar="URL",
                   help="viewer URL for --rerun connect, e.g. rerun+http://127.0.0.1:9876/proxy")
    p.add_argument("--port", type=int, default=9876, help="gRPC port for --rerun serve")
    p.add_argument("--web", action="store_true", help="with --rerun serve, also serve the web viewer")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="flightrl",
        description="Flight-control RL for quadrotors and helicopters on JSBSim.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    p = sub.add_parser("fly", help="fly one episode with a classical controller and print metrics",
                       description="Fly one episode with a classical controller and print the "
                                   "tracking metrics.")
    p.add_argument("--aircraft", default="quadrotor", help="aircraft name (see `flightrl aircraft`)")
    p.add_argument("--manoeuvre", default="hover", metavar="SPEC",
                   help="manoeuvre spec, e.g. figure-eight:amplitude=2,period=8, or a CSV file")
    p.add_argument("--controller", default="pid", help="classical controller (default pid)")
    p.add_argument("--wind", default="calm", metavar="SPEC", help="wind spec, e.g. steady:speed=3,dir=90")
    p.add_argument("--seed", type=int, default=0, help="seed of the initial offset and the wind")
    p.add_argument("--duration", type=float, default=None, help="episode length s (default: the manoeuvre's)")
    p.add_argument("--out", default="logs/fly", help="output directory for flight logs and recordings")
    add_rerun_args(p)
    p.set_defaults(func=_cmd_fly)

    p = sub.add_parser("manoeuvres", help="list the manoeuvres with their parameters",
                       description="List the built-in manoeuvres, their parameters and defaults.")
    p.set_defaults(func=_cmd_manoeuvres)

    p = sub.add_parser("aircraft", help="list the aircraft", description="List the aircraft.")
    p.set_defaults(func=_cmd_aircraft)

    for register in _EXTRA_COMMANDS:
        register(sub)
    return parser


# Modules that add their own subcommands: each is `register(subparsers)`.
_EXTRA_COMMANDS: list = []


def _load_extra_commands() -> None:
    import importlib

    for module in ("flightrl.training.offpolicy", "flightrl.evaluation.evaluate", "flightrl.logs.replay", "flightrl.training.sweep",
                   "flightrl.cli.plot",
                   "flightrl.cli.export"):
        try:
            mod = importlib.import_module(module)
        except ModuleNotFoundError as e:
            if e.name != module:
                raise
            continue
        _EXTRA_COMMANDS.append(mod.register_cli)


def main(argv: list[str] | None = None) -> int:
    _EXTRA_COMMANDS.clear()
    _load_extra_commands()
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return EXIT_USAGE
    try:
        return int(args.func(args) or 0)
    except (ValueError, OSError) as e:  # OSError: missing file, read-only or full disk, ...
        msg = str(e).splitlines()[0] if str(e) else type(e).__name__
        print(f"flightrl: error: {msg}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("flightrl: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
