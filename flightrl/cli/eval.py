"""`flightrl eval`: fly a policy or a classical controller over seeded episodes and score them.

    flightrl eval (--policy CKPT | --controller pid)
                  (--manoeuvre SPEC | --trajectory FILE.csv | --suite standard) ...

The protocol is `flightrl.evaluation.runner`'s; the outputs (eval.json, summary.md, flight logs,
recordings) are described in `flightrl.evaluation.report`. A discrete-control policy (q-table,
model-vi, dqn) flies the env it was trained on, through `flightrl.training.discrete`.
"""

from __future__ import annotations

import argparse
import shlex
import time
from pathlib import Path

from flightrl.cli.common import CliError, add_rerun_args
from flightrl.evaluation.agent import resolve_agent
from flightrl.evaluation.parallel import resolve_backend
from flightrl.evaluation.report import (
    format_record,
    format_summary,
    new_result,
    position_defined_summary,
    write_outputs,
)
from flightrl.evaluation.runner import (
    DEFAULT_EPISODES,
    DEFAULT_LEAD_IN_S,
    DEFAULT_SUITE_EPISODES,
    EVAL_INIT,
    MAX_EPISODES,
    check_episodes,
    check_seed,
    check_workers,
    entry_id,
    evaluate,
    init_bounds,
    parse_init,
    run_suite,
)
from flightrl.evaluation.suites import SUITE_AIRCRAFT, SUITES

_EPILOG = "\n\n".join(
    f"{name} suite (--suite {name}, aircraft {SUITE_AIRCRAFT[name]}; --only takes id prefixes):\n"
    + "\n".join(f"  {e.id:4s} {e.label:42s} {e.spec}"
                + ("" if e.wind == "calm" else f"  wind {e.wind}") for e in entries)
    for name, entries in SUITES.items()) + """

examples:
  flightrl eval --controller pid --suite standard
  flightrl eval --controller pid --suite rc-heli --only H0,H5
  flightrl eval --controller pid --manoeuvre figure-eight:amplitude=2,period=8 --episodes 10
  flightrl eval --policy logs/train/run1/policy.pt --trajectory my_path.csv --rerun save
"""


def _command_line(args: argparse.Namespace, episodes: int, out: Path) -> str:
    parts = ["flightrl", "eval"]
    parts += ["--policy", args.policy] if args.policy else ["--controller", args.controller]
    if args.suite:
        parts += ["--suite", args.suite] + (["--only", args.only] if args.only else [])
    elif args.trajectory:
        parts += ["--trajectory", args.trajectory]
    else:
        parts += ["--manoeuvre", args.manoeuvre]
    parts += ["--aircraft", args.aircraft, "--episodes", str(episodes), "--seed", str(args.seed)]
    if args.wind is not None:
        parts += ["--wind", args.wind]
    if args.init:
        parts += ["--init", args.init]
    parts += ["--lead-in", f"{args.lead_in:g}", "--out", str(out)]
    if args.origin_agl is not None:
        parts += ["--origin-agl", f"{args.origin_agl:g}"]
    if args.rerun != "off":
        parts += ["--rerun", args.rerun]
    if args.workers > 1:
        parts += ["--workers", str(args.workers), "--backend", args.backend]
        parts += ["--address", args.address] if args.address else []
    return shlex.join(parts)


def _discrete(args: argparse.Namespace, episodes: int) -> int | None:
    """Evaluate a discrete-control policy file (its own env); None if it is not one."""
    from flightrl.agents.discrete_policy import is_discrete_policy
    from flightrl.evaluation.discrete import eval_cli

    if not is_discrete_policy(args.policy):
        return None
    if args.manoeuvre or args.trajectory or args.suite:
        raise CliError(f"{args.policy} is a discrete-control policy: it flies the env it was "
                       "trained on; leave out --manoeuvre, --trajectory and --suite")
    out = Path(args.out) if args.out else Path("logs") / "eval" / f"{Path(args.policy).stem}_discrete"
    return eval_cli(args.policy, episodes, args.seed, out)


