"""The trim anchor: an actor that commands exactly hover when it is exactly on a still reference.

An MLP actor that sees only the present error holds a steady hover wherever its output equals
the hover command, and nothing in the training makes that point the reference: the shipped
general tracker, for one, settled 19 mm low with its output at exactly hover. An anchored
actor outputs

    action = tanh(z(obs) - z(anchor(obs)))

where z is the MLP before its output tanh and ``anchor(obs)`` is the observation of the aircraft
at its present attitude exactly on a still reference: every error and look-ahead vector zero,
every 6-D attitude error the identity, rotor speeds nominal, the previous action, the residual
base and the error integral zero. On the reference and at rest, the action is then exactly 0, the
hover command, so the hover the policy settles to is the reference itself. Away from it the
network is free; the anchor costs one more forward pass of the same network.

``anchor(obs) = obs * mask + fill``: :func:`anchor_spec` gives which elements are set to what,
from an env's observation layout, and is what a policy file stores under ``spec["anchor"]``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

# Observation blocks that are zero on a still reference (the previous action at hover).
ZERO_BLOCKS = ("pos_error", "vel_error", "lookahead", "rate_error", "prev_action", "action_history",
               "rotor_speed", "pos_integral", "pos_fine", "att_fine", "residual_base")
# Blocks of 6-D attitude errors (first two columns of R_ref^T R) that are the identity there.
IDENTITY_BLOCKS = ("att_error_6d", "att_lookahead")
KEPT_BLOCKS = ("attitude", "privileged")  # the actor never sees "privileged"


def anchor_spec(obs_layout: Sequence[Sequence[Any]]) -> dict:
    """``{"zero": [[start, end], ...], "one": [index, ...]}`` for an observation layout
    ([name, start, end] blocks): the ranges the anchor zeroes and the elements it then sets to 1.
    ValueError for a block it does not know."""
    zero, one = [], []
    for name, start, end in obs_layout:
        start, end = int(start), int(end)
        if name in ZERO_BLOCKS or name in IDENTITY_BLOCKS:
            zero.append([start, end])
        if name in IDENTITY_BLOCKS:
            one += [i for k in range(start, end, 6) for i in (k, k + 4)]
        elif name not in ZERO_BLOCKS and name not in KEPT_BLOCKS:
            raise ValueError(f"trim anchor: no still-reference value for observation block {name!r}")
    return {"zero": zero, "one": one}


def anchor_vectors(spec: Mapping[str, Any], obs_dim: int) -> tuple[np.ndarray, np.ndarray]:
    """(mask, fill), float32 (obs_dim,): ``anchor(obs) = obs * mask + fill``. ValueError for
    indices outside the observation."""
    mask, fill = np.ones(obs_dim, np.float32), np.zeros(obs_dim, np.float32)
    try:
        for start, end in spec["zero"]:
            if not 0 <= int(start) <= int(end) <= obs_dim:
                raise ValueError(f"range [{start}, {end}) outside the {obs_dim} observations")
            mask[int(start):int(end)] = 0.0
        for i in spec["one"]:
            if not 0 <= int(i) < obs_dim or mask[int(i)] != 0.0:
                raise ValueError(f"index {i} is not a zeroed observation element")
            fill[int(i)] = 1.0
    except (KeyError, TypeError) as e:
        raise ValueError(f"anchor spec {dict(spec)!r} is malformed ({type(e).__name__})") from None
    return mask, fill
