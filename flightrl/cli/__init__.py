"""The `flightrl` command line: fly | manoeuvres | aircraft | train | distill | eval | replay |
sweep | plot | export | average.

Each subcommand lives in a module with `register_cli(subparsers)` (`COMMAND_MODULES`, in the
order `flightrl --help` lists them); this module builds the parser and runs the command. Bad
input (an unknown aircraft, manoeuvre, key or file, a number out of range) and OS errors (a
full or read-only disk) print one line, `flightrl: error: ...`, and exit with code 2
(`EXIT_USAGE`), without a traceback. Output to a pipe whose reader has gone (`| head -1`) ends
quietly with exit code 141 (`EXIT_CLOSED_PIPE`, 128 + SIGPIPE).
"""

from __future__ import annotations

import argparse
import importlib
import os
import select
import sys

from flightrl.cli.common import EXIT_USAGE, CliError, add_rerun_args, check_rerun_args

__all__ = ["COMMAND_MODULES", "EXIT_CLOSED_PIPE", "EXIT_USAGE", "ArgumentParser", "CliError", "add_rerun_args",
           "build_parser", "main"]

# The exit code when stdout's reader has gone (`flightrl manoeuvres | head -1`): 128 + SIGPIPE,
# as a shell reports cat or grep stopped by SIGPIPE.
EXIT_CLOSED_PIPE = 141

# The modules that add subcommands, in help order. A tuple lists the places one may be found
# (the first that exists is used).
COMMAND_MODULES: tuple[str | tuple[str, ...], ...] = (
    "flightrl.cli.fly",
    "flightrl.cli.info",
    "flightrl.cli.train",
    "flightrl.cli.distill",
    "flightrl.cli.eval",
    "flightrl.cli.replay",
    "flightrl.cli.sweep",
    "flightrl.cli.plot",
    "flightrl.cli.export",
    "flightrl.cli.average",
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


class ArgumentParser(argparse.ArgumentParser):
    """argparse's parser with its usage errors (an unknown flag or command, a value that is not
    a number, a required option missing) as the one line `flightrl: error: ...`, exit code 2,
    instead of the usage text and `flightrl SUBCOMMAND: error: ...`. The subcommands' parsers
    are of this class too (add_subparsers uses the parent's class)."""

    def error(self, message: str):
        text = " ".join(str(message).split())
        self.exit(EXIT_USAGE, f"flightrl: error: {text} (see: {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = ArgumentParser(
        prog="flightrl",
        description="Flight-control RL for quadrotors and helicopters on JSBSim.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for register in _registrars():
        register(sub)
    return parser


def _subparser(parser: argparse.ArgumentParser, name: str | None) -> argparse.ArgumentParser | None:
    """The parser of subcommand `name`, or None."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return action.choices.get(name)
    return None


def main(argv: list[str] | None = None) -> int:
    try:
        rc = _run(argv)
        sys.stdout.flush()  # a reader that has gone shows here, not at interpreter exit
        return rc
    except BrokenPipeError:
        if not _stdout_closed():
            raise
        return _quiet_after_closed_pipe()


def _run(argv: list[str] | None) -> int:
    parser = build_parser()
    args, extra = parser.parse_known_args(argv)
    if extra:  # named with the subcommand's own --help
        sub = _subparser(parser, getattr(args, "command", None)) or parser
        sub.error(f"unrecognized arguments: {' '.join(extra)}")
    if not getattr(args, "func", None):
        parser.print_help()
        print("flightrl: error: a command is needed (see: flightrl --help)", file=sys.stderr)
        return EXIT_USAGE
    try:
        check_rerun_args(args)
        rc = int(args.func(args) or 0)
        sys.stdout.flush()
        return rc
    except BrokenPipeError as e:
        if _stdout_closed():
            raise
        return _error_line(e)
    except (ValueError, OSError) as e:  # OSError: missing file, read-only or full disk, ...
        return _error_line(e)
    except KeyboardInterrupt:
        print("flightrl: interrupted", file=sys.stderr)
        return 130


def _error_line(e: Exception) -> int:
    msg = str(e).splitlines()[0] if str(e) else type(e).__name__
    print(f"flightrl: error: {msg}", file=sys.stderr)
    return EXIT_USAGE


def _stdout_closed() -> bool:
    """Whether stdout is a pipe or socket whose reader has gone (poll says POLLERR)."""
    try:
        poller = select.poll()
        poller.register(sys.stdout.fileno(), select.POLLOUT)
        return any(ev & (select.POLLERR | select.POLLHUP) for _, ev in poller.poll(0))
    except (AttributeError, OSError, ValueError):  # not a file descriptor (a StringIO)
        return False


def _quiet_after_closed_pipe() -> int:
    """`flightrl manoeuvres | head -1`: the reader has gone. No error and no traceback; stdout
    goes to /dev/null (what is still buffered is dropped there at exit) and the exit code is
    that of a Unix filter killed by SIGPIPE in a pipeline, 128 + 13 (EXIT_CLOSED_PIPE)."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (AttributeError, OSError, ValueError):
        pass
    return EXIT_CLOSED_PIPE

if __name__ == "__main__":
    sys.exit(main())
