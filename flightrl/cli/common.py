"""What every `flightrl` subcommand shares: the one-line error, its exit code, the Rerun options
and the checks of numeric options.

Bad input raises `CliError` (or any ValueError / OSError); `flightrl.cli.main` prints it as one
line, `flightrl: error: ...`, and exits with `EXIT_USAGE`.
"""

from __future__ import annotations

import argparse
import ipaddress

EXIT_USAGE = 2
MAX_PORT = 65535
DEFAULT_BIND = "127.0.0.1"  # `--rerun serve` listens on this address unless --bind says otherwise


class CliError(ValueError):
    """An error the user can fix; printed as one line."""


def check_port(value: int, option: str = "--port") -> int:
    """A TCP port, 0..65535 (0 = any free one); CliError otherwise."""
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= MAX_PORT:
        raise CliError(f"{option} must be a port 0..{MAX_PORT} (0: any free one), got {value}")
    return value


def check_bind(text: str, option: str = "--bind") -> str:
    """An IPv4 or IPv6 address to listen on, e.g. 127.0.0.1 or 0.0.0.0; CliError otherwise."""
    try:
        return str(ipaddress.ip_address(str(text).strip().strip("[]")))
    except ValueError:
        raise CliError(f"{option} must be an IP address such as 127.0.0.1 or 0.0.0.0, "
                       f"got {text!r}") from None


def check_rerun_args(args: argparse.Namespace) -> None:
    """Check (and normalise) the options `add_rerun_args` added, when the command has them."""
    if getattr(args, "port", None) is not None:
        check_port(args.port)
    if getattr(args, "bind", None) is not None:
        args.bind = check_bind(args.bind)


def add_rerun_args(p: argparse.ArgumentParser, default: str = "off") -> None:
    """--rerun MODE, --rerun-url URL, --port P, --bind ADDR and --web."""
    p.add_argument("--rerun", choices=["off", "save", "serve", "connect"], default=default,
                   help="record to logs/<run>/rerun/*.rrd (save), host a gRPC viewer server "
                        "(serve) or stream to a running viewer (connect URL); default %(default)s")
    p.add_argument("--rerun-url", default=None, metavar="URL",
                   help="viewer URL for --rerun connect, e.g. rerun+http://127.0.0.1:9876/proxy")
    p.add_argument("--port", type=int, default=9876,
                   help=f"gRPC port for --rerun serve, 0..{MAX_PORT} (0: any free one; "
                        "default %(default)s)")
    p.add_argument("--bind", default=DEFAULT_BIND, metavar="ADDR",
                   help="address the --rerun serve server listens on (default %(default)s: this "
                        "machine only; 0.0.0.0 exposes the recordings, without authentication, "
                        "to every host that can reach this one)")
    p.add_argument("--web", action="store_true", help="with --rerun serve, also serve the web viewer")
