"""Off-policy training (DDPG / TD3) with checkpoints, resume and evaluation: `flightrl train`.

With no config it trains the embedded default: a quadrotor hover policy (`DEFAULT_CONFIG`).
The run directory `logs/<run>/` holds:

    config.toml       the full resolved config
    metrics.jsonl     one JSON object per line: kind "train" (losses, Q, TD error, reward terms,
                      steps/s), "eval" (eval metrics), "checkpoint", "resume"
    checkpoints/      last.pt (agent: networks, targets, optimisers, RNG states, step counter) and
                      buffer-<step>.npz (the replay buffer), written atomically
    policy.pt         the best policy by evaluation (actor + observation spec), for `flightrl eval`
    policy_last.pt    the latest policy
    rounds/           with train.keep_policies: policy-<step>-<online|target|average>.pt of
                      every round
    eval/             evaluation flight logs and recordings
    lock              while a run is on: its pid (see `flightrl.training.loop.RunLock`)

The loop itself (signals, the run directory and its lock, metrics.jsonl, the progress bar, the
eval and checkpoint cadence) is `flightrl.training.loop.RunLoop`; `Trainer` is its task.

Collection (`flightrl.training.collector`) runs in one worker process by default: it explores with a
shared copy of the actor, steps the `envs` environments (same-step autoreset, so the real final
observation of every episode goes into the buffer) and writes the shared replay buffer while the
learner updates in the main process: collection and learning overlap, one core each.
"""

from __future__ import annotations

import dataclasses
import math
import multiprocessing as mp
import os
import signal
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from flightrl import atomic
from flightrl.agents.anchor import anchor_spec
from flightrl.agents.ddpg import DDPG, PRESETS, DDPGConfig
from flightrl.agents.policy_file import (
    check_interface,
    env_settings_of,
    is_policy_file,
    load_policy,
)
from flightrl.agents.weight_average import MAX_POLICIES as MAX_AVERAGE_ROUNDS
from flightrl.agents.weight_average import RoundWindow
from flightrl.envs.flight_env import EnvConfig, FlightEnv, InitRanges, RewardWeights
from flightrl.training.checkpoint import (
    bad,
    check_agent_state,
    check_count,
    check_file_name,
    check_score,
)
from flightrl.training.collector import Collector
from flightrl.training.config import load_toml, merge, to_toml
from flightrl.training.evaluator import EVAL_SEED, AsyncEvaluator, fly_round
from flightrl.training.loop import (  # noqa: F401  (MetricsLog: flightrl.training.offpolicy's before the loop had its module)
    MAX_EVAL_EPISODES,
    MAX_STEPS,
    MAX_TORCH_THREADS,
    BarWatch,
    Cadence,
    EvalResult,
    Hooks,
    MetricsLog,
    RunLoop,
    at_bar,
    check_run_name,
    check_settings,
    resolve_run,
    say,
)
from flightrl.training.resources import check_replay_memory

# Bounds on the sizes a config may ask for: each is checked before anything is allocated.
MAX_ENVS = 256  # environments (JSBSim instances) of one run
MAX_BUFFER_SIZE = 1_000_000_000  # transitions (370 GB at the default observation)
MAX_SAMPLES_PER_STEP = 1 << 22  # replay samples drawn per iteration: batch x updates per iteration


