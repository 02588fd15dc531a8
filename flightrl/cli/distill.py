"""`flightrl distill`: one policy network from a teacher, by DAgger.

    flightrl distill --teacher POLICY.pt|SHOW.toml --manoeuvre SPEC [--aircraft A]
                     [--rounds 6] [--episodes 10] [--hidden 256,256] [--epochs 20]
                     [--noise 0.05] [--seed 0] [--run NAME]

Round 0 flies the teacher; every later round flies the student trained so far, and every step
of every round is labelled with the teacher's action. The student is fit to all the labels so
far after each round. A switcher file as the teacher (one policy per airshow piece) gives one
policy for the whole show. Output in logs/<run>/: policy.pt (fly it with `flightrl eval
--policy`), metrics.jsonl (one row per round: samples, fit error, the student's success and
position RMSE on the episodes it flew) and config.toml. See flightrl/training/distill.py.
"""

from __future__ import annotations

import argparse


def _widths(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected layer widths like 256,256, got {text!r}") from None


def register_cli(sub) -> None:
    p = sub.add_parser("distill", help="one policy from a teacher (a policy or a switcher), by DAgger",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--teacher", required=True, metavar="FILE",
                   help="policy file (.pt) or switcher file (.toml) to imitate")
    p.add_argument("--manoeuvre", required=True, metavar="SPEC", help="what the episodes fly")
    p.add_argument("--aircraft", default="", help="aircraft (default: the teacher's)")
    p.add_argument("--rounds", type=int, default=6, help="DAgger rounds; round 0 flies the teacher (6)")
    p.add_argument("--episodes", type=int, default=10, help="episodes flown per round (10)")
    p.add_argument("--hidden", type=_widths, default=(256, 256), help="student layer widths (256,256)")
    p.add_argument("--epochs", type=int, default=20, help="passes over the data after each round (20)")
    p.add_argument("--batch-size", type=int, default=512, help="minibatch size (512)")
    p.add_argument("--lr", type=float, default=1e-3, help="Adam learning rate (1e-3)")
    p.add_argument("--noise", type=float, default=0.05,
                   help="std of the noise on the flown action, never on the labels (0.05)")
    p.add_argument("--lead-in", type=float, default=2.0, metavar="S", help="hover lead-in, s (2)")
    p.add_argument("--seed", type=int, default=0, help="seed of the student and the episodes (0)")
    p.add_argument("--run", default="distill", help="output goes to logs/<run>/ (distill)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_distill)


def _cmd_distill(args: argparse.Namespace) -> int:
    from flightrl.training.distill import DistillConfig, distill

    cfg = DistillConfig(teacher=args.teacher, manoeuvre=args.manoeuvre, aircraft=args.aircraft,
                        run=args.run, rounds=args.rounds, episodes=args.episodes,
                        hidden=args.hidden, epochs=args.epochs, batch_size=args.batch_size,
                        lr=args.lr, noise=args.noise, lead_in_s=args.lead_in, seed=args.seed)
    out = distill(cfg, progress=not args.no_progress)  # ValueError, OSError: one line, exit 2
    print(f"round {out['round']} ({out['flown_by']}): success {out['success_rate']:.0%}, pos RMSE "
          f"{out['pos_rmse_m']:.3f} m over its episodes; policy: {out['policy']}")
    return 0
