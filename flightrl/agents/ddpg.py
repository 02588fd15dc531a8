"""DDPG / TD3 (and critic ensembles) in one file, CleanRL style.

Target, with k rewards summed by the replay buffer (k = 1 unless n_step > 1):

    y = r + gamma^k (1 - terminated) * min_i Q'_i(s', clip(pi'(s') + clip(eps, -c, c), -1, 1))

A time-out (truncation) never zeroes the bootstrap: the buffer stores only ``terminated``.

Critics: ``n_critics = 1`` is DDPG; 2 is TD3's clipped double Q (the actor ascends Q_1);
N > 2 is an ensemble whose target takes the min over a random pair of target critics
(``ensemble_target="pair"``, as REDQ) or over all of them (``"all"``), and whose actor ascends the
mean of the N critics. All critics run as one batched matmul per layer.

Typical use (the trainer owns the env loop)::

    agent = DDPG(obs_dim, act_dim, preset("td3"), seed=0)
    buffer = agent.make_buffer(capacity=1_000_000, n_envs=n_envs)
    for step ...:
        action = agent.explore(obs, global_step)          # uniform before learning_starts
        ... env.step, buffer.add(obs, action, r, real_next_obs, terminated, truncated)
        metrics = agent.train_step(buffer, global_step)   # runs gradient_steps per env step
    agent.save_policy("policy.pt"); policy = load_policy("policy.pt")   # flightrl.agents.policy_file
"""

from __future__ import annotations

import copy
import dataclasses
import math
import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from flightrl import atomic
from flightrl.agents.networks import (
    ACTIVATIONS,
    Critics,
    backward,
    forward_saving,
    make_actor,
    mlp_forward,
)
from flightrl.agents.noise import GaussianNoise, OUNoise, sigma_at
from flightrl.agents.optim import FastAdam, clip_grad_norm_
from flightrl.agents.policy_file import POLICY_FORMAT, Policy, load_policy, payload
from flightrl.agents.replay import Batch, ReplayBuffer

__all__ = ["DDPG", "DDPGConfig", "POLICY_FORMAT", "Policy", "load_policy", "polyak_", "preset"]