@dataclass
class TrainSettings:
    """The trainer's own settings. Steps count env transitions (all envs together)."""

    run: str = "quad-hover"
    algo: str = "td3"
    steps: int = 200_000
    seed: int = 0
    envs: int = 2
    env_workers: int = 1  # 0 = collect in the trainer's process; 1 = in one worker; N = its envs in N
    buffer_size: int = 1_000_000
    eval_every: int = 10_000
    eval_every_s: float = 0.0  # also evaluate once this many s passed since the last one; 0 = off
    eval_async: bool = True  # fly evaluation rounds in a process of their own while training goes on
    eval_episodes: int = 5
    eval_online: bool = True  # evaluate the online actor (false: the target alone; see eval_target)
    eval_target: bool = True  # evaluate the Polyak-averaged target actor too, not only the online one
    # From the first round where the target actor is at the bar (bar_rmse, no crash), rounds fly
    # the mean of its weights at the rounds since, the last `average_rounds` of them, in its
    # place ("average": stochastic weight averaging, the wobble between rounds averaged out);
    # 0 = off. Training is the same either way.
    average_rounds: int = 0
    eval_manoeuvre: str = ""  # "" = the training manoeuvre
    eval_wind: str = ""  # "" = the training wind; e.g. "calm" to select policies on calm precision
    keep_policies: bool = False  # also keep every round's actors, rounds/policy-<step>-<actor>.pt
    checkpoint_every: int = 20_000
    save_buffer: bool = True
    log_every: int = 1_000
    torch_threads: int = 1
    # Curriculum over the first `curriculum_steps` steps (0 = off), both linear: the
    # initial-offset bounds grow from `curriculum_start` x the configured ones to 1x, and the
    # position weight of the reward from env.reward.pos to `curriculum_pos_weight` (0 = fixed),
    # as in Learning to Fly: a wide basin first, precision later.
    curriculum_start: float = 1.0
    curriculum_steps: int = 0
    curriculum_pos_weight: float = 0.0
    logdir: str = "logs"
    prefill: str = ""  # flight logs (dir or glob) loaded into the buffer first
    # Warm start: a run directory (its checkpoints/last.pt) or a checkpoint file whose networks
    # and optimiser moments this run starts from, exploring with that actor from step 0; the
    # counters and every schedule start fresh, the buffer too unless init_buffer. A policy file
    # gives the actor alone (fresh critics: see agent.actor_starts).
    init_from: str = ""
    init_buffer: bool = False  # with init_from: its replay buffer too (and its capacity)
    # The bar: an evaluation with no crash and mean position RMSE <= bar_rmse (m). With
    # stop_at_bar the run ends at the first one (`flightrl train --until-bar`).
    stop_at_bar: bool = False
    bar_rmse: float = 0.10

    def __post_init__(self) -> None:
        checks = [
            (self.algo in PRESETS, f"algo must be one of {sorted(PRESETS)}"),
            (self.steps > 0, "steps must be > 0"),
            (self.steps <= MAX_STEPS,
             f"steps must be in 1..{MAX_STEPS:,} (MAX_STEPS), got {self.steps:,}"),
            (self.seed >= 0, "seed must be >= 0"),
            (1 <= self.envs <= MAX_ENVS, f"envs must be in 1..{MAX_ENVS}, got {self.envs}"),
            (0 <= self.env_workers <= MAX_ENVS, f"env_workers must be in 0..{MAX_ENVS}, got {self.env_workers}"),
            (self.buffer_size >= self.envs, "buffer_size must be >= envs"),
            (self.buffer_size <= MAX_BUFFER_SIZE,
             f"buffer_size must be <= {MAX_BUFFER_SIZE:,} transitions, got {self.buffer_size:,}"),
            (self.eval_every > 0 and self.checkpoint_every > 0 and self.log_every > 0,
             "eval_every, checkpoint_every and log_every must be > 0"),
            (self.eval_online or self.eval_target,
             "eval_online and eval_target cannot both be false: a round needs an actor to fly"),
            (0 <= self.average_rounds <= MAX_AVERAGE_ROUNDS,
             f"average_rounds must be in 0..{MAX_AVERAGE_ROUNDS}, got {self.average_rounds}"),
            (self.eval_target or not self.average_rounds,
             "average_rounds averages the target actor's rounds: it needs eval_target = true "
             "(or average_rounds = 0)"),
            (1 <= self.eval_episodes <= MAX_EVAL_EPISODES,
             f"eval_episodes must be in 1..{MAX_EVAL_EPISODES:,}, got {self.eval_episodes:,}"),
            (1 <= self.torch_threads <= MAX_TORCH_THREADS,
             f"torch_threads must be in 1..{MAX_TORCH_THREADS}, got {self.torch_threads}"),
            (0.0 <= self.eval_every_s < math.inf, "eval_every_s must be a number of seconds >= 0"),
            (0.0 < self.bar_rmse < math.inf, "bar_rmse must be a distance > 0 (m)"),
            (0.0 < self.curriculum_start <= 1.0, "curriculum_start must be in (0, 1]"),
            (self.curriculum_steps >= 0, "curriculum_steps must be >= 0"),
            (self.curriculum_pos_weight >= 0, "curriculum_pos_weight must be >= 0"),
            (self.init_from or not self.init_buffer, "init_buffer = true needs init_from"),
        ]
        check_settings(checks, self.run)


@dataclass
class TrainConfig:
    """Everything a run needs: `[train]`, `[env]` (FlightEnv's EnvConfig) and `[agent]`."""

    train: TrainSettings = field(default_factory=TrainSettings)
    env: EnvConfig = field(default_factory=EnvConfig)
    agent: DDPGConfig = field(default_factory=DDPGConfig)


