"""Distil a teacher into one policy network by DAgger (Ross, Gordon and Bagnell, 2011).

The teacher is anything `flightrl eval --policy` flies: a policy file, or a switcher file that
flies each airshow piece with its own policy. The student is one MLP (the trainer's actor: ReLU
layers, a tanh output) that sees the whole observation of the teacher's env, and is fit to the
teacher's actions by mean squared error.

Round 0 flies the teacher and records (observation, teacher action) at every step. Each later
round flies the student trained so far and still records the teacher's action at every step, so
the data covers the states the student itself gets into, not only the teacher's; after each
round the student is fit again on all the data so far. Gaussian noise (`noise`, in action units)
is added to the action that is flown, never to the label, to widen the states seen. The
student's own rounds are scored as `flightrl eval` scores their reference (success, position
RMSE), one row per round in ``metrics.jsonl``.

The run directory `logs/<run>/` holds ``config.toml``, ``metrics.jsonl`` (kind "distill", one
row per round), ``policy.pt`` (the student after the last round) and ``lock`` while it runs.
``policy.pt`` states the teacher env's observation layout and settings, so `flightrl eval
--policy logs/<run>/policy.pt` flies it in the same env as the teacher.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from flightrl import atomic
from flightrl.agents import policy_file
from flightrl.agents.networks import make_actor
from flightrl.envs.flight_env import FlightEnv, InitRanges
from flightrl.envs.rollout import rollout
from flightrl.evaluation.agent import resolve_agent
from flightrl.evaluation.scoring import kind_of, metric_options, score_episode
from flightrl.manoeuvres import make
from flightrl.training.config import to_toml
from flightrl.training.loop import MetricsLog, RunLock, check_run_name

MAX_ROUNDS = 100
MAX_EPISODES = 1_000  # per round
MAX_SAMPLES = 5_000_000  # rounds x episodes x steps per episode: the data the student is fit on
MAX_WIDTH = 4_096  # hidden units per layer
SEED_BASE = 500_000  # episode seeds: SEED_BASE + 1000 * round + episode, apart from eval's 0..N


@dataclass
class DistillConfig:
    """One distillation run. Sizes are bounded (MAX_*) before anything is allocated."""

    teacher: str  # a policy file or a switcher file (.toml)
    manoeuvre: str
    aircraft: str = ""  # "" = the teacher's
    run: str = "distill"
    logdir: str = "logs"
    rounds: int = 6
    episodes: int = 10  # flown per round
    lead_in_s: float = 2.0
    init: InitRanges = field(default_factory=lambda: InitRanges(pos=0.1, att=2.0, vel=0.1,
                                                                rates=0.1))
    noise: float = 0.05  # std of the Gaussian noise on the flown action (action units)
    hidden: tuple[int, ...] = (256, 256)
    epochs: int = 20  # passes over all the data after each round
    batch_size: int = 512
    lr: float = 1e-3
    seed: int = 0

    def __post_init__(self) -> None:
        self.hidden = tuple(self.hidden)
        if isinstance(self.init, dict):
            self.init = InitRanges(**self.init)
        check_run_name(self.run, "run")
        checks = [
            (1 <= self.rounds <= MAX_ROUNDS, f"rounds must be in 1..{MAX_ROUNDS}, got {self.rounds}"),
            (1 <= self.episodes <= MAX_EPISODES,
             f"episodes must be in 1..{MAX_EPISODES}, got {self.episodes}"),
            (0 < len(self.hidden) <= 8 and all(isinstance(h, int) and 1 <= h <= MAX_WIDTH
                                               for h in self.hidden),
             f"hidden must be 1-8 layer widths in 1..{MAX_WIDTH}, got {list(self.hidden)}"),
            (1 <= self.epochs <= 10_000, f"epochs must be in 1..10000, got {self.epochs}"),
            (1 <= self.batch_size <= 1_000_000,
             f"batch_size must be in 1..1000000, got {self.batch_size}"),
            (math.isfinite(self.lr) and 0 < self.lr <= 1, f"lr must be in (0, 1], got {self.lr}"),
            (math.isfinite(self.noise) and 0 <= self.noise <= 1,
             f"noise must be in [0, 1] (action units), got {self.noise}"),
            (math.isfinite(self.lead_in_s) and 0 <= self.lead_in_s <= 60,
             f"lead_in_s must be in [0, 60] s, got {self.lead_in_s}"),
            (self.seed >= 0, f"seed must be >= 0, got {self.seed}"),
        ]
        for ok, why in checks:
            if not ok:
                raise ValueError(why)


class _Labelling:
    """``policy(obs)`` for `rollout`: records the teacher's action at every step and flies the
    teacher's or the student's, plus exploration noise."""

    def __init__(self, teacher: Any, student: Any, noise: float, rng: np.random.Generator):
        self.teacher, self.student, self.noise, self.rng = teacher, student, noise, rng
        self.obs: list[np.ndarray] = []
        self.labels: list[np.ndarray] = []

    def reset(self) -> None:
        if hasattr(self.teacher, "reset"):
            self.teacher.reset()

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        label = np.clip(np.asarray(self.teacher(obs), dtype=np.float64), -1.0, 1.0)
        self.obs.append(np.asarray(obs, dtype=np.float32).copy())
        self.labels.append(label.astype(np.float32))
        action = label if self.student is None else self.student(obs)
        if self.noise > 0:
            action = action + self.noise * self.rng.standard_normal(len(label))
        return np.clip(action, -1.0, 1.0)


def _fit(net: torch.nn.Sequential, opt: torch.optim.Optimizer, obs: np.ndarray,
         labels: np.ndarray, epochs: int, batch: int, gen: torch.Generator) -> float:
    """`epochs` passes of minibatch MSE; returns the last pass's mean loss."""
    x, y = torch.from_numpy(obs), torch.from_numpy(labels)
    loss_sum = 0.0
    for _ in range(epochs):
        order = torch.randperm(len(x), generator=gen)
        loss_sum, n = 0.0, 0
        for i in range(0, len(x), batch):
            idx = order[i:i + batch]
            loss = torch.nn.functional.mse_loss(net(x[idx]), y[idx])
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            loss_sum, n = loss_sum + float(loss.detach()) * len(idx), n + len(idx)
        loss_sum /= max(n, 1)
    return loss_sum