# --- configuration -----------------------------------------------------------------------------
@dataclass
class DDPGConfig:
    """All hyperparameters; defaults are TD3's (Fujimoto et al. 2018). Steps = env transitions."""

    # networks
    hidden: tuple[int, ...] = (256, 256)
    critic_hidden: tuple[int, ...] = ()  # the critics' hidden sizes; () = the same as `hidden`
    activation: str = "relu"  # relu | tanh | elu | silu
    # The actor commands exactly hover on a still reference: tanh(z(obs) - z(anchor(obs)))
    # (flightrl.agents.anchor), so a hover settles on the reference, not a few cm off it.
    trim_anchor: bool = False
    critic_layer_norm: bool = False  # LayerNorm after each hidden critic layer
    critic_norm_layers: int = 0  # with critic_layer_norm: only the first this many (0 = all)
    n_critics: int = 2  # 1 = DDPG, 2 = clipped double Q, > 2 = ensemble
    ensemble_target: str = "pair"  # n_critics > 2: min over a random "pair" or over "all"
    # optimisation
    actor_lr: float = 3e-4
    critic_lr: float = 3e-4
    # Both learning rates fall linearly to `lr_final_scale` x their value between env steps
    # `lr_decay_start` and `lr_decay_start + lr_decay_steps` (0 = constant rates): big steps
    # while learning to fly, small ones to settle on a precise policy.
    lr_final_scale: float = 1.0
    lr_decay_start: int = 0
    lr_decay_steps: int = 0
    batch_size: int = 256
    # From env step `late_batch_from` on, each update draws `late_batch_size` samples (0 = off):
    # a less noisy critic once the policy flies.
    late_batch_size: int = 0
    late_batch_from: int = 0
    gamma: float = 0.99
    tau: float = 0.005  # Polyak rate: phi' <- (1 - tau) phi' + tau phi
    # The actor target's own rate (0 = tau): fast critic targets carry values back sooner,
    # while a slow actor target stays a smooth policy to act with in the TD target and to keep.
    actor_tau: float = 0.0  # 0 = tau
    loss: str = "mse"  # mse | huber
    huber_delta: float = 1.0
    max_grad_norm: float | None = None  # clip both actor and critic gradients; None = off
    # Upper bound on the bootstrapped min_i Q'_i(s', a'). Set it to the most a return can be,
    # e.g. alive / (1 - gamma) for flightrl's rewards (never above `alive` per step): a critic
    # that overestimates past it cannot feed that into its own targets. None or inf = off (inf:
    # how a TOML file turns off a cap it inherits).
    q_max: float | None = None
    policy_delay: int = 2  # actor and target updates every this many critic updates
    target_noise: float = 0.2  # target policy smoothing std (action units); 0 = off
    target_noise_clip: float = 0.5
    gradient_steps: float = 1.0  # updates per env step (UTD ratio); 0.5 = one per 2 steps
    learning_starts: int = 25_000  # uniform random actions and no updates before this step
    # No actor updates before this env step, only critic ones: a warm-started actor keeps flying
    # while fresh critics learn its values (0 = the actor learns from learning_starts on).
    actor_starts: int = 0
    # CAPS action smoothness (Mysore et al. 2021): the actor loss -Q(s, pi(s)) gains
    # caps_temporal * |pi(s) - pi(s')|^2 + caps_spatial * |pi(s) - pi(s + eps)|^2, eps ~ N(0,
    # caps_sigma^2) in observation units, squared norms over the action, in Q's units. 0 = off.
    # s' is the batch's next observation (k steps on with n-step returns).
    caps_temporal: float = 0.0
    caps_spatial: float = 0.0
    caps_sigma: float = 0.05
    # exploration
    noise: str = "gaussian"  # gaussian | ou
    sigma_init: float = 0.1
    sigma_final: float = 0.1
    sigma_schedule: str = "constant"  # constant | linear | exponential, over sigma_steps
    sigma_steps: int = 1_000_000
    ou_theta: float = 0.15
    ou_dt: float = 1.0
    # replay (used by make_buffer)
    n_step: int = 1
    prioritized: bool = False
    per_alpha: float = 0.6
    per_beta0: float = 0.4
    per_beta_steps: int = 1_000_000  # gradient steps (buffer samples) until beta = 1
    per_eps: float = 1e-6

    def __post_init__(self) -> None:
        self.hidden = tuple(int(h) for h in self.hidden)
        self.critic_hidden = tuple(int(h) for h in self.critic_hidden)
        self.validate()

    @property
    def largest_batch(self) -> int:
        """The most samples one update draws (batch_size, or late_batch_size later)."""
        return max(self.batch_size, self.late_batch_size)

    def validate(self) -> None:
        """Raise ValueError naming the first bad field. Sizes are bounded (the limits are in
        the messages) so that a config is refused before anything is allocated."""
        max_width, max_layers, max_critics = 4096, 16, 64
        max_params, max_utd, max_n_step = 50_000_000, 1000, 1000
        critic_hidden = self.critic_hidden or self.hidden

        def params(sizes: tuple[int, ...]) -> int:  # the weights between hidden layers
            return sum(a * b for a, b in zip(sizes, sizes[1:], strict=False))

        checks = [
            (
                len(self.hidden) >= 1 and all(h > 0 for h in self.hidden),
                "hidden must be >= 1 positive sizes",
            ),
            (all(h > 0 for h in self.critic_hidden), "critic_hidden sizes must be positive"),
            (
                max(self.hidden + self.critic_hidden, default=0) <= max_width
                and max(len(self.hidden), len(self.critic_hidden)) <= max_layers,
                f"hidden and critic_hidden: at most {max_layers} layers of at most {max_width} units",
            ),
            (1 <= self.n_critics <= max_critics, f"n_critics must be in 1..{max_critics}"),
            (
                params(self.hidden) + self.n_critics * params(critic_hidden) <= max_params,
                f"hidden x n_critics: the actor and critics would have "
                f"{params(self.hidden) + self.n_critics * params(critic_hidden):,} weights between "
                f"hidden layers, more than {max_params:,}",
            ),
            (self.activation in ACTIVATIONS, f"activation must be one of {sorted(ACTIVATIONS)}"),
            (self.ensemble_target in ("pair", "all"), "ensemble_target must be 'pair' or 'all'"),
            (
                math.isfinite(self.actor_lr) and self.actor_lr > 0,
                "actor_lr must be a finite number > 0",
            ),
            (
                math.isfinite(self.critic_lr) and self.critic_lr > 0,
                "critic_lr must be a finite number > 0",
            ),
            (0.0 < self.lr_final_scale <= 1.0, "lr_final_scale must be in (0, 1]"),
            (
                self.lr_decay_start >= 0 and self.lr_decay_steps >= 0,
                "lr_decay_start and lr_decay_steps must be >= 0 (env steps)",
            ),
            (self.batch_size >= 1, "batch_size must be >= 1"),
            (self.late_batch_size >= 0 and self.late_batch_from >= 0,
             "late_batch_size and late_batch_from must be >= 0 (samples, env steps)"),
            (0.0 <= self.gamma < 1.0, "gamma must be in [0, 1)"),
            (0.0 < self.tau <= 1.0, "tau must be in (0, 1]"),
            (0.0 <= self.actor_tau <= 1.0, "actor_tau must be in [0, 1] (0 = tau)"),
            (self.loss in ("mse", "huber"), "loss must be 'mse' or 'huber'"),
            (self.huber_delta > 0, "huber_delta must be > 0"),
            (
                self.max_grad_norm is None or self.max_grad_norm > 0,
                "max_grad_norm must be > 0 or None",
            ),
            (self.q_max is None or not math.isnan(self.q_max) and self.q_max > -math.inf,
             "q_max must be a number, inf (no cap) or None"),
            (self.policy_delay >= 1, "policy_delay must be >= 1"),
            (0 <= self.critic_norm_layers <= max_layers,
             f"critic_norm_layers must be in 0..{max_layers} (0 = all)"),
            (
                self.target_noise >= 0 and self.target_noise_clip >= 0,
                "target_noise(_clip) must be >= 0",
            ),
            (
                0 < self.gradient_steps <= max_utd,
                f"gradient_steps must be > 0 and <= {max_utd} (updates per env step)",
            ),
            (self.learning_starts >= 0, "learning_starts must be >= 0"),
            (self.actor_starts >= 0, "actor_starts must be >= 0"),
            (
                min(self.caps_temporal, self.caps_spatial) >= 0 and self.caps_sigma > 0,
                "caps_temporal and caps_spatial must be >= 0 and caps_sigma > 0",
            ),
            (self.noise in ("gaussian", "ou"), "noise must be 'gaussian' or 'ou'"),
            (self.sigma_init >= 0 and self.sigma_final >= 0, "sigma_init/sigma_final must be >= 0"),
            (
                self.sigma_schedule in ("constant", "linear", "exponential"),
                "sigma_schedule must be constant | linear | exponential",
            ),
            (
                self.sigma_schedule != "exponential" or min(self.sigma_init, self.sigma_final) > 0,
                "an exponential sigma schedule needs sigma_init > 0 and sigma_final > 0",
            ),
            (self.sigma_steps >= 1, "sigma_steps must be >= 1"),
            (self.ou_theta > 0 and self.ou_dt > 0, "ou_theta and ou_dt must be > 0"),
            (1 <= self.n_step <= max_n_step, f"n_step must be in 1..{max_n_step}"),
            (
                self.per_alpha >= 0 and 0 <= self.per_beta0 <= 1 and self.per_eps > 0,
                "need per_alpha >= 0, per_beta0 in [0, 1], per_eps > 0",
            ),
            (self.per_beta_steps >= 1, "per_beta_steps must be >= 1"),
        ]
        for ok, msg in checks:
            if not ok:
                raise ValueError(f"DDPGConfig: {msg}")


