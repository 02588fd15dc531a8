"""The `flightrl` command line: fly | manoeuvres | aircraft | train | eval | replay | sweep |
plot | export.

Each subcommand lives in a module with `register_cli(subparsers)` (`COMMAND_MODULES`, in the
order `flightrl --help` lists them); this module builds the parser and runs the command. Bad
input (an unknown aircraft, manoeuvre, key or file, a number out of range) and OS errors (a
full or read-only disk) print one line, `flightrl: error: ...`, and exit with code 2
(`EXIT_USAGE`), without a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from flightrl.cli.common import EXIT_USAGE, CliError, add_rerun_args, check_rerun_args

__all__ = ["COMMAND_MODULES", "EXIT_USAGE", "CliError", "add_rerun_args", "build_parser", "main"]

# The modules that add subcommands, in help order. A tuple lists the places one may be found
# (the first that exists is used).
COMMAND_MODULES: tuple[str | tuple[str, ...], ...] = (
    "flightrl.cli.fly",
    "flightrl.cli.info",
    ("flightrl.cli.train", "flightrl.training.offpolicy"),
    "flightrl.cli.eval",
    "flightrl.cli.replay",
    ("flightrl.cli.sweep", "flightrl.training.sweep"),
    "flightrl.cli.plot",
    "flightrl.cli.export",
)


def _registrars() -> list:
    out = []
    for entry in COMMAND_MODULES:
        for module in (entry,) if isinstance(entry, str) else entry:
            try:
                mod = importlib.import_module(module)
            except ModuleNotFoundError as e:
                if e.name != module:
                    raise
                continue
            out.append(mod.register_cli)
            break
    return out


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="flightrl",
        description="Flight-control RL for quadrotors and helicopters on JSBSim.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for register in _registrars():
        register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return EXIT_USAGE
    try:
        check_rerun_args(args)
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
