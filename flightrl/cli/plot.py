"""`flightrl plot PATH`: PNG figures of a flight log, a directory of them, an eval directory or a
training run directory (see `flightrl.viz.plots`); prints the paths written.

    flightrl plot FLIGHT.npz | FLIGHTS_DIR | EVAL_DIR | RUN_DIR [--out DIR]
                  [--compare OTHER_EVAL_DIR] [--limit N]

Needs matplotlib (``pip install 'flightrl[plot]'``); without it, or for a path that is none of
these, it prints one error line and exits with code 2.
"""

from __future__ import annotations

import argparse


def _cmd_plot(args: argparse.Namespace) -> int:
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        raise ValueError("flightrl plot needs matplotlib: pip install 'flightrl[plot]'") from None
    from flightrl.viz.plots import plot_path

    if args.limit < 1:
        raise ValueError(f"--limit must be at least 1, got {args.limit}")
    files, notes = plot_path(args.path, out=args.out, compare=args.compare, limit=args.limit)
    for note in notes:
        print(note)
    for path in files:
        print(path)
    return 0


def register_cli(sub: argparse._SubParsersAction) -> None:
    """Add the `plot` subcommand to the `flightrl` subparsers."""
    p = sub.add_parser(
        "plot", help="PNG figures of a flight log, an eval directory or a training run",
        description="Draw PNG figures (matplotlib) of: a flight log (.npz: path, position and "
                    "attitude errors, Euler angles, body rates, actions); a directory of flight "
                    "logs (one PNG each); an eval directory (report.md with the summary table "
                    "and error bands per manoeuvre, --compare overlays a second eval); or a "
                    "training run directory (learning curves vs steps and wall-clock).")
    p.add_argument("path", metavar="PATH",
                   help="FLIGHT.npz, a directory of .npz, an eval directory or a run directory")
    p.add_argument("--out", default=None, metavar="DIR",
                   help="output directory (default: beside a .npz, else PATH/plots)")
    p.add_argument("--compare", default=None, metavar="EVAL_DIR",
                   help="a second eval directory overlaid on PATH's (e.g. PID vs a policy)")
    p.add_argument("--limit", type=int, default=20, metavar="N",
                   help="most flight logs plotted from one directory (default %(default)s)")
    p.set_defaults(func=_cmd_plot)