PRESETS: dict[str, dict] = {
    "ddpg": dict(n_critics=1, target_noise=0.0, policy_delay=1),
    "td3": dict(n_critics=2, target_noise=0.2, target_noise_clip=0.5, policy_delay=2),
}


def preset(name: str, **overrides) -> DDPGConfig:
    """``preset("ddpg")`` or ``preset("td3")``, with any field overridden by keyword."""
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; choose from {sorted(PRESETS)}")
    return DDPGConfig(**{**PRESETS[name], **overrides})


def _adam(params, lr: float) -> torch.optim.Adam:
    """Fused Adam where the device supports it (CPU does in torch >= 2.4), else foreach."""
    params = list(params)
    try:
        return torch.optim.Adam(params, lr=lr, fused=True)
    except (RuntimeError, TypeError, ValueError):
        return torch.optim.Adam(params, lr=lr, foreach=True)


# --- agent -------------------------------------------------------------------------------------
class LazyMetrics(Mapping):
    """A read-only dict of an update's metrics, computed on first access from ``compute()``."""

    def __init__(self, compute: Callable[[], dict[str, torch.Tensor]]) -> None:
        self._compute, self._values = compute, None

    def _get(self) -> dict[str, torch.Tensor]:
        if self._values is None:
            self._values, self._compute = self._compute(), None
        return self._values

    def __getitem__(self, key: str) -> torch.Tensor:
        return self._get()[key]

    def __iter__(self):
        return iter(self._get())

    def __len__(self) -> int:
        return len(self._get())

    def __bool__(self) -> bool:  # `metrics or previous` must not compute them
        return True


