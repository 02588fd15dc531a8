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
continues from the last checkpoint. Evaluation: `eval_episodes` episodes with seeds 10_000 + i,
the greedy controller; `flightrl eval --policy logs/<run>/policy.npz` runs it again.
"""

from __future__ import annotations

import dataclasses
import json
import math
import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

from flightrl import atomic
from flightrl.agents.dqn import DQN, DQNConfig, load_dqn_policy
from flightrl.agents.model_vi import CountModel
from flightrl.agents.qtable import QTable, QTableConfig
from flightrl.training.config import from_dict, load_toml, to_toml
from flightrl.envs import DISCRETE_ENV_IDS
from flightrl.envs.discrete import AltitudeConfig, WaypointsConfig

ALGOS = ("q-table", "model-vi", "dqn")
ENV_CONFIGS = {"flightrl/QuadAltitudeDiscrete-v0": AltitudeConfig,
               "flightrl/QuadWaypointsDiscrete-v0": WaypointsConfig}
EVAL_SEED = 10_000
ALT_HOLD_S = 5.0  # altitude metric: RMS error over the last this many seconds of an episode
ALT_BAR_M = 0.1  # the altitude-hold bar, m RMS (every eval episode)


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
            (min(self.eval_every, self.log_every, self.checkpoint_every) > 0,
             "eval_every, log_every and checkpoint_every must be > 0"),
            (self.eval_episodes >= 1 and self.torch_threads >= 1, "need eval_episodes >= 1, torch_threads >= 1"),
            (bool(self.run) and "/" not in self.run, "run must be a non-empty name without '/'"),
        ]
        for ok, msg in checks:
            if not ok:
                raise ValueError(f"train.{msg}")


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


def make_env(env_id: str, env_cfg) -> gym.Env:
    if env_id not in DISCRETE_ENV_IDS:
        raise ValueError(f"unknown discrete env {env_id!r}; valid: {', '.join(DISCRETE_ENV_IDS)}")
    return gym.make(env_id, config=env_cfg).unwrapped


# --------------------------------------------------------------------------------- evaluation
def evaluate_discrete(policy, env_id: str, env_cfg, episodes: int = 10, seed: int = EVAL_SEED) -> dict:
    """Fly `episodes` episodes (seeds seed + i) with the deterministic `policy(obs) -> action`.

    Returns {success_rate, crash_rate, mean_return, episodes: [...], and per task:
    altitude: hold_rmse_m (mean), hold_rmse_worst_m (each episode's RMS altitude error over its
    last ALT_HOLD_S s); waypoints: waypoints_reached (mean), time_to_complete_s (mean of the
    successful episodes)}. Success: altitude: no crash and hold RMS <= ALT_BAR_M; waypoints:
    the whole course flown."""
    env = make_env(env_id, env_cfg)
    altitude = env_id.startswith("flightrl/QuadAltitude")
    hold_n = int(round(ALT_HOLD_S * env.config.decision_hz))
    eps = []
    for i in range(episodes):
        obs, _ = env.reset(seed=seed + i)
        ret, sq, done, info = 0.0, [], False, {}
        while not done:
            obs, r, term, trunc, info = env.step(policy(obs))
            ret += r
            if altitude:
                sq.append(info["alt_sq_error"])
            done = term or trunc
        crashed = bool(term) and info["termination"] != "course complete"
        ep = {"seed": seed + i, "return": ret, "steps": env.step_index, "crashed": crashed,
              "reason": info["termination"]}
        if altitude:
            rmse = math.sqrt(float(np.mean(sq[-hold_n:]))) if not crashed else math.inf
            ep.update(hold_rmse_m=rmse, success=not crashed and rmse <= ALT_BAR_M)
        else:
            ep.update(success=bool(info["success"]), waypoints_reached=info["waypoints_reached"],
                      time_s=info["t"])
        eps.append(ep)
    env.close()
    out = {"episodes_n": episodes, "success_rate": float(np.mean([e["success"] for e in eps])),
           "crash_rate": float(np.mean([e["crashed"] for e in eps])),
           "mean_return": float(np.mean([e["return"] for e in eps]))}
    if altitude:
        r = [e["hold_rmse_m"] for e in eps]
        out.update(hold_rmse_m=float(np.mean(r)), hold_rmse_worst_m=float(np.max(r)))
    else:
        ok = [e["time_s"] for e in eps if e["success"]]
        out.update(waypoints_reached=float(np.mean([e["waypoints_reached"] for e in eps])),
                   time_to_complete_s=float(np.mean(ok)) if ok else None)
    out["episodes"] = eps
    return out


def _score(ev: dict) -> float:
    """Higher is better: success rate, then (altitude) low error or (waypoints) return."""
    tie = -ev["hold_rmse_m"] if "hold_rmse_m" in ev else 0.01 * ev["mean_return"]
    return 10.0 * ev["success_rate"] + (tie if math.isfinite(tie) else -1e3)


# ----------------------------------------------------------------------------------- policies
class TablePolicy:
    """The deterministic argmax controller of a Q-table: `policy(obs) -> action index`."""

    def __init__(self, q: np.ndarray, extra: dict | None = None):
        self.q, self.extra = np.asarray(q), extra or {}

    def __call__(self, x) -> int:
        return int(np.argmax(self.q[int(x)]))


def load_discrete_policy(path: str | Path):
    """A saved discrete controller (policy.npz from q-table / model-vi, policy.pt from dqn) with
    `.extra` holding env_id and env config. ValueError if the file is neither."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such policy file")
    if path.suffix == ".npz":
        table, extra, _ = QTable.load(path)
        return TablePolicy(table.q, extra)
    return load_dqn_policy(path)