def _cmd_eval(args: argparse.Namespace) -> int:
    if args.episodes is not None:
        check_episodes(args.episodes, "--episodes")
    check_seed(args.seed, "--seed")
    agent = None
    if args.policy and Path(args.policy).is_file():  # read once, here
        try:
            agent = resolve_agent(Path(args.policy))
        except ValueError:  # not a continuous-action policy: a discrete-control one?
            if Path(args.policy).suffix == ".toml":  # a switcher file's own error
                raise
            rc = _discrete(args, args.episodes or DEFAULT_EPISODES)
            if rc is None:
                raise
            return rc
    if not (args.manoeuvre or args.trajectory or args.suite):
        raise CliError("one of --manoeuvre, --trajectory or --suite is required")
    if agent is None:
        agent = resolve_agent(Path(args.policy) if args.policy else args.controller)
    if args.trajectory:
        trajectory = Path(args.trajectory)
        if trajectory.is_dir():
            raise IsADirectoryError(f"{trajectory}: is a directory, not a trajectory file (.csv)")
        if not trajectory.is_file():
            raise FileNotFoundError(f"{trajectory}: no such trajectory file")
    if args.aircraft is None:  # the policy's own aircraft, else the suite's, else the quadrotor
        args.aircraft = agent.aircraft() or SUITE_AIRCRAFT.get(args.suite or "") or "quadrotor"
    if args.only is not None and not args.suite:
        raise CliError("--only needs --suite")
    if args.only is not None and not any(p.strip() for p in args.only.split(",")):
        raise CliError(f"--only {args.only!r} names no suite id; give id prefixes, e.g. --only Q0,Q2 "
                       "(see: flightrl eval --help)")
    if args.episodes is None:
        episodes = DEFAULT_SUITE_EPISODES if args.suite else DEFAULT_EPISODES
    else:
        episodes = args.episodes
    check_workers(args.workers, args.address, args.backend)
    if args.workers > 1:
        resolve_backend(args.backend, args.address)  # Ray missing: fail before any work
    par = {"workers": args.workers, "address": args.address, "backend": args.backend}
    init = parse_init(args.init) if args.init else None
    agent_name = Path(args.policy).stem if args.policy else args.controller
    target = args.suite or (Path(args.trajectory) if args.trajectory else args.manoeuvre)
    out = Path(args.out) if args.out else Path("logs") / "eval" / f"{agent_name}_{args.suite or entry_id(target)}"
    rerun = None
    if args.rerun != "off":
        rerun = {"mode": args.rerun, "url": args.rerun_url, "grpc_port": args.port,
                 "bind": args.bind, "web": args.web}
        if args.rerun == "save":
            rerun["directory"] = out / "rerun"
    command = _command_line(args, episodes, out)
    only = args.only.split(",") if args.only else None
    if args.origin_agl is not None:  # a reference below the ground is refused by the env
        par["env_overrides"] = {"origin_agl": args.origin_agl}
    if args.suite:
        result = run_suite(agent, args.suite, episodes, args.seed, args.aircraft, args.wind,
                           lead_in_s=args.lead_in, out_dir=out, rerun=rerun, only=only,
                           init=init, progress=True, command=command, **par)
    else:
        result = new_result(command, args.aircraft, episodes, args.seed, args.lead_in,
                            init_bounds(init), args.wind, {}, None)
        t0 = time.perf_counter()
        spec = Path(args.trajectory) if args.trajectory else args.manoeuvre
        rec = evaluate(agent, spec, episodes, args.seed, args.aircraft, args.wind or "calm",
                       lead_in_s=args.lead_in, out_dir=out, rerun=rerun, init=init,
                       progress=True, **par)
        result["agent"] = rec.pop("agent")
        result["manoeuvres"][rec["id"]] = rec
        result["wall_s"] = time.perf_counter() - t0
        result["position_defined"] = position_defined_summary(result)
        write_outputs(result, out)
        print(format_record(rec))
        print()
    print(format_summary(result))
    print(f"\n{sum(len(r.get('episodes', ())) for r in result['manoeuvres'].values())} episodes "
          f"in {result['wall_s']:.1f} s; results: {out / 'eval.json'}, flight logs: {out / 'flights'}")
    print(f"figures: flightrl plot {out}")
    return 0