class UpdateSchedule:
    """``train_step`` for off-policy agents (DDPG here, DQN in `flightrl.agents.dqn`): the agent
    has ``cfg.gradient_steps``, ``cfg.learning_starts``, ``cfg.batch_size`` (and optionally
    ``cfg.late_batch_size`` / ``cfg.late_batch_from``), ``sample_rng``,
    ``update(batch)`` and ``last_td_abs``."""

    def train_step(self, buffer: ReplayBuffer, env_steps: int) -> Mapping[str, torch.Tensor] | None:
        """Run the updates owed at global env step ``env_steps`` under the UTD ratio.

        Updates owed so far = floor(gradient_steps * (env_steps - learning_starts)); this call runs
        the ones not yet run (so 0.5 gives one update every 2 env steps, 4 gives 4 per step, and a
        trainer that calls every K steps gets them in a burst). Updates priorities if prioritised.
        Returns the last update's metrics, or None if none ran.
        """
        self.env_step = env_steps
        late = getattr(self.cfg, "late_batch_size", 0)
        size = late if late and env_steps >= self.cfg.late_batch_from else self.cfg.batch_size
        owed = math.floor(
            self.cfg.gradient_steps * max(0, env_steps - self.cfg.learning_starts) + 1e-9
        )
        if len(buffer) < size:  # too little data: skip (no burst later)
            self._sched_updates = owed
            return None
        n = owed - self._sched_updates
        if n <= 0:
            return None
        if buffer.prioritized:  # each draw sees the priorities of the update before it
            for _ in range(n):
                batch = buffer.sample(size, self.sample_rng)
                metrics = self.update(batch)
                buffer.update_priorities(batch.indices, self.last_td_abs)
        else:  # one draw and one gather for all n batches
            for batch in buffer.sample(n * size, self.sample_rng).split(n):
                metrics = self.update(batch)
        self._sched_updates = owed
        return metrics