# The embedded default: quadrotor hover from 1 m / 15 deg offsets, tuned to reach the hover bar
# in few gradient updates (bench/results/training.md, "Hover in seconds"):
# - a quarter of an update per env step, from 8 envs with the physics at 250 Hz (hover flies
#   the same at 250 Hz as at 500 Hz and 1 kHz, for a third less CPU a step), batch 64 (a cheap
#   update), learning from step 2k;
# - fast critic targets (tau 0.02): the value of staying up travels back 4x sooner; the actor
#   target stays slow (actor_tau 0.005), a smooth policy to bootstrap from and to keep;
# - centimetres made visible: the fine position error tanh(e / 5 cm) in the observation and the
#   position weight of the reward raised from 2 to 10 over the 30k-step offset curriculum;
# - layer norm after the critics' first hidden layer only (critic_norm_layers = 1), with the
#   bootstrapped value capped at the most a return can be (q_max = alive / (1 - gamma)): the bar
#   in ~24k steps instead of ~38k, with one layer norm an update instead of two. Without any
#   layer norm it is as fast but falls apart after the bar; with it on both layers it is slower.
# - the evaluation flies the slow target actor alone (eval_online = false): it is at the bar
#   first or with the online actor in 9 of 10 seeds, and a round costs half the CPU;
# - the actor anchored at trim (trim_anchor): it commands exactly hover on the reference at
#   rest, so the hover it settles to is the reference. Unanchored, the late rounds held 5-10 cm
#   steady offsets, each round another;
# - from the target actor's first round at the bar on, the rounds fly the mean of its weights
#   at the last 12 rounds (average_rounds = 12), which averages out the wobble between rounds:
#   over 10 seeds no round after the bar crashed (unaveraged and unanchored: 2 of 112 over 6)
#   and the last rounds fly 0.012-0.051 m (median 0.016; the PID 0.038).
# Target-policy smoothing is kept small (0.05, clip 0.1): TD3's 0.2 / 0.5 on motor commands
# blurs the critic so much that the policy never gets precise. The shipped policies were trained
# with the slower schedule in configs/base-utd1.toml, which their configs extend.
DEFAULT_CONFIG = TrainConfig(
    train=TrainSettings(run="quad-hover", algo="td3", steps=100_000, envs=8, eval_every=4_000,
                        eval_episodes=8, eval_online=False, average_rounds=12,
                        curriculum_start=0.3,
                        curriculum_steps=30_000, curriculum_pos_weight=10.0),
    env=EnvConfig(
        aircraft="quadrotor", manoeuvre="hover:duration=10", action_scale=0.5, sim_hz=250.0,
        fine_scale=0.05, init=InitRanges(pos=1.0, att=15.0, vel=0.3, rates=0.3),
        reward=RewardWeights(alive=1.0, pos=2.0, vel=0.1, att=0.5, rate=0.01, action=0.1,
                             smooth=0.5, crash_penalty=10.0, cost_cap=1.0),
    ),
    agent=DDPGConfig(hidden=(64, 64), trim_anchor=True, critic_layer_norm=True,
                     critic_norm_layers=1, q_max=100.0,
                     batch_size=64, actor_lr=1e-3,
                     critic_lr=1e-3, gamma=0.99, tau=0.02, actor_tau=0.005, gradient_steps=0.25,
                     learning_starts=2_000, loss="huber", target_noise=0.05,
                     target_noise_clip=0.1, sigma_init=0.1, sigma_final=0.02,
                     sigma_schedule="linear", sigma_steps=40_000),
)


def resolve_config(path: str | None = None, overrides: dict | None = None,
                   base: TrainConfig | None = None) -> TrainConfig:
    """The default (or `base`) config, then the TOML file, then CLI overrides (nested dicts)."""
    cfg = base or DEFAULT_CONFIG
    data = load_toml(path) if path else {}
    cfg = merge(merge(cfg, data), overrides or {})
    # Switching algo (ddpg <-> td3) applies that preset's fields, except those the file or the
    # flags set explicitly; staying on the base config's algo keeps its tuned values.
    if cfg.train.algo != (base or DEFAULT_CONFIG).train.algo:
        explicit = set(data.get("agent", {})) | set((overrides or {}).get("agent", {}))
        preset = {k: v for k, v in PRESETS[cfg.train.algo].items() if k not in explicit}
        cfg = dataclasses.replace(cfg, agent=dataclasses.replace(cfg.agent, **preset))
    cfg.env.validate()
    samples = cfg.agent.largest_batch * max(1, math.ceil(cfg.agent.gradient_steps * cfg.train.envs))
    if samples > MAX_SAMPLES_PER_STEP:
        raise ValueError(f"agent.batch_size x agent.gradient_steps x train.envs = {samples:,} replay "
                         f"samples per iteration, more than {MAX_SAMPLES_PER_STEP:,}")
    return cfg


def policy_env_settings(env: EnvConfig) -> dict:
    """The env settings a policy's inputs and outputs depend on (`policy_file.ENV_KEYS`); stored
    in policy files so `flightrl eval --policy` builds the same interface."""
    return env_settings_of(env)


# ------------------------------------------------------------------------------ checkpoints
CHECKPOINT_FORMAT = "flightrl-checkpoint-v1"
_CHECKPOINT_KEYS = ("step", "best", "episodes", "agent", "buffer_file", "buffer_capacity", "obs_layout")
BUFFER_FILE = r"buffer-[0-9]+\.npz"  # the replay buffer files in checkpoints/


def load_checkpoint(path: Path) -> dict:
    """A checkpoint dict, or a ValueError naming the file if it is corrupt, not ours, or holds
    a counter below 0, a buffer file outside its folder or a capacity that is not a size."""
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise FileNotFoundError(f"no checkpoint at {path}") from None
    except Exception as e:
        raise ValueError(f"{path}: corrupt or unreadable checkpoint ({type(e).__name__}: {e})") from None
    if not isinstance(ckpt, dict) or ckpt.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"{path}: not a flightrl checkpoint")
    missing = sorted(set(_CHECKPOINT_KEYS) - set(ckpt))
    if missing:
        raise ValueError(f"{path}: corrupt checkpoint (missing {', '.join(missing)})")
    check_count(ckpt["step"], "step", path)
    check_count(ckpt["episodes"], "episodes", path)
    check_score(ckpt["best"], "best", path)
    check_file_name(ckpt["buffer_file"], "buffer_file", BUFFER_FILE, path)
    if check_count(ckpt["buffer_capacity"], "buffer_capacity", path) < 1:
        raise bad(path, "buffer_capacity = 0")
    if not isinstance(ckpt["obs_layout"], list):
        raise bad(path, f"obs_layout is {type(ckpt['obs_layout']).__name__}, not a list")
    if "bar" in ckpt:  # [step, s into training] of the first round at the bar; absent before it
        bar = ckpt["bar"]
        shaped = isinstance(bar, list) and len(bar) == 2
        if shaped:
            check_count(bar[0], "bar step", path)
        wall = bar[1] if shaped else None
        if isinstance(wall, bool) or not isinstance(wall, (int, float)) or not 0.0 <= wall < math.inf:
            raise bad(path, f"bar = {bar!r}, not [step, s into training]")
    return ckpt


