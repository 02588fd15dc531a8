"""Fly one episode with any controller or policy and keep it as a `FlightLog`.

`fly`, `eval`, training-time evaluation and `replay --resimulate` all go through `rollout`, so a
logged flight always holds what is needed to re-simulate it: the env config, the initial state,
the seed and every action.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np

from flightrl.envs.flight_env import FlightEnv
from flightrl.flightlog import EpisodeRecorder, FlightLog
from flightrl.evaluation.metrics import Track

Policy = Callable[[np.ndarray], np.ndarray]


def env_meta(env: FlightEnv) -> dict:
    """Flight-log metadata that describes an env (and lets `replay` rebuild it)."""
    cfg = env.config
    return {
        "aircraft": cfg.aircraft,
        "manoeuvre": getattr(env.reference, "spec", cfg.manoeuvre),
        "wind_spec": env.wind.spec,
        "sim_rate_hz": cfg.sim_hz,
        "agent_rate_hz": cfg.agent_hz,
        "action_names": list(env.spec_aircraft.control_names),
        "vehicle": dict(env.spec_aircraft.geometry),
        "events": [{"t": float(e.t_start), "kind": e.kind,  # the wind runs on the episode clock
                    "message": f"{e.kind}: {e.peak_mps:g} m/s from {e.dir_deg:g} deg"}
                   for e in env.wind.events],
        "ic": {"env_config": dataclasses.asdict(cfg)},
    }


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
    k, s = env.config.lookahead, env.stride
    rpm_nodes = [env.sim.node(p) for p in env.spec_aircraft.rpm_props]
    terminated = truncated = False
    while not (terminated or truncated):
        action = np.clip(np.asarray(policy(obs), dtype=np.float64), -1.0, 1.0)
        obs, reward, terminated, truncated, info = env.step(action)
        st, i = env.state, env.step_index
        ref = env._ref
        j = min(i, env.max_steps)
        rec.append(
            t=info["t"], pos=st.pos, vel=st.vel, quat=st.quat, rates=st.rates, action=action,
            reward=reward, ref_pos=ref["pos"][j], ref_vel=ref["vel"][j], ref_quat=ref["quat"][j],
            ref_rates=ref["rates"][j], reward_terms=info["reward_terms"],
            lookahead=ref["pos"][j + s: j + s * k + 1: s],
            rotor_rpm=np.array([n.get_double_value() for n in rpm_nodes]) if rpm_nodes else None,
        )
        if on_step is not None:
            on_step(env, rec)
    return rec.finish(
        env_meta(env), seed=seed, controller=controller, initial_state=env.initial_state.as_dict(),
        terminated=bool(terminated), truncated=bool(truncated), reason=info["termination"],
    )


def track(log: FlightLog, lead_in_s: float = 0.0) -> Track:
    """The metrics view of a flight log, without the first `lead_in_s` seconds."""
    tr = Track(
        t=log.t, pos=log.pos, ref_pos=log.ref_pos, vel=log.vel, ref_vel=log.ref_vel,
        quat=log.quat, ref_quat=log.ref_quat, rates=log.rates, ref_rates=log.ref_rates,
        action=log.action, hover_action=np.zeros(log.action.shape[1]),
        crashed=bool(log.terminated), reason=log.reason,
    )
    if lead_in_s > 0:
        tr = tr.window(lead_in_s, float(log.t[-1]) + 1.0)
    return tr