def register_cli(subparsers: argparse._SubParsersAction) -> None:
    """Add the `eval` subcommand."""
    p = subparsers.add_parser(
        "eval", help="evaluate a policy or controller over seeded episodes (tables + eval.json)",
        description="Fly a trained policy or a classical controller over seeded episodes of a\n"
                    "manoeuvre, a CSV trajectory or the standard suite, and report tracking\n"
                    "metrics (mean, 95% CI, worst, success). Episode i uses seed SEED+i for its\n"
                    "initial offset and its wind; a hover lead-in precedes the reference and is\n"
                    "excluded from the metrics. Writes OUT/eval.json, OUT/summary.md, a flight\n"
                    "log per episode in OUT/flights/ and, with --rerun save, OUT/rerun/*.rrd.",
        epilog=_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    who = p.add_mutually_exclusive_group(required=True)
    who.add_argument("--policy", metavar="CKPT", help="trained policy file (policy.pt), or a "
                     "switcher file (.toml) naming one policy per airshow piece")
    who.add_argument("--controller", metavar="NAME", help="classical controller, e.g. pid")
    what = p.add_mutually_exclusive_group()  # one is required, except for discrete-control policies
    what.add_argument("--manoeuvre", metavar="SPEC",
                      help="manoeuvre spec, e.g. figure-eight:amplitude=2,period=8 "
                           "(see `flightrl manoeuvres`)")
    what.add_argument("--trajectory", metavar="FILE.csv", help="trajectory CSV file to track")
    what.add_argument("--suite", choices=sorted(SUITES), help="a scripted suite (listed below)")
    p.add_argument("--only", metavar="IDS", default=None,
                   help="with --suite: comma-separated id prefixes to run, e.g. Q0,Q2")
    p.add_argument("--aircraft", default=None,
                   help="aircraft name (default: the policy's own, else the suite's, else "
                        "quadrotor)")
    p.add_argument("--episodes", type=int, default=None,
                   help=f"episodes per manoeuvre, 1..{MAX_EPISODES} (default "
                        f"{DEFAULT_SUITE_EPISODES} for a suite, {DEFAULT_EPISODES} otherwise)")
    p.add_argument("--seed", type=int, default=0,
                   help="first episode seed, >= 0 (default %(default)s)")
    p.add_argument("--wind", default=None, metavar="SPEC",
                   help="wind spec, e.g. steady:speed=3+dryden:w20=25 (default calm; with "
                        "--suite it replaces the calm entries' wind only)")
    p.add_argument("--init", default=None, metavar="K=V,...",
                   help="initial-offset bounds, e.g. pos=1,att=15 (pos m, att deg, vel m/s, "
                        "rates rad/s; default " + ",".join(f"{k}={v:g}" for k, v in EVAL_INIT.items()) + ")")
    p.add_argument("--lead-in", type=float, default=DEFAULT_LEAD_IN_S, metavar="S",
                   help="hover lead-in before the reference, s, excluded from metrics "
                        "(default %(default)s)")
    p.add_argument("--origin-agl", type=float, default=None, metavar="M",
                   help="start height above the (flat) ground, m (default: the aircraft's, e.g. "
                        "2 for the quadrotor); raise it for a reference that descends below "
                        "its start")
    p.add_argument("--out", default=None, metavar="DIR",
                   help="output directory (default logs/eval/<agent>_<manoeuvre or suite>)")
    p.add_argument("--workers", type=int, default=1, metavar="N",
                   help="fly episodes on N parallel workers: Ray tasks, or local processes "
                        "without Ray; same metrics as serial (default %(default)s: serial)")
    p.add_argument("--address", default=None, metavar="ADDR",
                   help="with --workers: join this Ray cluster (e.g. auto, ray://head:10001) "
                        "instead of starting a local Ray instance")
    p.add_argument("--backend", choices=["auto", "ray", "processes"], default="auto",
                   help="with --workers: Ray tasks or local processes; auto = Ray when "
                        "installed (default %(default)s)")
    add_rerun_args(p)
    p.set_defaults(func=_cmd_eval)
