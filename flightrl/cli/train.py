"""`flightrl train`: train a policy (DDPG / TD3, or a discrete-control algo).

    flightrl train [--config FILE.toml] [--aircraft A] [--manoeuvre SPEC] [--algo ddpg|td3]
                   [--steps N] [--seed S] [--envs N] [--run NAME] [--resume RUN_DIR]
                   [--rerun off|save|serve|connect]

With no flags it trains the embedded default: a quadrotor hover policy. A config file may start
from another one with `extends = "base.toml"` (relative to the file) and override a few keys.
The run directory `logs/<run>/` (`--run NAME`: one folder name of letters, digits, '-', '_'
and '.') holds:

    config.toml       the full resolved config
    metrics.jsonl     one JSON object per line: kind "train" (losses, Q, TD error, reward terms,
                      steps/s), "eval" (eval metrics), "checkpoint"
    checkpoints/      last.pt (agent: networks, targets, optimisers, RNG states, step counter) and
                      buffer-<step>.npz (the replay buffer), written atomically
    policy.pt         the best policy by evaluation (actor + observation spec), for `flightrl eval`
    policy_last.pt    the latest policy
    eval/             evaluation flight logs and recordings
    lock              while the run is on: its pid (a second run on the directory is refused)

Ctrl-C or SIGTERM stops the run after a final checkpoint (exit code 130 for Ctrl-C, 0 for
SIGTERM); `--resume logs/<run>` continues it. `--algo q-table | model-vi | dqn` trains on the
discrete-control envs instead (`flightrl.training.discrete`).
"""

from __future__ import annotations

import argparse
import signal

from flightrl.agents.ddpg import PRESETS
from flightrl.cli.common import add_rerun_args
from flightrl.training.loop import MAX_STEPS
from flightrl.training.offpolicy import DISCRETE_ALGOS, is_discrete_algo, train


def register_cli(sub) -> None:
    p = sub.add_parser("train", help="train a policy (DDPG/TD3); no flags = quadrotor hover",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config", metavar="FILE.toml", help="TOML config ([train], [env], [agent])")
    p.add_argument("--aircraft", help="aircraft name (env.aircraft)")
    p.add_argument("--manoeuvre", metavar="SPEC", help="manoeuvre spec or CSV (env.manoeuvre)")
    p.add_argument("--wind", metavar="SPEC", help="wind spec (env.wind)")
    p.add_argument("--origin-agl", type=float, metavar="M",
                   help="start height above the (flat) ground, m (env.origin_agl; default: the "
                        "aircraft's); raise it for a reference that descends below its start")
    p.add_argument("--algo", choices=sorted(PRESETS) + list(DISCRETE_ALGOS),
                   help="ddpg or td3 preset, or a discrete-control algo: q-table, model-vi, dqn "
                        "(train.algo; see flightrl/training/discrete.py)")
    p.add_argument("--env", metavar="ID", help="with q-table | model-vi | dqn: the env id, "
                   "flightrl/QuadAltitudeDiscrete-v0 (default) or flightrl/QuadWaypointsDiscrete-v0")
    p.add_argument("--steps", type=int, help="env steps to train (train.steps)")
    p.add_argument("--seed", type=int, help="seed of torch, numpy and the envs (train.seed)")
    p.add_argument("--envs", type=int, help="parallel environments (train.envs)")
    p.add_argument("--run", help="run name: output goes to logs/<run>/ (one folder name)")
    p.add_argument("--resume", metavar="RUN_DIR", help="continue a run from its last checkpoint")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--until-bar", action="store_true",
                   help="stop at the first evaluation with no crash and mean position RMSE <= "
                        "train.bar_rmse (0.10 m by default) (train.stop_at_bar)")
    p.add_argument("--prefill", metavar="DIR", help="flight logs (directory or glob) to load "
                   "into the replay buffer first (train.prefill)")
    p.add_argument("--init-from", metavar="RUN_DIR", help="warm start: begin from the networks of "
                   "another run's last checkpoint (or a checkpoint file; a policy file gives "
                   "the actor alone), with this run's config (train.init_from)")
    add_rerun_args(p)
    p.set_defaults(func=_cmd_train)


def _ignore_signals() -> None:
    """The process is on its way out: a further Ctrl-C or SIGTERM must not interrupt that (a
    KeyboardInterrupt in an exit handler prints a traceback)."""
    for s in (signal.SIGINT, signal.SIGTERM):
        try:
            signal.signal(s, signal.SIG_IGN)
        except ValueError:  # not the main thread
            pass


def _cmd_train(args) -> int:
    if args.steps is not None and not 1 <= args.steps <= MAX_STEPS:
        raise ValueError(f"--steps must be an integer from 1 to {MAX_STEPS:,} (MAX_STEPS), "
                         f"got {args.steps:,}")
    env = {k: v for k, v in (("aircraft", args.aircraft), ("manoeuvre", args.manoeuvre),
                             ("wind", args.wind), ("origin_agl", args.origin_agl)) if v is not None}
    train_o = {k: v for k, v in (("algo", args.algo), ("steps", args.steps), ("seed", args.seed),
                                 ("envs", args.envs)) if v is not None}
    if args.prefill:  # --prefill (flightrl.logs.replay)
        train_o["prefill"] = args.prefill
    if args.until_bar:
        train_o["stop_at_bar"] = True
    if args.init_from:
        train_o["init_from"] = args.init_from
    if is_discrete_algo(args.config, args.resume, {"train": train_o}):  # q-table | model-vi | dqn
        for flag, value in (("--aircraft", args.aircraft), ("--envs", args.envs), ("--prefill", args.prefill),
                            ("--init-from", args.init_from),
                            ("--until-bar", args.until_bar or None),
                            ("--origin-agl", args.origin_agl),
                            ("--rerun", None if args.rerun == "off" else args.rerun)):
            if value is not None:
                raise ValueError(f"{flag} is not used by the discrete-control algos (q-table, model-vi, dqn)")
        train_o.pop("envs", None)
        if args.env:
            train_o["env_id"] = args.env
    elif args.env:
        raise ValueError(f"--env is for --algo q-table | model-vi | dqn; {args.algo or 'ddpg/td3'} "
                         "trains FlightEnv tasks (use --aircraft and --manoeuvre)")
    overrides = {k: v for k, v in (("env", env), ("train", train_o)) if v}
    rerun_options = {k: getattr(args, a) for k, a in (("grpc_port", "port"), ("bind", "bind"),
                                                      ("web", "web")) if getattr(args, a, None) is not None}
    try:
        summary = train(config=args.config, run=args.run, resume=args.resume, overrides=overrides,
                        rerun=args.rerun, rerun_url=args.rerun_url, progress=not args.no_progress,
                        after_signal="ignore", rerun_options=rerun_options)
    except KeyboardInterrupt:  # a Ctrl-C before the run loop started
        _ignore_signals()
        raise
    if summary["interrupted"]:
        return 130 if summary["signal"] == signal.SIGINT else 0
    return 0
