"""`flightrl fly`: fly one episode with a classical controller and print its tracking metrics."""

from __future__ import annotations

import argparse

from flightrl.cli.common import add_rerun_args
from flightrl.evaluation.runner import check_seed


def _cmd_fly(args: argparse.Namespace) -> int:
    from flightrl.evaluation.fly import fly

    check_seed(args.seed, "--seed")
    fly(aircraft=args.aircraft, manoeuvre=args.manoeuvre, controller=args.controller,
        wind=args.wind, seed=args.seed, duration=args.duration, rerun=args.rerun,
        out=args.out, port=args.port, bind=args.bind, web=args.web, rerun_url=args.rerun_url)
    return 0


def register_cli(sub: argparse._SubParsersAction) -> None:
    """Add the `fly` subcommand."""
    p = sub.add_parser("fly", help="fly one episode with a classical controller and print metrics",
                       description="Fly one episode with a classical controller and print the "
                                   "tracking metrics.")
    p.add_argument("--aircraft", default="quadrotor", help="aircraft name (see `flightrl aircraft`)")
    p.add_argument("--manoeuvre", default="hover", metavar="SPEC",
                   help="manoeuvre spec, e.g. figure-eight:amplitude=2,period=8, or a CSV file")
    p.add_argument("--controller", default="pid", help="classical controller (default pid)")
    p.add_argument("--wind", default="calm", metavar="SPEC", help="wind spec, e.g. steady:speed=3,dir=90")
    p.add_argument("--seed", type=int, default=0, help="seed of the initial offset and the wind (>= 0)")
    p.add_argument("--duration", type=float, default=None, help="episode length s (default: the manoeuvre's)")
    p.add_argument("--out", default="logs/fly", help="output directory for flight logs and recordings")
    add_rerun_args(p)
    p.set_defaults(func=_cmd_fly)