# ----------------------------------------------------------------------------------- trainer
def make_env_fn(env_cfg: EnvConfig):
    parent = os.getpid()

    def fn():
        if os.getpid() != parent:  # a worker: Ctrl-C / SIGTERM to the group is the trainer's to handle
            signal.signal(signal.SIGINT, signal.SIG_IGN)
            signal.signal(signal.SIGTERM, signal.SIG_IGN)
        return FlightEnv(config=env_cfg)

    return fn


def eval_score(ev: dict) -> float:
    """Higher is better: success rate first, then low position error (m)."""
    return 10.0 * ev.get("success_rate", 0.0) - ev.get("pos_rmse_m", 1e9)


def eval_args(cfg: TrainConfig) -> tuple:
    """`evaluate_actor`'s arguments after the actor, for a run's training-time rounds."""
    t, e = cfg.train, cfg.env
    settings = policy_env_settings(e)
    if e.origin_agl is not None:  # a reference that descends needs the training start height
        settings["origin_agl"] = e.origin_agl
    return (t.eval_manoeuvre or e.manoeuvre, t.eval_episodes, e.aircraft, t.eval_wind or e.wind,
            settings, dataclasses.asdict(e.init))


class Trainer:
    """One training run: collection, learning, evaluation and checkpoints, as the task of a
    `RunLoop`. `hooks` (`flightrl.training.loop.Hooks`) see every evaluation and can stop the
    run; `after_signal` is the loop's (see `RunLoop`)."""

    def __init__(self, cfg: TrainConfig, run_dir: Path, resume: bool = False,
                 rerun: str = "off", rerun_url: str | None = None, progress: bool = True,
                 hooks: tuple[Hooks, ...] | list[Hooks] = (), after_signal: str = "restore",
                 rerun_options: dict | None = None):
        self.cfg = cfg
        self.run_dir = Path(run_dir)
        self.resume = resume
        self.rerun, self.rerun_url = rerun, rerun_url
        self.rerun_options = dict(rerun_options or {})  # grpc_port, bind, web for RerunSink
        self.progress = progress
        self.hooks = list(hooks)
        self.after_signal = after_signal
        self.ckpt_dir = self.run_dir / "checkpoints"
        self.sink = None  # a RerunSink for eval episodes when rerun != "off"
        self.loop: RunLoop | None = None
        self.collector: Collector | None = None
        self._collecting = False
        self.evaluator: AsyncEvaluator | None = None  # with eval_async, while collecting
        self._snapshots: dict[int, tuple[dict, float]] = {}  # step -> (actor weights, wall s)
        self._done: list[tuple[int, EvalResult]] = []  # finished rounds not yet polled
        # The target actor's weights at the rounds since its first at the bar (average_rounds).
        self.window = RoundWindow(cfg.train.average_rounds) if cfg.train.average_rounds else None
        self.bar: BarWatch | None = None  # installed by run()

    # ------------------------------------------------------------------------------ set-up
    def run(self) -> dict:
        t = self.cfg.train
        cadence = Cadence(t.steps, t.log_every, t.eval_every, t.checkpoint_every,
                          eval_every_s=t.eval_every_s)
        with RunLoop(self.run_dir, cadence, resume=self.resume, progress=self.progress,
                     hooks=self.hooks, after_signal=self.after_signal) as loop:
            self.bar = bar = BarWatch(t.bar_rmse, loop.elapsed, stop=t.stop_at_bar, announce=say)
            loop.hooks.append(bar)
            self.loop = loop
            if self.resume:  # before the checkpoint is read: a live run's files are not ours
                loop.lock()
            step = self._set_up(loop)
            self.collector = Collector([make_env_fn(self.cfg.env) for _ in range(t.envs)], self.agent,
                                       self.buffer, t.env_workers)
            self._collecting = True
            try:
                if t.eval_async and "fork" in mp.get_all_start_methods():
                    self.evaluator = AsyncEvaluator(self.agent.actor_spec(), eval_args(self.cfg),
                                                    inherited=self.collector.connections())
                self._apply_curriculum(step)
                # A resumed run reseeds its envs from (seed, step): env mid-episode state is not saved.
                self.collector.reset([t.seed * 1_000_003 + step + i for i in range(t.envs)])
            except BaseException:
                self.stop(clean=False)
                raise
            step = loop.run(self, step)
            if self.sink is not None:
                self.sink.close()
            summary = loop.summary(step)
            if bar.reached:
                summary["bar"] = {"step": bar.reached[0], "wall_s": bar.reached[1],
                                  "rmse_m": t.bar_rmse, "earlier": bar.earlier}
            return summary

    def _set_up(self, loop: RunLoop) -> int:
        """Agent, buffer (restored on a resume), run directory and log; returns the first step."""
        cfg, t = self.cfg, self.cfg.train
        torch.set_num_threads(t.torch_threads)
        probe = FlightEnv(config=cfg.env)
        obs_dim, act_dim = probe.observation_space.shape[0], probe.action_space.shape[0]
        self.obs_layout = [list(x) for x in probe.obs_layout]
        probe.close()
        if t.eval_manoeuvre:  # a bad spec fails now, not at the first evaluation
            from flightrl.manoeuvres import make

            make(t.eval_manoeuvre)
        if t.eval_wind:
            from flightrl.sim.wind import make_wind

            make_wind(t.eval_wind)
        # With env.privileged the critics see the privileged block too, the actor what a policy
        # file's env gives it (every block before it): an asymmetric actor-critic.
        self.actor_layout = [x for x in self.obs_layout if x[0] != "privileged"]
        most = cfg.env.reward.alive / (1.0 - cfg.agent.gamma) if cfg.agent.gamma < 1 else math.inf
        if cfg.agent.q_max is not None and cfg.agent.q_max < most * (1.0 - 1e-9):
            raise ValueError(f"agent.q_max ({cfg.agent.q_max:g}) is below the most a return can be, "
                             f"env.reward.alive / (1 - agent.gamma) = {most:g}: raise it, or inf for "
                             f"no cap")
        agent = DDPG(obs_dim, act_dim, cfg.agent, seed=t.seed,
                     actor_obs_dim=self.actor_layout[-1][2],
                     anchor=anchor_spec(self.actor_layout) if cfg.agent.trim_anchor else None)
        ckpt = load_checkpoint(self.ckpt_dir / "last.pt") if self.resume else None
        warm = None if self.resume or not t.init_from else self._warm_source(Path(t.init_from))
        capacity = min(t.buffer_size, max(t.steps, t.envs))
        if warm and warm[1] is None and t.init_buffer:
            raise ValueError(f"train.init_buffer = true needs a run directory or checkpoint to take "
                             f"the replay buffer from; {warm[0]} is a policy file")
        if ckpt or (warm and t.init_buffer):
            capacity = (ckpt or warm[1])["buffer_capacity"]
        if capacity < t.envs:
            raise bad(self.ckpt_dir / "last.pt", f"buffer_capacity {capacity} is below train.envs ({t.envs})")
        if cfg.agent.largest_batch > capacity:
            raise ValueError(f"agent.batch_size ({cfg.agent.batch_size}) and late_batch_size "
                             f"({cfg.agent.late_batch_size}) must be <= the replay buffer "
                             f"capacity ({capacity}, train.buffer_size or train.steps)")
        check_replay_memory(capacity, obs_dim, act_dim, cfg.agent.prioritized,
                            shared=t.env_workers >= 1 and not cfg.agent.prioritized)
        buffer = agent.make_buffer(capacity, n_envs=t.envs)
        if t.prefill and not self.resume:  # --- prefill (flightrl.logs.replay) ---
            from flightrl.logs.replay import prefill_buffer

            n_prefill = prefill_buffer(buffer, t.prefill, cfg.env)
            print(f"prefill: {n_prefill:,} transitions from {t.prefill}", file=sys.stderr)
        step, self.best, self.episodes = 0, -math.inf, 0
        if ckpt:
            step, self.best, self.episodes = self._restore(ckpt, agent, buffer)
            if t.init_from:  # a warm-started run explores with its actor from step 0, resumed too
                agent.uniform_until = 0
        elif warm:
            self._warm_start(*warm, agent, buffer if t.init_buffer else None)
        self.agent, self.buffer = agent, buffer
        # After every check above: a refused config leaves no run directory.
        loop.open(None if self.resume else to_toml(cfg), step)
        self._sweep_orphan_buffers(ckpt["buffer_file"] if ckpt else "")
        if self.rerun != "off":
            from flightrl.viz.rerun import RerunSink

            self.sink = RerunSink(self.rerun, directory=self.run_dir / "rerun", url=self.rerun_url,
                                  **self.rerun_options)
        print(buffer.describe(), file=sys.stderr)
        print(f"run {self.run_dir}: {t.algo}, {t.envs} envs, obs {obs_dim}, act {act_dim}, "
              f"{'resuming at step ' + str(step) if step else 'warm-started' if warm else 'from scratch'}",
              file=sys.stderr)
        self._metrics = None
        self._returns: list[float] = []
        return step

    # ------------------------------------------------------------------- the loop's task
    def advance(self, step: int) -> int:
        self.collector.start(step)  # explores with the actor as it is before these updates
        self._metrics = self.agent.train_step(self.buffer, step) or self._metrics  # overlaps with collection
        for ret in self.collector.finish():
            self._returns = (self._returns + [ret])[-20:]
            self.episodes += 1
        return self.cfg.train.envs

    def train_row(self, step: int) -> dict:
        elapsed = self.loop.elapsed()
        row = {k: float(v) for k, v in (self._metrics or {}).items()}
        row.update({f"reward_{k}": v for k, v in self.collector.drain_reward_terms().items()})
        row.update(sps=(step - self.loop.start_step) / max(elapsed, 1e-9), episodes=self.episodes,
                   sigma=self.agent.sigma(step), updates=self.agent.n_updates,
                   ep_return=float(np.mean(self._returns)) if self._returns else None)
        self._apply_curriculum(step)
        return row

    def evaluate(self, step: int) -> EvalResult | None:
        """Evaluate the online actor (`eval_online`) and its Polyak-averaged target
        (`eval_target`), or the average of the target's rounds in its place (`average_rounds`);
        keep the better as `policy.pt` when it beats the best so far. The round's metrics are
        the online actor's when it flies, else the other's. While collecting, with
        `eval_async`, the round flies in the evaluation process and this returns None:
        `poll_evals` hands it over when it is done (a round still in flight is waited for
        first, so the window knows whether the bar was met)."""
        collecting_async = self.evaluator is not None and self._collecting
        if collecting_async:
            self._take(self.evaluator.wait())
        weights = self._round_weights()
        if self.sink is not None:  # the recording flies the actors as they are now
            self._record_eval_episode(step)
        if collecting_async:
            self._snapshots[step] = (weights, self.loop.elapsed())
            self.evaluator.submit(step, weights)
            return None
        wall = self.loop.elapsed()
        evals = fly_round(self.agent.actor_spec(), eval_args(self.cfg), weights)
        return self._finish_round(step, wall, weights, evals)

    def _round_weights(self) -> dict[str, dict]:
        """Copies of the weights this round flies, by actor name."""
        t = self.cfg.train

        def copy(module: torch.nn.Module) -> dict:
            return {n: v.detach().clone() for n, v in module.state_dict().items()}

        weights = {"online": copy(self.agent.actor)} if t.eval_online else {}
        if t.eval_target and self.window is not None and self.window.started:
            self.window.add(self.agent.actor_target.state_dict())  # the window keeps a copy
            weights["average"] = self.window.mean()
        elif t.eval_target:
            weights["target"] = copy(self.agent.actor_target)
        return weights

    def poll_evals(self, wait: bool = False) -> list[tuple[int, EvalResult]]:
        """The evaluation rounds finished since the last call (`wait`: the one in flight too)."""
        if self.evaluator is not None:
            self._take(self.evaluator.wait() if wait else self.evaluator.poll())
        done, self._done = self._done, []
        return done

    def _take(self, finished: tuple[int, dict] | None) -> None:
        if finished is not None:
            step, evals = finished
            weights, wall = self._snapshots.pop(step)
            self._done.append((step, self._finish_round(step, wall, weights, evals)))

    def _finish_round(self, step: int, wall: float, weights: dict, evals: dict) -> EvalResult:
        """Write a round's rows and policy files; `weights` are the actors' at `step`. The
        first round whose target actor is at the bar starts the averaging window."""
        if (self.window is not None and not self.window.started and "target" in evals
                and at_bar(evals["target"], self.cfg.train.bar_rmse)):
            self.window.add(weights["target"])
        for which, ev in evals.items():
            self.loop.log.write("eval", step, actor=which, wall_s=round(wall, 1), **ev)
            self._log_eval_event(step, which, ev)
        save, latest = self.agent.save_policy, next(iter(evals))  # online if it flew
        save(self.run_dir / "policy_last.pt", self._policy_extra(step, evals[latest], actor=latest),
             weights=weights[latest])
        if self.cfg.train.keep_policies:  # for choosing a policy on a validation set later
            (self.run_dir / "rounds").mkdir(exist_ok=True)
            for which, ev in evals.items():
                save(self.run_dir / "rounds" / f"policy-{step}-{which}.pt",
                     self._policy_extra(step, ev, actor=which), weights=weights[which])
        which = max(evals, key=lambda k: eval_score(evals[k]))
        if eval_score(evals[which]) > self.best:
            self.best = eval_score(evals[which])
            save(self.run_dir / "policy.pt", self._policy_extra(step, evals[which], actor=which),
                 weights=weights[which])
        return EvalResult(evals[latest], list(evals.values()), self.best)

    def checkpoint(self, step: int) -> None:
        if self._collecting:
            self.collector.sync_agent()
        self._checkpoint(self.agent, self.buffer, step, self.best, self.episodes)

    def postfix(self, row: dict, ev: dict) -> dict:
        return _postfix(row, ev)

    def stop(self, clean: bool) -> None:
        """Close collection and the evaluation process; a clean stop first fetches the
        collector's exploration state."""
        if self.evaluator is not None:
            self.evaluator.close()
            self.evaluator = None
        if not self._collecting:
            return
        try:
            if clean:
                self.collector.sync_agent()
        finally:
            self._collecting = False
            self.collector.close()

    def final_eval(self, stopped: bool) -> bool:
        """Always, unless a stopped run already has a policy.pt."""
        return not stopped or not (self.run_dir / "policy.pt").exists()

    # ---------------------------------------------------------------------------- pieces
    def _apply_curriculum(self, step: int) -> None:
        t = self.cfg.train
        if t.curriculum_steps <= 0:
            return
        frac = min(1.0, step / t.curriculum_steps)
        scale = t.curriculum_start + (1.0 - t.curriculum_start) * frac
        self.collector.call("set_init_scale", scale)
        if t.curriculum_pos_weight > 0:
            w0 = self.cfg.env.reward.pos
            self.collector.call("set_reward_weight", "pos", w0 + (t.curriculum_pos_weight - w0) * frac)

    def _policy_extra(self, step: int, ev: dict | None = None, actor: str = "online") -> dict:
        e = self.cfg.env
        return {"obs_layout": self.actor_layout, "aircraft": e.aircraft, "manoeuvre": e.manoeuvre,
                "step": step, "algo": self.cfg.train.algo, "env": policy_env_settings(e),
                "actor": actor,
                "eval": {k: v for k, v in (ev or {}).items() if isinstance(v, (int, float))}}

    def _log_eval_event(self, step: int, which: str, ev: dict) -> None:
        """The evaluation's result in the run's Rerun event log."""
        if self.sink is not None:
            self.sink.log_event(
                f"eval at step {step} ({which} actor): success {ev['success_rate']:.0%}, crashes "
                f"{ev['crash_rate']:.0%}, position RMSE {ev['pos_rmse_m']:.3f} m",
                step=step, level="WARN" if ev["crash_rate"] > 0 else "INFO")

    def _record_eval_episode(self, step: int) -> None:
        """Fly the first eval episode again and send it to Rerun with the critic's view of it:
        Q(s, a) and the one-step TD error r + gamma (1 - terminated) Q(s', pi(s')) - Q(s, a)."""
        from flightrl.envs.rollout import rollout

        t, e = self.cfg.train, self.cfg.env
        env = FlightEnv(config=dataclasses.replace(e, manoeuvre=t.eval_manoeuvre or e.manoeuvre,
                                                   wind=t.eval_wind or e.wind, lead_in_s=2.0))
        seen: list[np.ndarray] = []

        def policy(obs):
            seen.append(obs)
            return self.agent.act(obs, deterministic=True)

        log = rollout(env, policy, seed=EVAL_SEED, controller=f"{t.algo}@{step}")
        final = env.observation()
        obs = torch.from_numpy(np.stack(seen + [final]))
        act = torch.from_numpy(log.action.astype(np.float32))
        with torch.no_grad():
            q = self.agent.critic(obs[:-1], act).amin(0)
            q_next = self.agent.critic(obs[1:], self.agent.actor(self.agent.actor_input(obs[1:]))).amin(0)
        done = np.zeros(len(q), np.float32)
        done[-1] = float(log.terminated)
        target = torch.from_numpy(log.reward.astype(np.float32)) + self.cfg.agent.gamma * (
            1 - torch.from_numpy(done)) * q_next
        log.extras.update(q_value=q.numpy().astype(float), td_error=(target - q).numpy().astype(float))
        env.close()
        self.sink.log_episode(log, f"eval-step{step:08d}")

    def _checkpoint(self, agent: DDPG, buffer, step: int, best: float, episodes: int) -> None:
        """Buffer first (new file), then the checkpoint that names it, then drop older buffers."""
        t = self.cfg.train
        buf_name = None
        if t.save_buffer:
            buf_name = f"buffer-{step}.npz"
            buffer.save(self.ckpt_dir / buf_name)
        ckpt = {
            "format": CHECKPOINT_FORMAT, "step": step, "best": best, "episodes": episodes,
            "agent": agent.state_dict(), "buffer_file": buf_name or "",
            "buffer_capacity": buffer.capacity,
            "obs_layout": self.obs_layout, "config_toml": to_toml(self.cfg),
        }
        if self.window is not None:
            ckpt["average_window"] = self.window.state()
        if self.bar is not None and self.bar.reached is not None:
            ckpt["bar"] = list(self.bar.reached)
        atomic.torch_save(ckpt, self.ckpt_dir / "last.pt")
        self._sweep_orphan_buffers(buf_name or "")

    def _sweep_orphan_buffers(self, keep: str) -> None:
        """Remove the buffer files last.pt does not name (an older one, or one written just
        before a full disk or a kill stopped last.pt from naming it)."""
        for old in self.ckpt_dir.glob("buffer-*.npz"):
            if old.name != keep:
                old.unlink(missing_ok=True)

    def _load_agent(self, ckpt: dict, agent: DDPG, path: Path, load) -> None:
        """`load(ckpt["agent"])` after checking all of it against this run's env and agent."""
        if ckpt["obs_layout"] != self.obs_layout:
            raise ValueError(f"{path}: trained for observation layout {ckpt['obs_layout']}, "
                             f"env has {self.obs_layout}")
        check_agent_state(ckpt["agent"], agent, path)
        try:
            load(ckpt["agent"])
        except (ValueError, KeyError, TypeError, IndexError, RuntimeError) as e:
            raise bad(path, str(e).splitlines()[0] if str(e) else type(e).__name__) from None

    @staticmethod
    def _warm_source(source: Path) -> tuple[Path, dict | None]:
        """`train.init_from` (a run directory, a checkpoint file or a policy file): its path
        and checkpoint (None for a policy file)."""
        path = source / "checkpoints" / "last.pt" if source.is_dir() else source
        return (path, None) if is_policy_file(path) else (path, load_checkpoint(path))

    def _warm_start(self, path: Path, ckpt: dict | None, agent: DDPG, buffer=None) -> None:
        """Start `agent` (and `buffer`, with `train.init_buffer`) from another run's checkpoint,
        or its actor alone from a policy file."""
        if ckpt is None:
            policy = load_policy(path)
            check_interface(policy, self.actor_layout, agent.act_dim, self.cfg.env.aircraft, str(path))
            mine = {k: v for k, v in agent.actor_spec().items() if k != "anchor"}
            theirs = {k: policy.spec[k] for k in mine}
            if theirs != mine:
                raise ValueError(f"{path}: its actor is {theirs}, this run's {mine}")
            agent.warm_start_actor(policy.module.state_dict())
            print(f"warm start: the actor of {path}; critics and optimisers fresh", file=sys.stderr)
            return
        self._load_agent(ckpt, agent, path, agent.warm_start)
        loaded = "networks and optimisers"
        if buffer is not None:
            if not ckpt["buffer_file"]:
                raise bad(path, "init_buffer = true, but this checkpoint saved no replay buffer")
            buffer.load(path.parent / ckpt["buffer_file"])
            loaded = f"networks, optimisers and replay buffer ({len(buffer):,} transitions)"
        print(f"warm start: {loaded} from {path} (step {ckpt['step']:,})", file=sys.stderr)

    def _restore(self, ckpt: dict, agent: DDPG, buffer) -> tuple[int, float, int]:
        """Load the checkpoint into the fresh `agent` and `buffer`, after checking all of it."""
        path = self.ckpt_dir / "last.pt"
        self._load_agent(ckpt, agent, path, agent.load_state_dict)
        restored = "agent"
        if ckpt["buffer_file"]:
            buffer.load(self.ckpt_dir / ckpt["buffer_file"])
            restored += f", replay buffer ({len(buffer):,} transitions)"
        else:
            restored += "; the replay buffer was not saved (save_buffer = false): it starts empty"
        if self.window is not None and ckpt.get("average_window"):  # absent: saved before the bar
            try:
                self.window.load(ckpt["average_window"], agent.actor_target.state_dict())
            except ValueError as e:
                raise bad(path, str(e)) from None
            restored += f", the averaging window ({len(self.window)} rounds)"
        if "bar" in ckpt:  # absent: saved before the bar
            self.bar.restore(*ckpt["bar"])
            restored += f"; at the bar since step {ckpt['bar'][0]}"
        print(f"restored {restored} from {path} at step {ckpt['step']}", file=sys.stderr)
        return int(ckpt["step"]), float(ckpt["best"]), int(ckpt["episodes"])


