"""The TD3 / DDPG losses written plainly, with autograd: the maths in one place.

`DDPG.update` computes the gradients of exactly these losses with the hand-written backward pass
of `flightrl.agents.networks` (faster for 64x64 networks on a CPU); the tests hold the two to the
same gradients. Read this file to see what is optimised; read `ddpg.py` for how it is done fast.

Shapes: B samples, N critics. `critic(obs, action)` returns Q of shape (N, B).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F


def td_target(critic_target, actor_target, reward: torch.Tensor, next_obs: torch.Tensor,
              discount: torch.Tensor, noise: torch.Tensor | None = None,
              q_max: float | None = None, members: torch.Tensor | None = None) -> torch.Tensor:
    """y = r + discount * min_i Q'_i(s', a'), a' = clip(pi'(s') + noise, -1, 1).

    `discount` is gamma^k (1 - terminated), so a crash does not bootstrap and a time limit does;
    `noise` is TD3's clipped target-smoothing noise (None = DDPG); `q_max` caps min Q';
    `members` picks the critics the min runs over (an ensemble's random pair; None = all)."""
    with torch.no_grad():
        action = actor_target(next_obs)
        if noise is not None:
            action = (action + noise).clamp(-1.0, 1.0)
        q_next = critic_target(next_obs, action)  # (N, B)
        if members is not None:
            q_next = q_next[members]
        q_next = q_next.amin(0)  # clipped double Q
        if q_max is not None and q_max < math.inf:
            q_next = q_next.clamp(max=q_max)
        return reward + discount * q_next


def critic_loss(critic, obs: torch.Tensor, action: torch.Tensor, y: torch.Tensor,
                loss: str = "mse", huber_delta: float = 1.0,
                weights: torch.Tensor | None = None) -> torch.Tensor:
    """Each critic regressed on the same target: sum over critics, mean over the batch
    (importance-weighted with prioritised replay)."""
    q = critic(obs, action)  # (N, B)
    if loss == "mse":
        per_sample = (q - y).square().sum(0)
    else:
        per_sample = F.huber_loss(q, y.expand_as(q), reduction="none", delta=huber_delta).sum(0)
    return (per_sample * (weights if weights is not None else 1.0)).mean()


def actor_loss(actor, critic, obs: torch.Tensor, next_obs: torch.Tensor, n_critics: int,
               caps_temporal: float = 0.0, caps_spatial: float = 0.0,
               caps_eps: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """-Q_1(s, pi(s)) (or the ensemble mean for more than two critics), plus CAPS smoothness:
    caps_temporal |pi(s) - pi(s')|^2 + caps_spatial |pi(s) - pi(s + eps)|^2.

    Returns (the loss that is minimised, its -Q part)."""
    action = actor(obs)
    members = slice(0, 1) if n_critics <= 2 else None
    q_part = -critic(obs, action, members).mean()
    total = q_part
    if caps_temporal:
        total = total + caps_temporal * (action - actor(next_obs)).square().sum(-1).mean()
    if caps_spatial:
        total = total + caps_spatial * (action - actor(obs + caps_eps)).square().sum(-1).mean()
    return total, q_part