def distill(cfg: DistillConfig, progress: bool = True) -> dict:
    """Run DAgger (module docstring); returns a summary with the policy file's path and the
    last round's student score."""
    agent = resolve_agent(cfg.teacher)
    aircraft = cfg.aircraft or agent.aircraft() or "quadrotor"
    ref = make(cfg.manoeuvre)
    env = FlightEnv(aircraft=aircraft, reference=ref, lead_in_s=cfg.lead_in_s,
                    init=dataclasses.asdict(cfg.init), **agent.env_settings())
    try:
        teacher = agent.policy_for(env)
        samples = cfg.rounds * cfg.episodes * (env.max_steps + 1)
        if samples > MAX_SAMPLES:
            raise ValueError(f"rounds x episodes x steps per episode = {samples:,} samples, more "
                             f"than {MAX_SAMPLES:,} (MAX_SAMPLES): fewer rounds or episodes")
        kind = kind_of(ref)
        opts = metric_options(ref, kind, cfg.lead_in_s, env.wind.spec, aircraft=aircraft)
        run_dir = Path(cfg.logdir) / cfg.run
        run_dir.mkdir(parents=True, exist_ok=True)
        lock = RunLock(run_dir).acquire()
        try:
            return _rounds(cfg, env, teacher, aircraft, kind, opts, run_dir, progress)
        finally:
            lock.release()
    finally:
        env.close()


def _rounds(cfg: DistillConfig, env: FlightEnv, teacher: Any, aircraft: str, kind: str,
            opts: dict, run_dir: Path, progress: bool) -> dict:
    torch.manual_seed(cfg.seed)
    gen = torch.Generator().manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    obs_dim, act_dim = env.observation_space.shape[0], env.n_act
    net = make_actor(obs_dim, act_dim, cfg.hidden, "relu")
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr)
    atomic.write_text(run_dir / "config.toml", to_toml(cfg))
    log = MetricsLog(run_dir / "metrics.jsonl")
    spec = {"obs_dim": obs_dim, "act_dim": act_dim, "hidden": list(cfg.hidden),
            "activation": "relu"}
    extra = {"obs_layout": [list(x) for x in env.obs_layout], "aircraft": aircraft,
             "manoeuvre": cfg.manoeuvre, "algo": "dagger", "teacher": cfg.teacher,
             "env": policy_file.env_settings_of(env.config)}
    data_obs: list[np.ndarray] = []
    data_act: list[np.ndarray] = []
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=cfg.rounds * cfg.episodes, unit="ep", desc="distill", dynamic_ncols=True)
    start, row = time.perf_counter(), {}
    try:
        for k in range(cfg.rounds):
            student = None if k == 0 else policy_file.Policy(net, spec)
            scores = []
            for i in range(cfg.episodes):
                flyer = _Labelling(teacher, student, cfg.noise, rng)
                flight = rollout(env, flyer, seed=SEED_BASE + 1000 * k + i, controller="dagger")
                scores.append(score_episode(flight, cfg.lead_in_s, kind, opts))
                data_obs.append(np.stack(flyer.obs))
                data_act.append(np.stack(flyer.labels))
                if bar is not None:
                    bar.update(1)
            obs, labels = np.concatenate(data_obs), np.concatenate(data_act)
            data_obs, data_act = [obs], [labels]
            loss = _fit(net, opt, obs, labels, cfg.epochs, cfg.batch_size, gen)
            row = {"round": k, "flown_by": "teacher" if k == 0 else "student",
                   "samples": len(obs), "fit_mse": loss,
                   "success_rate": float(np.mean([s["success"] for s in scores])),
                   "pos_rmse_m": float(np.mean([s["pos_rmse_m"] for s in scores])),
                   "wall_s": round(time.perf_counter() - start, 1)}
            log.write("distill", k, **row)
            if bar is not None:
                bar.set_postfix(ok=f"{row['success_rate']:.0%}", rmse=f"{row['pos_rmse_m']:.3f}",
                                mse=f"{loss:.2g}")
            state = {n: v.detach().clone() for n, v in net.state_dict().items()}
            atomic.torch_save(policy_file.payload(spec, state, {**extra, "round": k}),
                              run_dir / "policy.pt")
    finally:
        if bar is not None:
            bar.close()
        log.close()
    return {"run_dir": str(run_dir), "policy": str(run_dir / "policy.pt"), **row}
