"""`flightrl train --algo q-table | model-vi | dqn`: Q-learning on the discrete-control envs.

    flightrl train --algo q-table  [--env flightrl/QuadAltitudeDiscrete-v0] [--steps N] ...
    flightrl train --algo model-vi --env flightrl/QuadWaypointsDiscrete-v0
    flightrl train --algo dqn --config FILE.toml

One env, one decision at a time (steps count decisions). The config has the same three tables
as `flightrl train`: `[train]` (`DiscreteTrainSettings`), `[env]` (the env's `AltitudeConfig` or
`WaypointsConfig`) and `[agent]` (`QTableConfig` for q-table and model-vi, `DQNConfig` for dqn);
unknown keys are errors that name the key.

- q-table: tabular Q-learning on the env's binned state (`observation = "index"`).
- model-vi: the same exploratory data builds a count model P^(x'|x,u), solved by value
  iteration every `plan_every` steps; a Q-learning table learns from the same transitions, and
  every evaluation logs how far apart the two tables are (`q_gap_*`).
- dqn: DQN on the continuous observation.

`logs/<run>/`: `config.toml`, `metrics.jsonl` (kinds "train", "eval", "checkpoint"),
`checkpoints/last.*` (everything needed to resume: table and counts, or networks, optimiser and
replay buffer; RNG states; step), `policy.npz` (q-table, model-vi) or `policy.pt` (dqn): the
best deterministic argmax controller by evaluation, and `policy_last.*`. `--resume logs/<run>`
continues from the last checkpoint. Evaluation (`flightrl.evaluation.discrete`):
`eval_episodes` episodes with seeds 10_000 + i, the greedy controller; `flightrl eval --policy
logs/<run>/policy.npz` runs it again. The loop (signals, run directory and lock, metrics.jsonl,
cadence) is `flightrl.training.loop.RunLoop`; `DiscreteTrainer` is its task.
"""

from __future__ import annotations

import dataclasses
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from flightrl import atomic
from flightrl.agents.discrete_policy import TablePolicy, load_discrete_policy  # noqa: F401  (load_discrete_policy: re-exported)
from flightrl.agents.dqn import DQN, DQNConfig
from flightrl.agents.model_vi import CountModel
from flightrl.agents.qtable import QTable, QTableConfig
from flightrl.envs.discrete import AltitudeConfig, WaypointsConfig
from flightrl.evaluation.discrete import (  # noqa: F401  (ALT_BAR_M, ALT_HOLD_S, EVAL_SEED, json_safe: re-exported)
    ALT_BAR_M,
    ALT_HOLD_S,
    ENV_CONFIGS,
    EVAL_SEED,
    evaluate_discrete,
    json_safe,
    make_env,
)
from flightrl.training.checkpoint import bad, check_agent_state, check_count, check_score
from flightrl.training.config import from_dict, load_toml, to_toml
from flightrl.training.loop import (
    MAX_EVAL_EPISODES,
    MAX_STEPS,
    MAX_TORCH_THREADS,
    Cadence,
    EvalResult,
    Hooks,
    RunLoop,
    check_settings,
    resolve_run,
)

ALGOS = ("q-table", "model-vi", "dqn")


