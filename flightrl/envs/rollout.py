"""Fly one episode with any controller or policy and keep it as a `FlightLog`.

`fly`, `eval`, training-time evaluation and `replay --resimulate` all go through `rollout`, so a
logged flight always holds what is needed to re-simulate it: the env config, the initial state,
the seed and every action.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from flightrl.envs.flight_env import FlightEnv
from flightrl.envs.recording import env_meta, record_step
from flightrl.flightlog import EpisodeRecorder, FlightLog

Policy = Callable[[np.ndarray], np.ndarray]

__all__ = ["Policy", "env_meta", "rollout"]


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
    return rec.finish(
        env_meta(env), seed=seed, controller=controller, initial_state=env.initial_state.as_dict(),
        terminated=bool(terminated), truncated=bool(truncated), reason=info["termination"],
    )
