"""Weight averaging of policy files: one actor whose weights are the mean of several actors'.

Stochastic weight averaging (Izmailov et al., 2018; for RL, Nikishin et al., 2018): the actors
of the rounds late in one run sit around the same solution and wobble about it from round to
round with the last updates' noise; their mean is nearer its centre than any one of them. Average
the rounds of one run (`train.keep_policies` keeps them), not unrelated runs: two networks
trained apart have no common centre.

`average_policies(paths)` loads and checks every file (`load_policy`), refuses files whose
networks or interfaces differ, and returns the payload of the averaged policy file: the last
file's ``extra`` with ``actor = "average"``, ``averaged_from`` (the paths) and without ``eval``
(that evaluation is of another actor).
"""

from __future__ import annotations

import os
from collections.abc import Sequence

import torch

from flightrl.agents.policy_file import load_policy, payload

MAX_POLICIES = 256  # files one average may read
# What must agree for an average to mean anything: the network, and the interface.
_SAME_EXTRA = ("obs_layout", "aircraft", "env")


def average_policies(paths: Sequence[str | os.PathLike]) -> dict:
    """The payload (`policy_file.payload`) of the policy whose weights are the mean of the
    files'. ValueError naming the file for one that cannot be read, or whose spec (layer
    sizes, activation, anchor) or interface (observation layout, aircraft, env settings)
    differs from the first file's."""
    names = [os.fspath(p) for p in paths]
    if not 1 <= len(names) <= MAX_POLICIES:
        raise ValueError(f"average 1..{MAX_POLICIES} policy files, got {len(names)}")
    first = load_policy(names[0])
    total = {k: v.detach().double().clone() for k, v in first.module.state_dict().items()}
    last = first
    for name in names[1:]:
        pol = load_policy(name)
        if pol.spec != first.spec:
            raise ValueError(f"{name}: its network ({_network(pol.spec)}) differs from "
                             f"{names[0]}'s ({_network(first.spec)})")
        for key in _SAME_EXTRA:
            if pol.extra.get(key) != first.extra.get(key):
                raise ValueError(f"{name}: its {key} differs from {names[0]}'s: average the rounds "
                                 "of one run")
        for k, v in pol.module.state_dict().items():
            total[k] += v.detach().double()
        last = pol
    mean = {k: (v / len(names)).to(torch.float32) for k, v in total.items()}
    extra = {k: v for k, v in last.extra.items() if k != "eval"}
    extra.update(actor="average", averaged_from=names)
    return payload(first.spec, mean, extra)


def _network(spec: dict) -> str:
    """'49 -> 128x128 -> 4, relu, anchored': a spec in a few words."""
    hidden = "x".join(str(h) for h in spec["hidden"])
    return (f"{spec['obs_dim']} -> {hidden} -> {spec['act_dim']}, {spec['activation']}"
            + (", anchored" if spec.get("anchor") else ""))