def is_discrete_policy(path: str | Path) -> bool:
    """True for a q-table / model-vi / dqn policy file (what `flightrl eval` routes here)."""
    path = Path(path)
    if not path.is_file():
        return False
    if path.suffix == ".npz":  # a Q-table file states its format (read without pickle)
        from flightrl.agents.qtable import QTABLE_FORMAT

        try:
            with np.load(path, allow_pickle=False) as f:
                return "format" in f.files and str(f["format"]) == QTABLE_FORMAT
        except Exception:
            return False
    if path.suffix != ".pt":
        return False
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception:
        return False
    from flightrl.agents.dqn import DQN_POLICY_FORMAT

    return isinstance(payload, dict) and payload.get("format") == DQN_POLICY_FORMAT


def policy_env(policy) -> tuple[str, object]:
    """(env id, env config) stored in a discrete policy file."""
    extra = getattr(policy, "extra", {}) or {}
    env_id = extra.get("env_id")
    if env_id not in ENV_CONFIGS:
        raise ValueError(f"policy file names no known discrete env (env_id={env_id!r})")
    return env_id, from_dict(ENV_CONFIGS[env_id], extra.get("env", {}), "env")


# ------------------------------------------------------------------------------------ trainer
class DiscreteTrainer:
    """One run of q-table, model-vi or dqn: collection, learning, evaluation, checkpoints."""

    def __init__(self, cfg: DiscreteTrainConfig, run_dir: Path, resume: bool = False, progress: bool = True):
        self.cfg, self.run_dir, self.resume, self.progress = cfg, run_dir, resume, progress
        self.ckpt_dir = run_dir / "checkpoints"
        self._stop: int | None = None

    def _policy_extra(self, step: int, ev: dict | None = None) -> dict:
        return {"env_id": self.cfg.train.env_id, "env": dataclasses.asdict(self.cfg.env),
                "algo": self.cfg.train.algo, "step": step,
                "eval": {k: v for k, v in (ev or {}).items() if isinstance(v, (int, float))}}

    def run(self) -> dict:
        from flightrl.training.offpolicy import MetricsLog, _progress

        cfg, t = self.cfg, self.cfg.train
        torch.set_num_threads(t.torch_threads)
        env = make_env(t.env_id, cfg.env)
        n_actions = env.action_space.n
        dqn = t.algo == "dqn"
        if dqn:
            agent = DQN(env.observation_space.shape[0], n_actions, cfg.agent, seed=t.seed)
            buffer = agent.make_buffer()  # buffer_size, whatever the steps: a resume loads it whole
        else:
            agent = QTable(env.n_states, n_actions, cfg.agent, seed=t.seed)
            model = CountModel(env.n_states, n_actions) if t.algo == "model-vi" else None
            plan_q = np.full_like(agent.q, cfg.agent.q_init)  # model-vi: the latest VI solution
        step, best, episodes = 0, -math.inf, 0
        if self.resume:
            step, best, episodes = self._restore(agent, buffer if dqn else model)
            if t.algo == "model-vi":
                plan_q = model.solve(cfg.agent.gamma, cfg.agent.q_init, cfg.agent.vi_tol, cfg.agent.vi_max_iter)[0]
        self.ckpt_dir.mkdir(parents=True, exist_ok=True)
        if not self.resume:
            atomic.write_bytes(self.run_dir / "config.toml", cfg.to_toml().encode() + b"\n")
        mlog = MetricsLog(self.run_dir / "metrics.jsonl")
        if self.resume:
            mlog.write("resume", step)
        if dqn:
            print(buffer.describe(), file=sys.stderr)
        print(f"run {self.run_dir}: {t.algo} on {t.env_id}, obs {env.observation_space}, "
              f"{n_actions} actions, {'resuming at step ' + str(step) if step else 'from scratch'}",
              file=sys.stderr)
        obs, _ = env.reset(seed=t.seed * 1_000_003 + step)
        ep_ret, returns, last_eval = 0.0, [], {}
        sums: dict[str, float] = {}
        next_log = step + t.log_every
        next_eval = (step // t.eval_every + 1) * t.eval_every
        next_ckpt = (step // t.checkpoint_every + 1) * t.checkpoint_every
        old = self._install_signals()  # Ctrl-C / SIGTERM: checkpoint and stop cleanly
        bar = _progress(t.steps, step, self.progress)
        t0, step0 = time.perf_counter(), step
        try:
            while step < t.steps and self._stop is None:
                if t.algo == "model-vi" and agent.rng.random() >= agent.epsilon(step):
                    u = int(np.argmax(plan_q[obs]))  # epsilon-greedy on the planned table
                    agent.env_step = step
                elif t.algo == "model-vi":
                    u = int(agent.rng.integers(n_actions))
                else:
                    u = agent.explore(obs, step)
                nxt, r, term, trunc, info = env.step(u)
                if dqn:
                    buffer.add(obs, np.float32(u), r, nxt, term, trunc)
                    m = agent.train_step(buffer, step + 1)
                    if m and step + 1 >= next_log:
                        sums.update({k: float(v) for k, v in m.items()})
                else:
                    sums["td_abs"] = sums.get("td_abs", 0.0) + abs(agent.update(obs, u, r, nxt, term))
                    if model is not None:
                        model.add(obs, u, r, nxt, term)
                        if (step + 1) % cfg.agent.plan_every == 0:
                            plan_q = model.solve(cfg.agent.gamma, cfg.agent.q_init, cfg.agent.vi_tol,
                                                 cfg.agent.vi_max_iter)[0]
                obs, ep_ret = nxt, ep_ret + r
                step += 1
                bar.update(1)
                if term or trunc:
                    returns = (returns + [ep_ret])[-20:]
                    ep_ret, episodes = 0.0, episodes + 1
                    obs, _ = env.reset()
                if step >= next_log:
                    row = {"sps": (step - step0) / max(time.perf_counter() - t0, 1e-9), "episodes": episodes,
                           "ep_return": float(np.mean(returns)) if returns else None}
                    if dqn:
                        row.update(sums, epsilon=agent.epsilon(step), updates=agent.n_updates)
                    else:
                        row.update(td_abs=sums.get("td_abs", 0.0) / t.log_every, epsilon=agent.epsilon(step),
                                   visited=int((agent.n > 0).sum()))
                    sums = {}
                    next_log += t.log_every
                    mlog.write("train", step, **row)
                    bar.set_postfix(_postfix(row, last_eval), refresh=False)
                if step >= next_eval or step >= t.steps:
                    next_eval += t.eval_every
                    if t.algo == "model-vi":
                        plan_q = model.solve(cfg.agent.gamma, cfg.agent.q_init, cfg.agent.vi_tol,
                                             cfg.agent.vi_max_iter)[0]
                    last_eval, best = self._eval_round(step, best, agent, plan_q if t.algo == "model-vi" else None,
                                                       mlog, t0)
                    bar.set_postfix(_postfix({}, last_eval), refresh=False)
                if step >= next_ckpt:
                    next_ckpt += t.checkpoint_every
                    self._checkpoint(agent, buffer if dqn else model, step, best, episodes, atomic.torch_save)
                    mlog.write("checkpoint", step)
        finally:
            bar.close()
            env.close()
            for s, h in old.items():
                signal.signal(s, h)
        self._checkpoint(agent, buffer if dqn else model, step, best, episodes, atomic.torch_save)
        mlog.write("checkpoint", step, final=True)
        mlog.close()
        return {"step": step, "wall_s": time.perf_counter() - t0, "interrupted": self._stop is not None,
                "signal": self._stop, "last_eval": last_eval, "best_score": best}

    # -------------------------------------------------------------------------------- pieces
    def _install_signals(self) -> dict:
        old = {}
        for s in (signal.SIGINT, signal.SIGTERM):
            try:
                old[s] = signal.signal(s, lambda n, f: setattr(self, "_stop", n))
            except ValueError:  # not the main thread (e.g. a sweep's trial)
                pass
        return old

    def _eval_round(self, step, best, agent, plan_q, mlog, t0) -> tuple[dict, float]:
        cfg, t = self.cfg, self.cfg.train
        if t.algo == "dqn":
            policy, suffix = agent.greedy, ".pt"
        else:
            q = plan_q if plan_q is not None else agent.q
            policy, suffix = TablePolicy(q), ".npz"
        ev = evaluate_discrete(policy, t.env_id, cfg.env, t.eval_episodes)
        row = {k: v for k, v in ev.items() if k != "episodes"}
        if plan_q is not None:  # model-vi vs Q-learning on the same data
            row.update(_table_gap(plan_q, agent.q, agent.n))
        mlog.write("eval", step, wall_s=round(time.perf_counter() - t0, 1), **row)
        self._save_policy(agent, plan_q, self.run_dir / f"policy_last{suffix}", step, ev)
        if _score(ev) > best:
            best = _score(ev)
            self._save_policy(agent, plan_q, self.run_dir / f"policy{suffix}", step, ev)
        return row, best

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
        if isinstance(agent, DQN):
            path = self.ckpt_dir / "last.pt"
            if not path.is_file():
                raise FileNotFoundError(f"no checkpoint at {path}")
            ckpt = torch.load(path, map_location="cpu", weights_only=True)
            agent.load_state_dict(ckpt["agent"])
            store.load(self.ckpt_dir / "buffer.npz")
            meta = ckpt
        else:
            path = self.ckpt_dir / "last.npz"
            table, meta, arrays = QTable.load(path)
            if table.q.shape != agent.q.shape:
                raise ValueError(f"{path}: table of shape {table.q.shape}, this env needs {agent.q.shape}")
            agent.q[:], agent.n[:] = table.q, table.n
            agent.rng.bit_generator.state = table.rng.bit_generator.state
            if store is not None:
                store.load_arrays(arrays)
        print(f"restored {path} at step {meta['step']}", file=sys.stderr)
        return int(meta["step"]), float(meta["best"]), int(meta["episodes"])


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


def json_safe(v):
    """A copy with inf / nan (a crashed episode's RMSE) as None, so the JSON is strict."""
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, dict):
        return {k: json_safe(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [json_safe(x) for x in v]
    if isinstance(v, np.generic):
        return json_safe(v.item())
    return v


def _postfix(row: dict, ev: dict) -> dict:
    out = {}
    if row.get("ep_return") is not None:
        out["ret"] = f"{row['ep_return']:.1f}"
    if ev:
        out["eval_ok"] = f"{ev['success_rate']:.0%}"
        if "hold_rmse_m" in ev:
            out["rmse"] = f"{ev['hold_rmse_m']:.3f}"
    return out


# ------------------------------------------------------------------------------------- CLI glue
def train(config: str | None = None, run: str | None = None, resume: str | None = None,
          overrides: dict | None = None, progress: bool = True) -> dict:
    """Train (or resume) a discrete-control run; the `flightrl train` entry for ALGOS."""
    overrides = json.loads(json.dumps(overrides or {}))  # a deep copy
    if resume:
        run_dir = Path(resume)
        cfg_path = run_dir / "config.toml"
        if not cfg_path.is_file():
            raise FileNotFoundError(f"--resume {resume}: no config.toml in that run directory")
        cfg = resolve_config(str(cfg_path), overrides)
    else:
        if run:
            overrides.setdefault("train", {})["run"] = run
        cfg = resolve_config(config, overrides)
        run_dir = Path(cfg.train.logdir) / cfg.train.run
        if any((run_dir / "checkpoints").glob("last.*")):
            raise ValueError(f"run directory {run_dir} already has a checkpoint: "
                             f"use --resume {run_dir} or another --run name")
    summary = DiscreteTrainer(cfg, run_dir, resume=bool(resume), progress=progress).run()
    ev = summary["last_eval"]
    name = "policy.pt" if cfg.train.algo == "dqn" else "policy.npz"
    print(f"{'stopped' if summary['interrupted'] else 'finished'} at step {summary['step']} in "
          f"{summary['wall_s']:.0f} s; last eval: success {ev.get('success_rate', 0):.0%}; "
          f"policy: {run_dir / name}", file=sys.stderr)
    return summary


def eval_cli(policy_path: str, episodes: int, seed: int, out: Path | None) -> int:
    """`flightrl eval --policy` for a discrete policy: a table on the terminal and eval.json."""
    policy = load_discrete_policy(policy_path)
    env_id, env_cfg = policy_env(policy)
    t0 = time.perf_counter()
    ev = evaluate_discrete(policy, env_id, env_cfg, episodes, seed)
    print(f"{env_id}, {policy_path} ({policy.extra.get('algo', '?')} at step {policy.extra.get('step', '?')}), "
          f"{episodes} episodes from seed {seed}, deterministic argmax controller")
    keys = [k for k in ev if k != "episodes"]
    for k in keys:
        v = ev[k]
        print(f"  {k:20s} {v:.4g}" if isinstance(v, float) else f"  {k:20s} {v}")
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)

        doc = {"schema": "flightrl.eval-discrete/1", "policy": str(policy_path), "env_id": env_id,
               "env": dataclasses.asdict(env_cfg), "seed": seed, "wall_s": time.perf_counter() - t0, **ev}
        atomic.write_bytes(out / "eval.json", json.dumps(json_safe(doc), indent=1).encode())
        print(f"results: {out / 'eval.json'}")
    return 0