@dataclass
class DiscreteTrainSettings:
    """The discrete trainer's settings. Steps count env decisions."""

    run: str = "quad-altitude-q"
    algo: str = "q-table"
    env_id: str = "flightrl/QuadAltitudeDiscrete-v0"
    steps: int = 50_000
    seed: int = 0
    eval_every: int = 5_000
    eval_episodes: int = 10
    log_every: int = 1_000
    checkpoint_every: int = 10_000
    torch_threads: int = 1
    logdir: str = "logs"

    def __post_init__(self) -> None:
        checks = [
            (self.algo in ALGOS, f"algo must be one of {', '.join(ALGOS)}"),
            (self.env_id in ENV_CONFIGS, f"env_id must be one of {', '.join(ENV_CONFIGS)}"),
            (self.steps > 0 and self.seed >= 0, "need steps > 0 and seed >= 0"),
            (self.steps <= MAX_STEPS,
             f"steps must be in 1..{MAX_STEPS:,} (MAX_STEPS), got {self.steps:,}"),
            (min(self.eval_every, self.log_every, self.checkpoint_every) > 0,
             "eval_every, log_every and checkpoint_every must be > 0"),
            (self.eval_episodes >= 1 and self.torch_threads >= 1, "need eval_episodes >= 1, torch_threads >= 1"),
            (self.eval_episodes <= MAX_EVAL_EPISODES,
             f"eval_episodes must be <= {MAX_EVAL_EPISODES:,}, got {self.eval_episodes:,}"),
            (self.torch_threads <= MAX_TORCH_THREADS,
             f"torch_threads must be <= {MAX_TORCH_THREADS}, got {self.torch_threads}"),
        ]
        check_settings(checks, self.run)


@dataclass
class DiscreteTrainConfig:
    train: DiscreteTrainSettings
    env: AltitudeConfig | WaypointsConfig
    agent: QTableConfig | DQNConfig

    def to_toml(self) -> str:
        return "\n\n".join(to_toml(getattr(self, k), k) for k in ("train", "env", "agent"))


def resolve_config(path: str | None = None, overrides: dict | None = None) -> DiscreteTrainConfig:
    """Defaults, then the TOML file, then `overrides` ({"train": {...}, "env": {...}, "agent": {...}})."""
    data = load_toml(path) if path else {}
    overrides = overrides or {}
    unknown = sorted(set(data) - {"train", "env", "agent"}) + sorted(set(overrides) - {"train", "env", "agent"})
    if unknown:
        raise ValueError(f"unknown config table {unknown[0]!r}; valid: train, env, agent")
    t = from_dict(DiscreteTrainSettings, {**data.get("train", {}), **overrides.get("train", {})}, "train")
    if "run" not in data.get("train", {}) and "run" not in overrides.get("train", {}):
        short = {"flightrl/QuadAltitudeDiscrete-v0": "altitude", "flightrl/QuadWaypointsDiscrete-v0": "waypoints"}
        t = dataclasses.replace(t, run=f"quad-{short[t.env_id]}-{t.algo}")
    env = from_dict(ENV_CONFIGS[t.env_id], {**data.get("env", {}), **overrides.get("env", {})}, "env")
    agent_cls = DQNConfig if t.algo == "dqn" else QTableConfig
    agent = from_dict(agent_cls, {**data.get("agent", {}), **overrides.get("agent", {})}, "agent")
    if t.algo != "dqn":
        env = dataclasses.replace(env, observation="index")
    else:
        env = dataclasses.replace(env, observation="continuous")
    if getattr(env, "actions", "discrete") != "discrete":
        raise ValueError("env.actions must be 'discrete' for q-table, model-vi and dqn")
    return DiscreteTrainConfig(t, env, agent)


def _score(ev: dict) -> float:
    """Higher is better: success rate, then (altitude) low error or (waypoints) return."""
    tie = -ev["hold_rmse_m"] if "hold_rmse_m" in ev else 0.01 * ev["mean_return"]
    return 10.0 * ev["success_rate"] + (tie if math.isfinite(tie) else -1e3)


