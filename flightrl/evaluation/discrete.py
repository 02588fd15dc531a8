"""Evaluation of discrete-control policies (q-table, model-vi, dqn) on their own envs.

`evaluate_discrete(policy, env_id, env_cfg)` flies deterministic episodes and returns the
task's metrics; `eval_cli` is `flightrl eval --policy` for such a policy file (the file says
which env it was trained on: `policy_env`).
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
import typing
from pathlib import Path

import gymnasium as gym
import numpy as np

from flightrl import atomic
from flightrl.agents.discrete_policy import load_discrete_policy
from flightrl.envs import DISCRETE_ENV_IDS
from flightrl.envs.discrete import AltitudeConfig, WaypointsConfig
from flightrl.evaluation.report import json_safe

ENV_CONFIGS = {"flightrl/QuadAltitudeDiscrete-v0": AltitudeConfig,
               "flightrl/QuadWaypointsDiscrete-v0": WaypointsConfig}
EVAL_SEED = 10_000
ALT_HOLD_S = 5.0  # altitude metric: RMS error over the last this many seconds of an episode
ALT_BAR_M = 0.1  # the altitude-hold bar, m RMS (every eval episode)


def make_env(env_id: str, env_cfg) -> gym.Env:
    if env_id not in DISCRETE_ENV_IDS:
        raise ValueError(f"unknown discrete env {env_id!r}; valid: {', '.join(DISCRETE_ENV_IDS)}")
    return gym.make(env_id, config=env_cfg).unwrapped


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


def _field_value(value, tp, key: str):
    """`value` checked against a field type of the env configs (numbers, strings, flags and
    tuples of numbers)."""
    origin = typing.get_origin(tp)
    if origin is tuple or tp is tuple:
        if not isinstance(value, (list, tuple)):
            raise ValueError(f"{key}: expected a list, got {value!r}")
        inner = (typing.get_args(tp) or (float,))[0]
        return tuple(_field_value(v, inner, f"{key}[{i}]") for i, v in enumerate(value))
    if tp is bool:
        ok = isinstance(value, bool)
    elif tp is int:
        ok = isinstance(value, int) and not isinstance(value, bool)
    elif tp is float:
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
    elif tp is str:
        ok = isinstance(value, str)
    else:
        ok = True
    if not ok:
        raise ValueError(f"{key}: expected {getattr(tp, '__name__', tp)}, got {value!r}")
    return value


def policy_env(policy) -> tuple[str, object]:
    """(env id, env config) stored in a discrete policy file."""
    extra = getattr(policy, "extra", {}) or {}
    env_id = extra.get("env_id")
    if env_id not in ENV_CONFIGS:
        raise ValueError(f"policy file names no known discrete env (env_id={env_id!r})")
    cls, data = ENV_CONFIGS[env_id], extra.get("env", {})
    if not isinstance(data, dict):
        raise ValueError(f"policy file's env config is {type(data).__name__}, not a table")
    hints = typing.get_type_hints(cls)
    unknown = sorted(set(data) - set(hints))
    if unknown:
        raise ValueError(f"unknown config key 'env.{unknown[0]}'; valid keys here: {', '.join(hints)}")
    kwargs = {k: _field_value(v, hints[k], f"env.{k}") for k, v in data.items()}
    try:
        return env_id, cls(**kwargs)
    except (TypeError, ValueError) as e:
        raise ValueError(f"env: {e}") from None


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
