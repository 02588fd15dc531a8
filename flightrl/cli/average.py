"""`flightrl average POLICY.pt POLICY.pt ... --out OUT.pt`: one policy file whose actor's weights
are the mean of the files' (stochastic weight averaging, `flightrl.agents.weight_average`).

Average the kept rounds of one run (`train.keep_policies`), e.g.
``flightrl average logs/RUN/rounds/policy-{175000,200000,225000,250000,275000,300000}-target.pt
--out logs/RUN/policy_average.pt``. An existing --out is refused unless --force.
"""

from __future__ import annotations

import argparse
from pathlib import Path


def _cmd_average(args: argparse.Namespace) -> int:
    from flightrl import atomic
    from flightrl.agents.weight_average import average_policies

    if not args.out.strip():
        raise ValueError("--out is empty: name the policy file to write, e.g. --out average.pt")
    out = Path(args.out)
    if out.exists() and not args.force:
        raise ValueError(f"--out {out} exists: another name, or --force to replace it")
    data = average_policies(args.policies)
    atomic.torch_save(data, out)
    print(f"{out}: the mean of {len(args.policies)} actors")
    return 0


def register_cli(sub: argparse._SubParsersAction) -> None:
    """Add the `average` subcommand to the `flightrl` subparsers."""
    p = sub.add_parser(
        "average", help="one policy whose weights are the mean of several (weight averaging)",
        description="Write a policy file whose actor's weights are the mean of the given policy "
                    "files' (stochastic weight averaging). The files must share the network and "
                    "the interface: average the kept rounds of one run (train.keep_policies), "
                    "late in it.")
    p.add_argument("policies", nargs="+", metavar="POLICY.pt", help="the policy files to average")
    p.add_argument("--out", required=True, metavar="OUT.pt", help="the averaged policy file")
    p.add_argument("--force", action="store_true", help="replace --out if it exists")
    p.set_defaults(func=_cmd_average)