class DDPG(UpdateSchedule):
    """DDPG / TD3 agent. Actions are in [-1, 1]; obs is a float vector.

    Reproducible: networks are initialised from ``seed`` (without touching torch's global RNG),
    target smoothing noise uses a torch Generator, exploration and replay sampling use numpy
    Generators, all seeded from ``seed`` and saved in :meth:`state_dict`.
    """

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        cfg: DDPGConfig | None = None,
        device: str | torch.device = "cpu",
        seed: int = 0,
        actor_obs_dim: int | None = None,
        anchor: dict | None = None,
    ) -> None:
        self.cfg = cfg = cfg if cfg is not None else DDPGConfig()
        cfg.validate()
        self.obs_dim, self.act_dim = int(obs_dim), int(act_dim)
        # An asymmetric actor-critic: the actor sees the first `actor_obs_dim` elements of the
        # observation, the critics all of it (the rest is privileged state).
        self.actor_obs_dim = self.obs_dim if actor_obs_dim is None else int(actor_obs_dim)
        if not 1 <= self.actor_obs_dim <= self.obs_dim:
            raise ValueError(f"actor_obs_dim must be in 1..{self.obs_dim}, got {actor_obs_dim}")
        if cfg.trim_anchor and anchor is None:
            raise ValueError("agent.trim_anchor needs the anchor spec of the actor's observation")
        self.anchor = anchor if cfg.trim_anchor else None
        self.device = torch.device(device)
        self.seed = seed
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            self.actor = make_actor(self.actor_obs_dim, act_dim, cfg.hidden, cfg.activation,
                                    self.anchor).to(self.device)
            self.critic = Critics(
                obs_dim, act_dim, cfg.n_critics, cfg.critic_hidden or cfg.hidden, cfg.activation,
                cfg.critic_layer_norm, cfg.critic_norm_layers,
            ).to(self.device)
        self.actor_target = copy.deepcopy(self.actor).requires_grad_(False)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        self._actor_params = list(self.actor.parameters())
        self._critic_params = list(self.critic.parameters())
        self.actor_opt = FastAdam(self._actor_params, cfg.actor_lr)
        self.critic_opt = FastAdam(self._critic_params, cfg.critic_lr)
        self._polyak_pairs = [
            (list(self.actor_target.parameters()), list(self.actor.parameters())),
            (list(self.critic_target.parameters()), list(self.critic.parameters())),
        ]
        self._polyak_rates = (cfg.actor_tau or cfg.tau, cfg.tau)

        self.gen = torch.Generator(device=self.device).manual_seed(seed)
        explore_seed, sample_seed = np.random.SeedSequence(seed).spawn(2)
        self.explore_rng = np.random.default_rng(explore_seed)  # random actions, exploration noise
        self.sample_rng = np.random.default_rng(sample_seed)  # replay sampling
        if cfg.noise == "ou":
            self.noise: GaussianNoise | OUNoise = OUNoise(act_dim, cfg.ou_theta, cfg.ou_dt)
        else:
            self.noise = GaussianNoise(act_dim)

        self.n_updates = 0  # critic updates done by update()
        self.uniform_until = cfg.learning_starts  # env step: uniform random actions before it
        self.env_step = 0  # latest global env step seen by explore() / train_step()
        self._sched_updates = 0  # updates train_step() has run (its UTD accumulator)
        self._actor_loss = torch.zeros((), device=self.device)
        # (B,) |td| of the last update, mean over critics; prioritised replay only
        self.last_td_abs: torch.Tensor | None = None

    # --- acting --------------------------------------------------------------------------------
    def actor_input(self, obs: torch.Tensor) -> torch.Tensor:
        """The part of full observations (..., obs_dim) that the actor sees."""
        return obs if self.actor_obs_dim == self.obs_dim else obs[..., : self.actor_obs_dim]

    def sigma(self, step: int | None = None) -> float:
        """Exploration noise std at env ``step`` (default: the latest step seen)."""
        c = self.cfg
        step = self.env_step if step is None else step
        return sigma_at(step, c.sigma_init, c.sigma_final, c.sigma_steps, c.sigma_schedule)

    def lr_scale(self, step: int | None = None) -> float:
        """The learning rates' multiplier at env step ``step`` (default: the current one)."""
        cfg = self.cfg
        if cfg.lr_decay_steps <= 0 or cfg.lr_final_scale == 1.0:
            return 1.0
        step = self.env_step if step is None else step
        frac = min(1.0, max(0.0, (step - cfg.lr_decay_start) / cfg.lr_decay_steps))
        return 1.0 + (cfg.lr_final_scale - 1.0) * frac

    def train_step(self, buffer: ReplayBuffer, env_steps: int) -> Mapping[str, torch.Tensor] | None:
        """`UpdateSchedule.train_step`, at the learning rates of the decay schedule."""
        if self.cfg.lr_decay_steps > 0:
            scale = self.lr_scale(env_steps)
            self.actor_opt.param_groups[0]["lr"] = self.cfg.actor_lr * scale
            self.critic_opt.param_groups[0]["lr"] = self.cfg.critic_lr * scale
        return super().train_step(buffer, env_steps)

    def act(
        self, obs: np.ndarray, deterministic: bool = False, step: int | None = None
    ) -> np.ndarray:
        """Actions in [-1, 1], float32: (n, act_dim) for obs (n, obs_dim), (act_dim,) for (obs_dim,)

        ``deterministic=True``: the actor alone (evaluation). Otherwise, at env ``step`` (default:
        the latest step seen): uniform random before ``learning_starts``, then actor + noise with
        the scheduled sigma, clipped to [-1, 1].
        """
        obs = np.asarray(obs, dtype=np.float32)
        single = obs.ndim == 1
        obs = obs.reshape(-1, self.obs_dim)
        step = self.env_step if step is None else step
        if not deterministic and step < self.uniform_until:
            action = self.explore_rng.uniform(-1.0, 1.0, (len(obs), self.act_dim)).astype(
                np.float32
            )
        else:
            with torch.inference_mode():
                x = self.actor_input(torch.from_numpy(obs).to(self.device))
                action = mlp_forward(self.actor, x).cpu().numpy()
            if not deterministic:
                noise = self.noise.sample(self.sigma(step), self.explore_rng, len(obs))
                action = np.clip(action + noise, -1.0, 1.0)
        return action[0] if single else action

    def explore(self, obs: np.ndarray, step: int) -> np.ndarray:
        """Exploratory actions at global env ``step`` (records the step for schedules)."""
        self.env_step = step
        return self.act(obs, deterministic=False, step=step)

    def reset_noise(self, mask: np.ndarray | None = None) -> None:
        """Reset the OU state of envs whose episode ended (no-op for Gaussian noise)."""
        self.noise.reset(mask)

    # --- learning ------------------------------------------------------------------------------
    def make_buffer(self, capacity: int, n_envs: int = 1) -> ReplayBuffer:
        """A replay buffer with this config's gamma, n_step and prioritisation, on this device."""
        c = self.cfg
        return ReplayBuffer(
            self.obs_dim,
            self.act_dim,
            capacity,
            n_envs=n_envs,
            n_step=c.n_step,
            gamma=c.gamma,
            prioritized=c.prioritized,
            alpha=c.per_alpha,
            beta0=c.per_beta0,
            beta_steps=c.per_beta_steps,
            eps=c.per_eps,
            device=self.device,
        )

    @torch.no_grad()
    def target_action(self, next_obs: torch.Tensor) -> torch.Tensor:
        """pi'(s') plus clipped Gaussian smoothing noise, clipped to [-1, 1]."""
        action = mlp_forward(self.actor_target, self.actor_input(next_obs))
        if self.cfg.target_noise > 0:
            noise = torch.randn(action.shape, generator=self.gen, device=self.device)
            c = self.cfg.target_noise_clip
            action = noise.mul_(self.cfg.target_noise).clamp_(-c, c).add_(action).clamp_(-1.0, 1.0)
        return action

    @torch.no_grad()
    def target(
        self, reward: torch.Tensor, next_obs: torch.Tensor, discount: torch.Tensor
    ) -> torch.Tensor:
        """TD target y = r + discount * min_i Q'_i(s', a'), discount = gamma^k (1 - terminated);
        the min is capped at ``q_max`` when set."""
        q = self.critic_target.forward(next_obs, self.target_action(next_obs))  # (N, B)
        if self.cfg.n_critics > 2 and self.cfg.ensemble_target == "pair":
            q = q[torch.randperm(self.cfg.n_critics, generator=self.gen, device=self.device)[:2]]
        q = q.amin(dim=0)
        if self.cfg.q_max is not None and self.cfg.q_max < math.inf:
            q.clamp_(max=self.cfg.q_max)
        return torch.addcmul(reward, discount, q)

    @torch.inference_mode()  # ~6 % faster than no_grad: no autograd dispatch at all
    def update(self, batch: Batch) -> Mapping[str, torch.Tensor]:
        """One critic step; every ``policy_delay`` steps also one actor step and the Polyak update.

        Gradients come from the hand-written backward of `flightrl.agents.networks` (no
        autograd). Returns 0-d tensors critic_loss, actor_loss (latest), q_mean and td_abs, as a
        mapping that computes them when first read (the trainer reads one update's in hundreds).
        """
        cfg = self.cfg
        y = self.target(batch.reward, batch.next_obs, batch.discount)
        q, tape = forward_saving(self.critic.net, torch.cat([batch.obs, batch.action], dim=-1))
        q = q.squeeze(-1)  # (N, B)
        td = q - y
        # dL/dq of the loss: each critic has its own, summed; mean over the batch (weighted).
        if cfg.loss == "mse":
            grad_q = 2.0 * td
        else:
            grad_q = td.clamp(-cfg.huber_delta, cfg.huber_delta)
        scale = 1.0 / len(y) if batch.weights is None else batch.weights / len(y)
        grads, _ = backward(self.critic.net, tape, (grad_q * scale).unsqueeze(-1))
        if cfg.max_grad_norm is not None:
            clip_grad_norm_(grads, cfg.max_grad_norm)
        self.critic_opt.apply(grads)
        self.n_updates += 1

        if self.n_updates % cfg.policy_delay == 0:
            if self.env_step >= cfg.actor_starts:
                self._actor_loss = self._actor_step(batch.obs, batch.next_obs)
            for (target, source), tau in zip(self._polyak_pairs, self._polyak_rates, strict=True):
                polyak_(target, source, tau)

        self.last_td_abs = td.abs().mean(0) if cfg.prioritized else None
        actor_loss, weights = self._actor_loss, batch.weights

        def metrics() -> dict[str, torch.Tensor]:
            if cfg.loss == "mse":
                per_sample = td.square().sum(0)
            else:
                per_sample = F.huber_loss(
                    q, y.expand_as(q), reduction="none", delta=cfg.huber_delta
                ).sum(0)
            return {
                "critic_loss": per_sample.mean() if weights is None else (per_sample * weights).mean(),
                "actor_loss": actor_loss,
                "q_mean": q.mean(),
                "td_abs": td.abs().mean(),
            }

        return LazyMetrics(metrics)

    @torch.no_grad()
    def _actor_step(self, obs: torch.Tensor, next_obs: torch.Tensor) -> torch.Tensor:
        """Ascend Q_1 (n_critics <= 2) or the ensemble mean (n_critics > 2), minus the CAPS
        smoothness terms if on. Returns -Q (the actor loss without them)."""
        cfg = self.cfg
        members = slice(0, 1) if cfg.n_critics <= 2 else None
        action, tape = forward_saving(self.actor, self.actor_input(obs))
        q, critic_tape = forward_saving(self.critic.net, torch.cat([obs, action], -1), members)
        # d(-mean Q)/d action, through the critics (their weights get no gradient)
        _, grad_x = backward(
            self.critic.net, critic_tape, torch.full_like(q, -1.0 / q.numel()), members,
            param_grads=False, input_grad=True,
        )
        grad_action = grad_x[:, self.obs_dim:]
        others = []  # CAPS: weight * mean |pi(s) - pi(other)|^2, through both actor passes
        if cfg.caps_temporal > 0:
            others.append((cfg.caps_temporal, next_obs))
        if cfg.caps_spatial > 0:
            eps = torch.randn(obs.shape, generator=self.gen, device=self.device) * cfg.caps_sigma
            others.append((cfg.caps_spatial, obs + eps))
        other_grads = []
        for weight, other_obs in others:
            other, other_tape = forward_saving(self.actor, self.actor_input(other_obs))
            grad_gap = (action - other) * (2.0 * weight / len(obs))
            grad_action = grad_action + grad_gap
            other_grads.append(backward(self.actor, other_tape, -grad_gap)[0])
        grads, _ = backward(self.actor, tape, grad_action)
        for more in other_grads:
            torch._foreach_add_(grads, more)
        if cfg.max_grad_norm is not None:
            clip_grad_norm_(grads, cfg.max_grad_norm)
        self.actor_opt.apply(grads)
        return -q.mean()

    # --- checkpoints ---------------------------------------------------------------------------
    def state_dict(self) -> dict:
        """Everything needed to resume bit for bit (except the replay buffer: ReplayBuffer.save).

        Only tensors and plain python types: loadable with ``torch.load(weights_only=True)``.
        """
        return {
            "config": dataclasses.asdict(self.cfg),
            "obs_dim": self.obs_dim,
            "act_dim": self.act_dim,
            "actor": self.actor.state_dict(),
            "critic": self.critic.state_dict(),
            "actor_target": self.actor_target.state_dict(),
            "critic_target": self.critic_target.state_dict(),
            "actor_opt": self.actor_opt.state_dict(),
            "critic_opt": self.critic_opt.state_dict(),
            "noise": self.noise.state_dict(),
            "torch_gen": self.gen.get_state(),
            "explore_rng": self.explore_rng.bit_generator.state,
            "sample_rng": self.sample_rng.bit_generator.state,
            "n_updates": self.n_updates,
            "env_step": self.env_step,
            "sched_updates": self._sched_updates,
            "actor_loss": self._actor_loss,
        }

    def load_state_dict(self, state: dict) -> None:
        """Restore :meth:`state_dict`. Network shapes must match; learning rates stay this cfg's."""
        self._check_compatible(state)
        for name in ("actor", "critic", "actor_target", "critic_target", "actor_opt", "critic_opt"):
            getattr(self, name).load_state_dict(state[name])
        self._set_learning_rates()
        self.noise.load_state_dict(state["noise"])
        self.gen.set_state(state["torch_gen"])
        self.explore_rng.bit_generator.state = state["explore_rng"]
        self.sample_rng.bit_generator.state = state["sample_rng"]
        self.n_updates, self.env_step = int(state["n_updates"]), int(state["env_step"])
        self._sched_updates = int(state["sched_updates"])
        self._actor_loss = state["actor_loss"].to(self.device)

    def warm_start(self, state: dict) -> None:
        """Start from another run's agent (:meth:`state_dict`): its actor, critics, targets and
        optimiser moments (learning rates stay this cfg's); noise, random streams, counters and
        schedules stay fresh, and exploration uses the actor from the first step (no uniform
        phase before ``learning_starts``)."""
        self._check_compatible(state, ("hidden", "activation", "n_critics", "critic_layer_norm",
                                        "critic_norm_layers"))
        for name in ("actor", "critic", "actor_target", "critic_target", "actor_opt", "critic_opt"):
            getattr(self, name).load_state_dict(state[name])
        self._set_learning_rates()
        self.uniform_until = 0

    def warm_start_actor(self, weights: dict[str, torch.Tensor]) -> None:
        """Start from a policy file's actor (weights into the actor and its target); critics and
        optimisers stay fresh, and exploration uses the actor from the first step. With
        ``actor_starts`` the critics learn its values before the actor moves."""
        self.actor.load_state_dict(weights)
        self.actor_target.load_state_dict(weights)
        self.uniform_until = 0

    def _set_learning_rates(self) -> None:
        for opt, lr in ((self.actor_opt, self.cfg.actor_lr), (self.critic_opt, self.cfg.critic_lr)):
            for group in opt.param_groups:
                group["lr"] = lr

    def _check_compatible(self, state: dict, keys: tuple[str, ...] = (
            "hidden", "activation", "n_critics", "critic_layer_norm", "critic_norm_layers",
            "noise")) -> None:
        """A ValueError unless `state` was saved with this agent's dims and `keys` settings."""
        saved = state["config"]
        for key in keys:
            mine = getattr(self.cfg, key)
            theirs = saved.get(key, DDPGConfig.__dataclass_fields__[key].default)  # older files
            if (tuple(theirs) if key == "hidden" else theirs) != mine:
                raise ValueError(f"checkpoint has {key}={theirs!r}, this agent {mine!r}")
        if (state["obs_dim"], state["act_dim"]) != (self.obs_dim, self.act_dim):
            raise ValueError(
                f"checkpoint has obs/act dims {(state['obs_dim'], state['act_dim'])}, "
                f"this agent {(self.obs_dim, self.act_dim)}"
            )

    # --- policy export -------------------------------------------------------------------------
    def actor_spec(self) -> dict:
        """What is needed to rebuild the actor: obs_dim (the actor's input), act_dim, hidden,
        activation, and the trim anchor's spec when it has one."""
        spec = {
            "obs_dim": self.actor_obs_dim,
            "act_dim": self.act_dim,
            "hidden": list(self.cfg.hidden),
            "activation": self.cfg.activation,
        }
        return spec if self.anchor is None else spec | {"anchor": self.anchor}

    def save_policy(self, path: str | os.PathLike, extra: dict | None = None, target: bool = False,
                    weights: dict[str, torch.Tensor] | None = None) -> None:
        """Write a small ``policy.pt`` (actor weights + spec + ``extra``) atomically.

        ``target=True`` exports the Polyak-averaged target actor instead of the online one: an
        exponential moving average of the policy, often steadier. ``weights``: an actor state
        dict to write instead (e.g. the actor as it was at an earlier step). ``extra`` must hold
        only tensors and plain python types, so the file loads with ``torch.load(weights_only=True)``.
        """
        if weights is None:
            actor = self.actor_target if target else self.actor
            weights = actor.state_dict()
        weights = {k: v.detach().cpu().clone() for k, v in weights.items()}
        atomic.torch_save(payload(self.actor_spec(), weights, extra), path)


@torch.no_grad()
def polyak_(
    target: nn.Module | list[torch.Tensor], source: nn.Module | list[torch.Tensor], tau: float
) -> None:
    """In place: phi' <- (1 - tau) phi' + tau phi, one foreach kernel for all parameters."""
    if isinstance(target, nn.Module):
        target, source = list(target.parameters()), list(source.parameters())
    torch._foreach_lerp_(target, source, tau)
