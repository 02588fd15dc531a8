"""DQN with its embellishments, CleanRL style: one file, hyperparameters in one dataclass.

Target, with k rewards summed by the replay buffer (k = 1 unless n_step > 1):

    a* = argmax_a sum_i Q_i(s', a)     (double DQN: the online networks pick the action)
    a* = argmax_a sum_i Q'_i(s', a)    (plain DQN: the target networks do)
    y  = r + gamma^k (1 - terminated) min_i Q'_i(s', a*)

With one network this is DQN (Mnih et al. 2015) or double DQN (van Hasselt et al. 2016); with
N > 1 networks the target is their minimum (a pessimistic ensemble, as clipped double Q) and
the controller is the sum-argmax: argmax_a sum_i Q_i(s, a). A time-out never zeroes the
bootstrap: the replay buffer stores `terminated` only.

Options: the replay buffer (uniform or prioritised, `flightrl.agents.replay`); the delayed
target by Polyak averaging (`target_update="polyak"`, tau) or a periodic copy ("copy", every
`target_every` updates); Huber or MSE loss; epsilon-greedy exploration with a linear decay.
The N networks run as one batched matmul per layer (`EnsembleLinear` from networks.py).
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from flightrl import atomic
from flightrl.agents.ddpg import UpdateSchedule, _adam, polyak_
from flightrl.agents.networks import ACTIVATIONS, EnsembleLinear
from flightrl.agents.qtable import linear_epsilon
from flightrl.agents.replay import Batch, ReplayBuffer

DQN_POLICY_FORMAT = "flightrl-dqn-policy-v1"


@dataclass
class DQNConfig:
    """All DQN hyperparameters. Steps are env decisions."""

    hidden: tuple[int, ...] = (64, 64)
    activation: str = "relu"
    n_qnets: int = 1  # N Q-networks: min target, sum-argmax controller
    lr: float = 1e-3
    batch_size: int = 128
    gamma: float = 0.98
    loss: str = "huber"  # huber | mse
    huber_delta: float = 1.0
    max_grad_norm: float | None = 10.0
    double: bool = True  # online argmax, target value
    target_update: str = "polyak"  # polyak | copy
    tau: float = 0.005  # polyak: phi' <- (1 - tau) phi' + tau phi, every update
    target_every: int = 500  # copy: every this many updates
    gradient_steps: float = 1.0  # updates per env step
    learning_starts: int = 1_000  # uniform random actions and no updates before this step
    eps_init: float = 1.0
    eps_final: float = 0.05
    eps_steps: int = 20_000
    buffer_size: int = 100_000
    n_step: int = 1
    prioritized: bool = False
    per_alpha: float = 0.6
    per_beta0: float = 0.4
    per_beta_steps: int = 100_000
    per_eps: float = 1e-6

    def __post_init__(self) -> None:
        self.hidden = tuple(int(h) for h in self.hidden)
        checks = [
            (len(self.hidden) >= 1 and all(h > 0 for h in self.hidden), "hidden must be >= 1 positive sizes"),
            (self.activation in ACTIVATIONS, f"activation must be one of {sorted(ACTIVATIONS)}"),
            (self.n_qnets >= 1, "n_qnets must be >= 1"),
            (self.lr > 0 and self.batch_size >= 1, "need lr > 0 and batch_size >= 1"),
            (0.0 <= self.gamma < 1.0, "gamma must be in [0, 1)"),
            (self.loss in ("huber", "mse"), "loss must be 'huber' or 'mse'"),
            (self.huber_delta > 0, "huber_delta must be > 0"),
            (self.max_grad_norm is None or self.max_grad_norm > 0, "max_grad_norm must be > 0 or None"),
            (self.target_update in ("polyak", "copy"), "target_update must be 'polyak' or 'copy'"),
            (0.0 < self.tau <= 1.0, "tau must be in (0, 1]"),
            (self.target_every >= 1, "target_every must be >= 1"),
            (self.gradient_steps > 0, "gradient_steps must be > 0"),
            (self.learning_starts >= 0, "learning_starts must be >= 0"),
            (0 <= self.eps_final <= 1 and 0 <= self.eps_init <= 1, "eps_init and eps_final must be in [0, 1]"),
            (self.eps_steps >= 1, "eps_steps must be >= 1"),
            (self.buffer_size >= self.batch_size, "buffer_size must be >= batch_size"),
            (self.n_step >= 1, "n_step must be >= 1"),
            (self.per_alpha >= 0 and 0 <= self.per_beta0 <= 1 and self.per_eps > 0 and self.per_beta_steps >= 1,
             "need per_alpha >= 0, per_beta0 in [0, 1], per_eps > 0, per_beta_steps >= 1"),
        ]
        for ok, msg in checks:
            if not ok:
                raise ValueError(f"DQNConfig: {msg}")


class QNets(nn.Module):
    """N Q-networks obs -> Q(obs, .) for every action, evaluated together: (N, B, n_actions)."""

    def __init__(self, obs_dim: int, n_actions: int, hidden: tuple[int, ...], activation: str, n: int):
        super().__init__()
        sizes = (obs_dim, *hidden)
        layers: list[nn.Module] = []
        for a, b in zip(sizes[:-1], sizes[1:], strict=True):
            layers += [EnsembleLinear(n, a, b), ACTIVATIONS[activation]()]
        layers.append(EnsembleLinear(n, sizes[-1], n_actions))
        self.net = nn.Sequential(*layers)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.net(obs)


class DQN(UpdateSchedule):
    """DQN agent: acting, targets, updates, checkpoints and policy export."""

    def __init__(self, obs_dim: int, n_actions: int, cfg: DQNConfig | None = None, seed: int = 0,
                 device: str = "cpu"):
        self.cfg = c = cfg or DQNConfig()
        self.obs_dim, self.n_actions = int(obs_dim), int(n_actions)
        self.device = torch.device(device)
        torch.manual_seed(seed)
        self.q = QNets(obs_dim, n_actions, c.hidden, c.activation, c.n_qnets).to(self.device)
        self.q_target = QNets(obs_dim, n_actions, c.hidden, c.activation, c.n_qnets).to(self.device)
        self.q_target.load_state_dict(self.q.state_dict())
        self.q_target.requires_grad_(False)
        self.opt = _adam(self.q.parameters(), c.lr)
        self.explore_rng = np.random.default_rng(seed)
        self.sample_rng = np.random.default_rng(seed + 1)
        self.n_updates = 0
        self.env_step = 0
        self._sched_updates = 0
        self.last_td_abs: torch.Tensor | None = None

    # --- acting --------------------------------------------------------------------------------
    def epsilon(self, step: int | None = None) -> float:
        step = self.env_step if step is None else step
        if step < self.cfg.learning_starts:
            return 1.0
        c = self.cfg
        return linear_epsilon(step - c.learning_starts, c.eps_init, c.eps_final, c.eps_steps)

    @torch.no_grad()
    def greedy(self, obs: np.ndarray) -> np.ndarray | int:
        """The sum-argmax controller: argmax_a sum_i Q_i(obs, a); int for one observation."""
        o = np.asarray(obs, np.float32)
        x = torch.from_numpy(o.reshape(-1, self.obs_dim)).to(self.device)
        a = self.q(x).sum(0).argmax(-1).cpu().numpy()
        return int(a[0]) if o.ndim == 1 else a

    def explore(self, obs: np.ndarray, step: int) -> int:
        """Epsilon-greedy action for one observation at env `step` (uniform before learning_starts)."""
        self.env_step = step
        if self.explore_rng.random() < self.epsilon(step):
            return int(self.explore_rng.integers(self.n_actions))
        return self.greedy(obs)

    # --- learning ------------------------------------------------------------------------------
    def make_buffer(self, capacity: int | None = None) -> ReplayBuffer:
        """The shared replay buffer; actions are stored as one float (the index)."""
        c = self.cfg
        return ReplayBuffer(self.obs_dim, 1, capacity or c.buffer_size, n_step=c.n_step, gamma=c.gamma,
                            prioritized=c.prioritized, alpha=c.per_alpha, beta0=c.per_beta0,
                            beta_steps=c.per_beta_steps, eps=c.per_eps, device=self.device)

    @torch.no_grad()
    def target(self, reward: torch.Tensor, next_obs: torch.Tensor, discount: torch.Tensor) -> torch.Tensor:
        """y = r + discount * min_i Q'_i(s', a*); a* from the online (double) or target nets."""
        q_next = self.q_target(next_obs)  # (N, B, A)
        chooser = self.q(next_obs) if self.cfg.double else q_next
        a_star = chooser.sum(0).argmax(-1)  # (B,)
        idx = a_star.view(1, -1, 1).expand(q_next.shape[0], -1, 1)
        value = q_next.gather(-1, idx).squeeze(-1).amin(0)  # (B,)
        return reward + discount * value

    def update(self, batch: Batch) -> dict[str, torch.Tensor]:
        """One gradient step on every Q-network, then the target update."""
        c = self.cfg
        y = self.target(batch.reward, batch.next_obs, batch.discount)
        action = batch.action.reshape(-1).long()
        q_all = self.q(batch.obs)  # (N, B, A)
        idx = action.view(1, -1, 1).expand(q_all.shape[0], -1, 1)
        q = q_all.gather(-1, idx).squeeze(-1)  # (N, B)
        yy = y.expand_as(q)
        if c.loss == "huber":
            per = F.huber_loss(q, yy, reduction="none", delta=c.huber_delta).sum(0)
        else:
            per = (q - yy).square().sum(0)
        loss = per.mean() if batch.weights is None else (per * batch.weights).mean()
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        if c.max_grad_norm is not None:
            nn.utils.clip_grad_norm_(self.q.parameters(), c.max_grad_norm, foreach=True)
        self.opt.step()
        self.n_updates += 1
        if c.target_update == "polyak":
            polyak_(self.q_target, self.q, c.tau)
        elif self.n_updates % c.target_every == 0:
            self.q_target.load_state_dict(self.q.state_dict())
        td = (q - yy).detach()
        self.last_td_abs = td.abs().mean(0)
        return {"loss": loss.detach(), "q_mean": q.detach().mean(), "td_abs": self.last_td_abs.mean()}

    # --- checkpoints and export ----------------------------------------------------------------
    def state_dict(self) -> dict:
        """Networks, target, optimiser, RNG states and counters (weights_only-loadable)."""
        return {"config": dataclasses.asdict(self.cfg), "obs_dim": self.obs_dim,
                "n_actions": self.n_actions, "q": self.q.state_dict(),
                "q_target": self.q_target.state_dict(), "opt": self.opt.state_dict(),
                "explore_rng": self.explore_rng.bit_generator.state,
                "sample_rng": self.sample_rng.bit_generator.state, "n_updates": self.n_updates,
                "env_step": self.env_step, "sched_updates": self._sched_updates}

    def load_state_dict(self, state: dict) -> None:
        saved = state["config"]
        for key in ("hidden", "activation", "n_qnets"):
            mine = getattr(self.cfg, key)
            if (tuple(saved[key]) if key == "hidden" else saved[key]) != mine:
                raise ValueError(f"checkpoint has {key}={saved[key]!r}, this agent {mine!r}")
        if (state["obs_dim"], state["n_actions"]) != (self.obs_dim, self.n_actions):
            raise ValueError(f"checkpoint has obs_dim/n_actions {(state['obs_dim'], state['n_actions'])}, "
                             f"this agent {(self.obs_dim, self.n_actions)}")
        self.q.load_state_dict(state["q"])
        self.q_target.load_state_dict(state["q_target"])
        self.opt.load_state_dict(state["opt"])
        self.explore_rng.bit_generator.state = state["explore_rng"]
        self.sample_rng.bit_generator.state = state["sample_rng"]
        self.n_updates, self.env_step = int(state["n_updates"]), int(state["env_step"])
        self._sched_updates = int(state["sched_updates"])

    def spec(self) -> dict:
        c = self.cfg
        return {"obs_dim": self.obs_dim, "n_actions": self.n_actions, "hidden": list(c.hidden),
                "activation": c.activation, "n_qnets": c.n_qnets}

    def save_policy(self, path: str | os.PathLike, extra: dict | None = None) -> None:
        """A small policy file (online Q-networks + spec + `extra`), written atomically."""
        payload = {"format": DQN_POLICY_FORMAT, "spec": self.spec(),
                   "state_dict": {k: v.detach().cpu().clone() for k, v in self.q.state_dict().items()},
                   "extra": extra or {}}
        atomic.torch_save(payload, path)


class DQNPolicy:
    """A loaded DQN controller: `policy(obs) -> action index` (sum-argmax, deterministic)."""

    def __init__(self, q: QNets, spec: dict, extra: dict):
        self.q, self.spec, self.extra = q.eval(), spec, extra

    @torch.no_grad()
    def __call__(self, obs) -> int:
        x = torch.as_tensor(np.asarray(obs, np.float32).reshape(1, -1))
        if x.shape[1] != self.spec["obs_dim"]:
            raise ValueError(f"observation has {x.shape[1]} elements, the policy takes {self.spec['obs_dim']}")
        return int(self.q(x).sum(0).argmax(-1)[0])


def load_dqn_policy(path: str | os.PathLike) -> DQNPolicy:
    """Load a file from `DQN.save_policy` (torch.load with weights_only=True)."""
    path = os.fspath(path)
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise FileNotFoundError(f"{path}: no such policy file") from None
    except Exception as e:
        raise ValueError(f"{path}: cannot load policy: {e}") from None
    if not isinstance(payload, dict) or payload.get("format") != DQN_POLICY_FORMAT:
        raise ValueError(f"{path}: not a flightrl DQN policy file")
    try:
        s = payload["spec"]
        q = QNets(int(s["obs_dim"]), int(s["n_actions"]), tuple(s["hidden"]), s["activation"], int(s["n_qnets"]))
        q.load_state_dict(payload["state_dict"])
    except (KeyError, TypeError, ValueError, RuntimeError) as e:
        raise ValueError(f"{path}: malformed DQN policy file ({type(e).__name__})") from None
    return DQNPolicy(q, s, payload.get("extra", {}))