# ------------------------------------------------------------------------------------ trainer
class DiscreteTrainer:
    """One run of q-table, model-vi or dqn: collection, learning, evaluation and checkpoints, as
    the task of a `RunLoop` (`hooks` and `after_signal` as the loop's)."""

    def __init__(self, cfg: DiscreteTrainConfig, run_dir: Path, resume: bool = False, progress: bool = True,
                 hooks: tuple[Hooks, ...] | list[Hooks] = (), after_signal: str = "restore"):
        self.cfg, self.run_dir, self.resume, self.progress = cfg, Path(run_dir), resume, progress
        self.hooks, self.after_signal = list(hooks), after_signal
        self.ckpt_dir = self.run_dir / "checkpoints"
        self.loop: RunLoop | None = None

    def _policy_extra(self, step: int, ev: dict | None = None) -> dict:
        return {"env_id": self.cfg.train.env_id, "env": dataclasses.asdict(self.cfg.env),
                "algo": self.cfg.train.algo, "step": step,
                "eval": {k: v for k, v in (ev or {}).items() if isinstance(v, (int, float))}}

    def run(self) -> dict:
        cfg, t = self.cfg, self.cfg.train
        cadence = Cadence(t.steps, t.log_every, t.eval_every, t.checkpoint_every, eval_at_last_step=True)
        with RunLoop(self.run_dir, cadence, resume=self.resume, progress=self.progress,
                     hooks=self.hooks, after_signal=self.after_signal) as loop:
            self.loop = loop
            if self.resume:  # before the checkpoint is read
                loop.lock()
            torch.set_num_threads(t.torch_threads)
            self.env = make_env(t.env_id, cfg.env)
            try:
                step = self._set_up(loop)
            except BaseException:
                self.env.close()
                raise
            step = loop.run(self, step)
            return loop.summary(step)

    def _set_up(self, loop: RunLoop) -> int:
        cfg, t, env = self.cfg, self.cfg.train, self.env
        self.n_actions = env.action_space.n
        self.dqn = dqn = t.algo == "dqn"
        self.model = self.buffer = self.plan_q = None
        if dqn:
            self.agent = DQN(env.observation_space.shape[0], self.n_actions, cfg.agent, seed=t.seed)
            self.buffer = self.agent.make_buffer()  # buffer_size, whatever the steps: a resume loads it whole
        else:
            self.agent = QTable(env.n_states, self.n_actions, cfg.agent, seed=t.seed)
            self.model = CountModel(env.n_states, self.n_actions) if t.algo == "model-vi" else None
            self.plan_q = np.full_like(self.agent.q, cfg.agent.q_init)  # model-vi: the latest VI solution
        step, self.best, self.episodes = 0, -math.inf, 0
        if self.resume:
            step, self.best, self.episodes = self._restore(self.agent, self.buffer if dqn else self.model)
            if t.algo == "model-vi":
                self.plan_q = self._solve()
        loop.best_score = self.best
        loop.open(None if self.resume else cfg.to_toml(), step)
        if dqn:
            print(self.buffer.describe(), file=sys.stderr)
        print(f"run {self.run_dir}: {t.algo} on {t.env_id}, obs {env.observation_space}, "
              f"{self.n_actions} actions, {'resuming at step ' + str(step) if step else 'from scratch'}",
              file=sys.stderr)
        self.obs, _ = env.reset(seed=t.seed * 1_000_003 + step)
        self.ep_ret, self.returns = 0.0, []
        self.sums: dict[str, float] = {}
        return step

    def _solve(self) -> np.ndarray:
        a = self.cfg.agent
        return self.model.solve(a.gamma, a.q_init, a.vi_tol, a.vi_max_iter)[0]

    # ------------------------------------------------------------------- the loop's task
    def advance(self, step: int) -> int:
        t, agent, env = self.cfg.train, self.agent, self.env
        obs = self.obs
        if t.algo == "model-vi" and agent.rng.random() >= agent.epsilon(step):
            u = int(np.argmax(self.plan_q[obs]))  # epsilon-greedy on the planned table
            agent.env_step = step
        elif t.algo == "model-vi":
            u = int(agent.rng.integers(self.n_actions))
        else:
            u = agent.explore(obs, step)
        nxt, r, term, trunc, info = env.step(u)
        if self.dqn:
            self.buffer.add(obs, np.float32(u), r, nxt, term, trunc)
            m = agent.train_step(self.buffer, step + 1)
            if m and step + 1 >= self.loop.next_log:
                self.sums.update({k: float(v) for k, v in m.items()})
        else:
            self.sums["td_abs"] = self.sums.get("td_abs", 0.0) + abs(agent.update(obs, u, r, nxt, term))
            if self.model is not None:
                self.model.add(obs, u, r, nxt, term)
                if (step + 1) % self.cfg.agent.plan_every == 0:
                    self.plan_q = self._solve()
        self.obs, self.ep_ret = nxt, self.ep_ret + r
        if term or trunc:
            self.returns = (self.returns + [self.ep_ret])[-20:]
            self.ep_ret, self.episodes = 0.0, self.episodes + 1
            self.obs, _ = env.reset()
        return 1

    def train_row(self, step: int) -> dict:
        agent, t = self.agent, self.cfg.train
        row = {"sps": (step - self.loop.start_step) / max(self.loop.elapsed(), 1e-9), "episodes": self.episodes,
               "ep_return": float(np.mean(self.returns)) if self.returns else None}
        if self.dqn:
            row.update(self.sums, epsilon=agent.epsilon(step), updates=agent.n_updates)
        else:
            row.update(td_abs=self.sums.get("td_abs", 0.0) / t.log_every, epsilon=agent.epsilon(step),
                       visited=int((agent.n > 0).sum()))
        self.sums = {}
        return row

    def evaluate(self, step: int) -> EvalResult:
        if self.cfg.train.algo == "model-vi":
            self.plan_q = self._solve()
        row = self._eval_round(step, self.plan_q if self.cfg.train.algo == "model-vi" else None)
        return EvalResult(row, [row], self.best)

    def checkpoint(self, step: int) -> None:
        self._checkpoint(self.agent, self.buffer if self.dqn else self.model, step, self.best,
                         self.episodes, atomic.torch_save)

    def postfix(self, row: dict, ev: dict) -> dict:
        return _postfix(row, ev)

    def stop(self, clean: bool) -> None:
        self.env.close()

    def final_eval(self, stopped: bool) -> bool:
        return False  # the loop evaluated at the last step

    def poll_evals(self, wait: bool) -> list:
        return []  # every round is evaluated in the loop

    # -------------------------------------------------------------------------------- pieces
    def _eval_round(self, step: int, plan_q) -> dict:
        cfg, t, agent = self.cfg, self.cfg.train, self.agent
        if t.algo == "dqn":
            policy, suffix = agent.greedy, ".pt"
        else:
            q = plan_q if plan_q is not None else agent.q
            policy, suffix = TablePolicy(q), ".npz"
        ev = evaluate_discrete(policy, t.env_id, cfg.env, t.eval_episodes)
        row = {k: v for k, v in ev.items() if k != "episodes"}
        if plan_q is not None:  # model-vi vs Q-learning on the same data
            row.update(_table_gap(plan_q, agent.q, agent.n))
        self.loop.log.write("eval", step, wall_s=round(self.loop.elapsed(), 1), **row)
        self._save_policy(agent, plan_q, self.run_dir / f"policy_last{suffix}", step, ev)
        if _score(ev) > self.best:
            self.best = _score(ev)
            self._save_policy(agent, plan_q, self.run_dir / f"policy{suffix}", step, ev)
        return row

    def _save_policy(self, agent, plan_q, path: Path, step: int, ev: dict) -> None:
        extra = self._policy_extra(step, ev)
        if isinstance(agent, DQN):
            agent.save_policy(path, extra)
        elif plan_q is not None:
            table = QTable(agent.n_states, agent.n_actions, agent.cfg)
            table.q[:] = plan_q
            table.save(path, extra)
        else:
            agent.save(path, extra)

    def _checkpoint(self, agent, store, step, best, episodes, torch_save) -> None:
        meta = {"step": step, "best": best, "episodes": episodes}
        if isinstance(agent, DQN):
            store.save(self.ckpt_dir / "buffer.npz")
            torch_save({"agent": agent.state_dict(), **meta}, self.ckpt_dir / "last.pt")
        else:
            agent.save(self.ckpt_dir / "last.npz", meta, store.arrays() if store is not None else None)

    def _restore(self, agent, store) -> tuple[int, float, int]:
        """Load the last checkpoint into the fresh `agent` (and buffer or model), after checking
        its counters, shapes and values."""
        if isinstance(agent, DQN):
            path = self.ckpt_dir / "last.pt"
            if not path.is_file():
                raise FileNotFoundError(f"no checkpoint at {path}")
            try:
                ckpt = torch.load(path, map_location="cpu", weights_only=True)
            except Exception as e:
                raise ValueError(f"{path}: corrupt or unreadable checkpoint ({type(e).__name__}: {e})") from None
            if not isinstance(ckpt, dict) or not {"agent", "step", "best", "episodes"} <= set(ckpt):
                raise ValueError(f"{path}: not a flightrl dqn checkpoint")
            meta = self._check_meta(ckpt, path)
            check_agent_state(ckpt["agent"], agent, path)
            try:
                agent.load_state_dict(ckpt["agent"])
            except (ValueError, KeyError, TypeError, IndexError, RuntimeError) as e:
                raise bad(path, str(e).splitlines()[0] if str(e) else type(e).__name__) from None
            store.load(self.ckpt_dir / "buffer.npz")
        else:
            path = self.ckpt_dir / "last.npz"
            table, meta, arrays = QTable.load(path)
            meta = self._check_meta(meta, path)
            if table.q.shape != agent.q.shape:
                raise ValueError(f"{path}: table of shape {table.q.shape}, this env needs {agent.q.shape}")
            if np.any(table.n < 0):
                raise bad(path, "the visit counts hold negative values")
            agent.q[:], agent.n[:] = table.q, table.n
            agent.rng.bit_generator.state = table.rng.bit_generator.state
            if store is not None:
                store.load_arrays(arrays)
        print(f"restored {path} at step {meta['step']}", file=sys.stderr)
        return int(meta["step"]), float(meta["best"]), int(meta["episodes"])

    @staticmethod
    def _check_meta(meta, path: Path) -> dict:
        if not isinstance(meta, dict) or not {"step", "best", "episodes"} <= set(meta):
            raise bad(path, "step, best or episodes missing")
        check_count(meta["step"], "step", path)
        check_count(meta["episodes"], "episodes", path)
        check_score(meta["best"], "best", path)
        return meta


