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

`RoundWindow` is the same average taken while a run trains: the actor's weights at its last
few evaluation rounds, and their mean (`train.average_rounds`).
"""

from __future__ import annotations

import os
from collections import deque
from collections.abc import Mapping, Sequence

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
    states, last = [first.module.state_dict()], first
    for name in names[1:]:
        pol = load_policy(name)
        if pol.spec != first.spec:
            raise ValueError(f"{name}: its network ({_network(pol.spec)}) differs from "
                             f"{names[0]}'s ({_network(first.spec)})")
        for key in _SAME_EXTRA:
            if pol.extra.get(key) != first.extra.get(key):
                raise ValueError(f"{name}: its {key} differs from {names[0]}'s: average the rounds "
                                 "of one run")
        states.append(pol.module.state_dict())
        last = pol
    mean = mean_weights(states)
    extra = {k: v for k, v in last.extra.items() if k != "eval"}
    extra.update(actor="average", averaged_from=names)
    return payload(first.spec, mean, extra)


def mean_weights(states: Sequence[Mapping[str, torch.Tensor]]) -> dict[str, torch.Tensor]:
    """The element-wise mean of state dicts with the same keys and shapes, summed in float64
    and returned in float32."""
    total = {k: v.detach().double().clone() for k, v in states[0].items()}
    for state in states[1:]:
        for k, v in state.items():
            total[k] += v.detach().double()
    return {k: (v / len(states)).to(torch.float32) for k, v in total.items()}


class RoundWindow:
    """The actor's weights at up to `rounds` recent evaluation rounds, and their mean.

    From its first round at the bar on, a trainer `add`s the target actor's weights at every
    round and flies their `mean()` in that round: the average settles where the rounds wobble
    around, as `average_policies` does after the run.
    `state()` and `load()` carry the window over a checkpoint."""

    def __init__(self, rounds: int) -> None:
        if not 1 <= rounds <= MAX_POLICIES:
            raise ValueError(f"rounds must be in 1..{MAX_POLICIES}, got {rounds}")
        self.rounds = rounds
        self._weights: deque[dict[str, torch.Tensor]] = deque(maxlen=rounds)

    @property
    def started(self) -> bool:
        return bool(self._weights)

    def __len__(self) -> int:
        return len(self._weights)

    def add(self, weights: Mapping[str, torch.Tensor]) -> None:
        """Append a round's weights (copied); the oldest drops out past `rounds`."""
        self._weights.append({k: v.detach().clone() for k, v in weights.items()})

    def mean(self) -> dict[str, torch.Tensor]:
        if not self._weights:
            raise ValueError("the window is empty: add a round first")
        return mean_weights(list(self._weights))

    def state(self) -> list[dict[str, torch.Tensor]]:
        return list(self._weights)

    def load(self, state: Sequence[Mapping[str, torch.Tensor]],
             like: Mapping[str, torch.Tensor]) -> None:
        """Restore `state()`; ValueError unless it is a list of at most `rounds` state dicts
        with the keys and shapes of `like` (the actor's own)."""
        if not isinstance(state, (list, tuple)) or len(state) > self.rounds:
            raise ValueError(f"the averaging window must be a list of at most {self.rounds} "
                             f"state dicts, got {type(state).__name__}"
                             f"{f' of {len(state)}' if isinstance(state, (list, tuple)) else ''}")
        shapes = {k: tuple(v.shape) for k, v in like.items()}
        for weights in state:
            if not isinstance(weights, Mapping) or set(weights) != set(shapes) or any(
                    not isinstance(v, torch.Tensor) or tuple(v.shape) != shapes[k]
                    for k, v in weights.items()):
                raise ValueError("the averaging window holds weights of another network")
        self._weights = deque(({k: v.detach().clone() for k, v in w.items()} for w in state),
                              maxlen=self.rounds)


def _network(spec: dict) -> str:
    """'49 -> 128x128 -> 4, relu, anchored': a spec in a few words."""
    hidden = "x".join(str(h) for h in spec["hidden"])
    return (f"{spec['obs_dim']} -> {hidden} -> {spec['act_dim']}, {spec['activation']}"
            + (", anchored" if spec.get("anchor") else ""))
