"""`flightrl sweep`: seed and hyperparameter sweeps on Ray Tune (`flightrl.training.sweep`)."""

from __future__ import annotations

import argparse

from flightrl.training import sweep as _sweep


def register_cli(sub) -> None:
    p = sub.add_parser("sweep", help="seed / hyperparameter sweep on Ray Tune (pip install \"flightrl[ray]\")",
                       description=_sweep.__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config", required=True, metavar="SWEEP.toml", help="the sweep file")
    p.add_argument("--address", default=None, metavar="ADDR",
                   help="join this Ray cluster (e.g. auto, ray://head:10001); default: start a "
                        "local Ray instance")
    p.add_argument("--max-concurrent", type=int, default=None, metavar="N",
                   help="concurrent trials (default: [sweep] max_concurrent, else the CPUs Ray has)")
    p.add_argument("--cpus", type=int, default=None, metavar="N",
                   help="CPUs of the local Ray instance (default: all of this machine's)")
    p.add_argument("--resume", action="store_true",
                   help="continue an interrupted sweep: finished trials are not rerun, unfinished "
                        "ones resume from their checkpoints")
    p.set_defaults(func=_cmd_sweep)


def _cmd_sweep(args) -> int:
    res = _sweep.run_sweep(args.config, address=args.address, max_concurrent=args.max_concurrent,
                           resume=args.resume, cpus=args.cpus)
    if res.get("failed"):
        return 1
    unfinished = [t for t in res["trials"].values() if t["status"] not in ("finished", "bar", "early-stopped")]
    return 130 if unfinished else 0  # interrupted (Ctrl-C): --resume continues it