def _table_gap(q_plan: np.ndarray, q_learn: np.ndarray, n: np.ndarray) -> dict:
    """How close the model-vi table is to the Q-learning one, over the visited pairs."""
    seen = n > 0
    if not seen.any():
        return {}
    d = np.abs(q_plan - q_learn)[seen]
    states = seen.any(axis=1)
    agree = np.argmax(q_plan[states], 1) == np.argmax(q_learn[states], 1)
    return {"q_gap_max": float(d.max()), "q_gap_mean": float(d.mean()),
            "q_gap_rel": float(d.mean() / max(np.abs(q_plan[seen]).mean(), 1e-12)),
            "greedy_agree": float(agree.mean()), "visited_pairs": int(seen.sum())}


def _postfix(row: dict, ev: dict) -> dict:
    out = {}
    if row.get("ep_return") is not None:
        out["ret"] = f"{row['ep_return']:.1f}"
    if ev:
        out["eval_ok"] = f"{ev['success_rate']:.0%}"
        if "hold_rmse_m" in ev:
            out["rmse"] = f"{ev['hold_rmse_m']:.3f}"
    return out


# ----------------------------------------------------------------------------------- entry
def train(config: str | None = None, run: str | None = None, resume: str | None = None,
          overrides: dict | None = None, progress: bool = True, after_signal: str = "restore") -> dict:
    """Train (or resume) a discrete-control run; the `flightrl train` entry for ALGOS."""
    cfg, run_dir = resolve_run(resolve_config, config, run, resume, overrides)
    summary = DiscreteTrainer(cfg, run_dir, resume=bool(resume), progress=progress,
                              after_signal=after_signal).run()
    ev = summary["last_eval"]
    name = "policy.pt" if cfg.train.algo == "dqn" else "policy.npz"
    print(f"{'stopped' if summary['interrupted'] else 'finished'} at step {summary['step']} in "
          f"{summary['wall_s']:.0f} s; last eval: success {ev.get('success_rate', 0):.0%}; "
          f"policy: {run_dir / name}", file=sys.stderr)
    return summary