def _postfix(row: dict, ev: dict) -> dict:
    out = {}
    if row.get("ep_return") is not None:
        out["ret"] = f"{row['ep_return']:.0f}"
    if ev:
        out["eval_ok"] = f"{ev['success_rate']:.0%}"
        out["rmse"] = f"{ev['pos_rmse_m']:.3f}"
    return out


# ------------------------------------------------------------------------------- entry point
DISCRETE_ALGOS = ("q-table", "model-vi", "dqn")  # the discrete-control trainer's (flightrl.training.discrete)


def train(config: str | None = None, run: str | None = None, resume: str | None = None,
          overrides: dict | None = None, rerun: str = "off", rerun_url: str | None = None,
          progress: bool = True, after_signal: str = "restore",
          rerun_options: dict | None = None) -> dict:
    """Train from a config (or resume a run directory). Returns a summary dict."""
    if is_discrete_algo(config, resume, overrides):  # q-table | model-vi | dqn
        from flightrl.training.discrete import train as train_discrete

        return train_discrete(config, run, resume, overrides, progress, after_signal=after_signal)
    cfg, run_dir = resolve_run(resolve_config, config, run, resume, overrides)
    trainer = Trainer(cfg, run_dir, resume=bool(resume), rerun=rerun, rerun_url=rerun_url,
                      progress=progress, after_signal=after_signal, rerun_options=rerun_options)
    summary = trainer.run()
    ev = summary["last_eval"]
    if "bar" in summary:
        b = summary["bar"]
        when = "before the resume" if b["earlier"] else f"{b['wall_s']:.1f} s into training"
        print(f"at the bar (no crash, pos RMSE <= {b['rmse_m']:g} m) at step {b['step']}, {when}",
              file=sys.stderr)
    print(f"{'stopped' if summary['interrupted'] else 'finished'} at step {summary['step']} in "
          f"{summary['wall_s']:.0f} s; last eval: success {ev.get('success_rate', 0):.0%}, "
          f"pos RMSE {ev.get('pos_rmse_m', float('nan')):.3f} m; policy: {run_dir / 'policy.pt'}",
          file=sys.stderr)
    print(f"learning curves: flightrl plot {run_dir}", file=sys.stderr)
    return summary


def is_discrete_algo(config: str | None, resume: str | None, overrides: dict | None) -> bool:
    """Whether train.algo (a flag, else the config file, else the resumed run's) is discrete."""
    def algo_of(cfg) -> object:  # malformed sections are resolve_config's to report
        section = cfg.get("train") if isinstance(cfg, dict) else None
        return section.get("algo") if isinstance(section, dict) else None

    algo = algo_of(overrides or {})
    path = Path(resume) / "config.toml" if resume else config
    if algo is None and path and Path(path).is_file():
        algo = algo_of(load_toml(path))
    return isinstance(algo, str) and algo in DISCRETE_ALGOS
