"""Fly one episode with any controller or policy and keep it as a `FlightLog`.

`fly`, `eval`, training-time evaluation and `replay --resimulate` all go through `rollout`, so a
logged flight always holds what is needed to re-simulate it: the env config, the initial state,
the seed and every action.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from flightrl.envs.flight_env import FlightEnv
from flightrl.envs.recording import env_meta, record_step
from flightrl.flightlog import EpisodeRecorder, FlightLog

Policy = Callable[[np.ndarray], np.ndarray]
BatchPolicy = Callable[[np.ndarray], np.ndarray]  # (k, obs_dim) -> (k, act_dim)

__all__ = ["BatchPolicy", "Policy", "env_meta", "rollout", "rollouts"]


def rollout(env: FlightEnv, policy: Policy, seed: int | None, controller: str = "",
            on_step: Callable[[FlightEnv, EpisodeRecorder], None] | None = None) -> FlightLog:
    """Fly one episode from `env.reset(seed=seed)` with `policy(obs) -> action` and return its
    log. Policies with a `reset()` method are reset first. `on_step(env, recorder)` is called
    after every step (live streaming uses it)."""
    env = env.unwrapped
    obs, info = env.reset(seed=seed)
    if hasattr(policy, "reset"):
        policy.reset()
    rec = EpisodeRecorder(capacity=env.max_steps + 1)
    terminated = truncated = False
    while not (terminated or truncated):
        action = np.clip(np.asarray(policy(obs), dtype=np.float64), -1.0, 1.0)
        obs, reward, terminated, truncated, info = env.step(action)
        record_step(rec, env, action, reward, info)
        if on_step is not None:
            on_step(env, rec)
    return _finish(rec, env, seed, controller, terminated, truncated, info)


def rollouts(envs: Sequence[FlightEnv], policy: BatchPolicy, seeds: Sequence[int],
             controller: str = "") -> list[FlightLog]:
    """Fly one episode in each of `envs` (env i from `reset(seed=seeds[i])`) in lockstep, with
    one call of `policy` per step on the stacked observations of the episodes still flying.
    Each log is the one `rollout` would give for the same actions; a policy that is a batched
    network gives the same actions up to float rounding."""
    envs = [e.unwrapped for e in envs]
    obs = [env.reset(seed=s)[0] for env, s in zip(envs, seeds, strict=True)]
    recs = [EpisodeRecorder(capacity=env.max_steps + 1) for env in envs]
    logs: list[FlightLog | None] = [None] * len(envs)
    flying = list(range(len(envs)))
    while flying:
        actions = np.clip(np.asarray(policy(np.stack([obs[i] for i in flying])), dtype=np.float64),
                          -1.0, 1.0)
        still = []
        for i, action in zip(flying, actions, strict=True):
            obs[i], reward, terminated, truncated, info = envs[i].step(action)
            record_step(recs[i], envs[i], action, reward, info)
            if terminated or truncated:
                logs[i] = _finish(recs[i], envs[i], seeds[i], controller, terminated, truncated, info)
            else:
                still.append(i)
        flying = still
    return logs


def _finish(rec: EpisodeRecorder, env: FlightEnv, seed: int | None, controller: str,
            terminated: bool, truncated: bool, info: dict) -> FlightLog:
    return rec.finish(
        env_meta(env), seed=seed, controller=controller, initial_state=env.initial_state.as_dict(),
        terminated=bool(terminated), truncated=bool(truncated), reason=info["termination"],
    )
