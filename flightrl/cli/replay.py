"""`flightrl replay`: view logged flights in Rerun, re-simulate them (`flightrl.logs.replay`)."""

from __future__ import annotations

import argparse
import math

from flightrl.cli.common import CliError, add_rerun_args
from flightrl.logs import replay as replay_mod


def _cmd_replay(args: argparse.Namespace) -> int:
    if args.speed is not None and not (math.isfinite(args.speed) and args.speed > 0):
        raise CliError(f"--speed must be a number > 0 (times real time), got {args.speed}")
    if str(args.path).endswith(".rrd"):  # a recording, not a flight log: describe it
        if args.rerun in ("serve", "connect") or args.resimulate:
            raise CliError(f"{args.path}: a .rrd recording can only be described here; open "
                           f"it with `rerun {args.path}`, or replay its flight log (.npz)")
        print(replay_mod.describe_rrd(args.path))
        return 0
    rows = replay_mod.replay(args.path, rerun=args.rerun, out=args.out, resimulate=args.resimulate,
                             speed=args.speed, rerun_url=args.rerun_url, port=args.port,
                             bind=args.bind, web=args.web, force=args.force)
    bad = [r for r in rows if "resim" in r and not r["resim"]["ok"]]
    if bad:
        msg = replay_mod.divergence_message(bad[0]["name"], bad[0]["resim"])
        more = f" (and {len(bad) - 1} more flights)" if len(bad) > 1 else ""
        raise CliError(msg + more)
    if args.resimulate and rows:
        worst = max(r["resim"]["max_divergence"] for r in rows)
        print(f"re-simulation faithful: max state divergence {worst:.3g} "
              f"(tolerance {replay_mod.TOLERANCE:.0e}) over {len(rows)} flight(s)")
    return 0


def register_cli(sub: argparse._SubParsersAction) -> None:
    """Add the `replay` subcommand."""
    p = sub.add_parser("replay", help="view a logged flight in Rerun, optionally re-simulate it",
                       description=replay_mod.__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("path", metavar="FLIGHT.npz|DIR",
                   help="a flight log or a directory of them (a .rrd file: print its contents)")
    add_rerun_args(p, default="save")
    p.add_argument("--out", default=None, metavar="DIR",
                   help="output directory (recordings in DIR/rerun; default: the flight's run "
                        "directory or logs/replay)")
    p.add_argument("--force", action="store_true",
                   help="overwrite recordings that exist already (default: refuse)")
    p.add_argument("--resimulate", action="store_true",
                   help="re-run the logged actions through JSBSim and report the state divergence")
    p.add_argument("--speed", type=float, default=None, metavar="X",
                   help="with serve/connect, stream at X times real time (default: all at once)")
    p.set_defaults(func=_cmd_replay)
