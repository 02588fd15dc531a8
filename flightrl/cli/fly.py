"""`flightrl fly`: fly one episode with a classical controller and print its tracking metrics."""

from __future__ import annotations

import argparse

from flightrl.cli.common import add_rerun_args
from flightrl.evaluation.runner import check_seed


def _cmd_fly(args: argparse.Namespace) -> int:
    from flightrl.evaluation.fly import fly

    check_seed(args.seed, "--seed")
    if args.video:  # --- --video: checked first; which flight log the fly writes ---
        from pathlib import Path

        if Path(args.video).suffix.lower() not in (".mp4", ".gif"):
            raise ValueError(f"--video {args.video}: the video must be .mp4 or .gif")
        try:
            import imageio  # noqa: F401
            import matplotlib  # noqa: F401
        except ImportError:
            raise ValueError("--video needs matplotlib and imageio: pip install 'flightrl[plot]'") from None
        flights = Path(args.out) / "flights"
        before = {p: p.stat().st_ino for p in flights.glob("*.npz")}
    fly(aircraft=args.aircraft, manoeuvre=args.manoeuvre, controller=args.controller,
        wind=args.wind, seed=args.seed, duration=args.duration, rerun=args.rerun,
        out=args.out, port=args.port, bind=args.bind, web=args.web, rerun_url=args.rerun_url,
        origin_agl=args.origin_agl)
    if args.video:  # --- --video: the saved flight log drawn by flightrl.viz.video ---
        from flightrl.viz.video import video_of_log

        (log,) = [p for p in flights.glob("*.npz") if before.get(p) != p.stat().st_ino]
        print(f"video: {video_of_log(log, args.video, fps=25)}")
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
    p.add_argument("--origin-agl", type=float, default=None, metavar="M",
                   help="start height above the (flat) ground, m (default: the aircraft's, e.g. "
                        "2 for the quadrotor); raise it for a reference that descends below "
                        "its start")
    p.add_argument("--out", default="logs/fly", help="output directory for flight logs and recordings")
    p.add_argument("--video", default=None, metavar="PATH.mp4",
                   help="also write the flight as a video, .mp4 or .gif (25 fps, real time; "
                        "needs the plot extra)")
    add_rerun_args(p)
    p.set_defaults(func=_cmd_fly)
