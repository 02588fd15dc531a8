"""Recording a FlightEnv's episodes as flight logs, and sending them to Rerun.

- `env_meta(env)`: the flight-log metadata that describes an env (and lets `replay` rebuild it).
- `record_step(recorder, env, action, reward, info)`: what one step adds to an `EpisodeRecorder`
  (state, action, reward, reference, look-ahead points, rotor speeds); `flightrl.envs.rollout`
  and the Rerun recorder both record through it, so their logs have the same fields.
- `EpisodeRecording`: records an env's episodes and sends each to a `flightrl.viz.rerun.RerunSink`;
  it is what ``FlightEnv(render_mode="rerun")`` runs (the env calls `begin` at every reset and
  `record` after every step).
- `RerunRecorder`: the same as a `gymnasium.Wrapper`, for an env made without that render mode,
  e.g. ``RerunRecorder(gym.make("flightrl/QuadHover-v0"), mode="save", directory="logs/rrd")``.

Everything here reads the env through its public members only (`state`, `step_index`,
`reference_at`, `lookahead_at`, `prev_action`, `rotor_rpm`, `initial_state`, `config`,
`randomization`).
"""

from __future__ import annotations

import dataclasses
import uuid
from typing import Any

import gymnasium as gym
import numpy as np

from flightrl.flightlog import EpisodeRecorder, FlightLog


def env_meta(env: Any) -> dict:
    """Flight-log metadata that describes an env (and lets `replay` rebuild it). With domain
    randomisation on, ``ic.randomization`` holds the episode's draws (`flightrl.envs.randomize`)."""
    env = env.unwrapped
    cfg = env.config
    ic: dict[str, Any] = {"env_config": dataclasses.asdict(cfg)}
    draws = getattr(env, "randomization", None)
    if draws is not None:
        ic["randomization"] = dict(draws)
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
                   for e in env.wind.events] + phase_events(env),
        "ic": ic,
    }


_PHASES: dict[str, list[tuple[float, str]]] = {}


def phase_events(env: Any) -> list[dict]:
    """The reference's phases (`Reference.phases`: flip start and end, laps, the roll-over into
    inverted flight) as flight-log events of kind "phase", on the episode clock (t s = the
    reference's own time + the lead-in), those within the episode only."""
    env = env.unwrapped
    ref, lead = env.reference, float(env.config.lead_in_s)
    end = env.max_steps * env.dt
    key = f"{type(ref).__name__}/{getattr(ref, 'spec', '')}"
    phases = _PHASES.get(key)
    if phases is None:  # computed once per reference spec (sampling it costs ~ms)
        if len(_PHASES) > 256:
            _PHASES.clear()
        phases = _PHASES[key] = list(ref.phases()) if hasattr(ref, "phases") else []
    out = [{"t": lead, "kind": "phase", "message": f"the reference starts after a {lead:g} s hover"}
           ] if 0.0 < lead < end else []
    out += [{"t": t + lead, "kind": "phase", "message": text}
            for t, text in phases if 0.0 <= t + lead <= end]
    return out


def record_step(rec: EpisodeRecorder, env: Any, action: np.ndarray, reward: float,
                info: dict) -> None:
    """Append the step the env has just taken (with `action`, giving `reward` and `info`)."""
    st, j = env.state, env.step_index
    ref_pos, ref_vel, ref_quat, ref_rates = env.reference_at(j)
    rec.append(
        t=info["t"], pos=st.pos, vel=st.vel, quat=st.quat, rates=st.rates, action=action,
        reward=reward, ref_pos=ref_pos, ref_vel=ref_vel, ref_quat=ref_quat, ref_rates=ref_rates,
        reward_terms=info["reward_terms"], lookahead=env.lookahead_at(j),
        rotor_rpm=env.rotor_rpm(),
    )


class EpisodeRecording:
    """Records a FlightEnv's episodes and sends them to Rerun.

    Each step goes into an `EpisodeRecorder` (`record_step`); `render()` sends the steps not sent
    yet as a live chunk; at the episode end (terminated or truncated), at a reset mid-episode,
    or at `close()`, the episode is finished as one recording named ``<name>_ep<k>``.

    ``kwargs`` (FlightEnv's ``render_kwargs``): ``mode`` (save | serve | connect | off, default
    save), ``directory`` (save; default ``logs/render``), ``url`` (connect), ``port`` (serve gRPC
    port, 0 = any free one), ``bind`` (serve: the address to listen on, default 127.0.0.1),
    ``web`` (serve the web viewer too), ``name`` (episode name prefix; default
    ``<aircraft>_<manoeuvre>_<6 hex>``), ``controller`` (stored in the flight-log metadata).
    The sink is opened at the first data, so an env that never steps writes nothing.
    """

    KEYS = ("mode", "directory", "url", "port", "bind", "web", "name", "controller")

    def __init__(self, env: Any, kwargs: dict) -> None:
        from flightrl.viz.rerun import MODES

        unknown = sorted(set(kwargs) - set(self.KEYS))
        if unknown:
            raise ValueError(f"unknown render_kwargs {unknown}; valid: {list(self.KEYS)}")
        self.mode = str(kwargs.get("mode", "save"))
        if self.mode not in MODES:
            raise ValueError(f"render_kwargs mode must be one of {MODES}, got {self.mode!r}")
        self.kwargs = kwargs
        env = env.unwrapped
        man = str(env.config.manoeuvre).split(":")[0].replace("/", "_").replace(".", "_")
        self.name = str(kwargs.get("name") or f"{env.config.aircraft}_{man}_{uuid.uuid4().hex[:6]}")
        self.env = env
        self.rec = EpisodeRecorder(capacity=env.max_steps + 1)
        self.sink = None
        self.episode = 0
        self.seed: int | None = None
        self.paths: list = []  # .rrd files written (save mode)

    @property
    def episode_name(self) -> str:
        return f"{self.name}_ep{self.episode:04d}"

    def begin(self, seed: int | None) -> None:
        """Called before the env resets: finish an episode left running, note the new seed."""
        if len(self.rec):
            self._finish(False, False, "reset before the end")
        self.seed = seed

    def record(self, reward: float, terminated: bool, truncated: bool, info: dict) -> None:
        """Called after every env step."""
        record_step(self.rec, self.env, self.env.prev_action, reward, info)
        if terminated or truncated:
            self._finish(terminated, truncated, info["termination"])

    def render(self) -> None:
        if len(self.rec):
            self._open().log_chunk(self.rec.view(**self._meta()), self.episode_name)

    def close(self) -> None:
        if len(self.rec):
            self._finish(False, False, "closed before the end")
        if self.sink is not None:
            self.sink.close()
            self.sink = None

    def _meta(self) -> dict:
        return {**env_meta(self.env), "seed": self.seed,
                "controller": str(self.kwargs.get("controller", ""))}

    def _open(self):
        if self.sink is None:
            from flightrl.viz.rerun import DEFAULT_BIND, RerunSink

            kw = self.kwargs
            self.sink = RerunSink(self.mode, directory=kw.get("directory", "logs/render"),
                                  url=kw.get("url"), grpc_port=int(kw.get("port", 9876)),
                                  bind=str(kw.get("bind", DEFAULT_BIND)),
                                  web=bool(kw.get("web", False)))
        return self.sink

    def _finish(self, terminated: bool, truncated: bool, reason: str) -> FlightLog:
        log = self.rec.finish(self._meta(), initial_state=self.env.initial_state.as_dict(),
                              terminated=bool(terminated), truncated=bool(truncated),
                              reason=reason)
        path = self._open().log_episode(log, self.episode_name)
        if path is not None:
            self.paths.append(path)
        self.episode += 1
        return log


class RerunRecorder(gym.Wrapper):
    """Records the episodes of the wrapped FlightEnv to Rerun, as ``render_mode="rerun"`` does.

    Keyword arguments: those of `EpisodeRecording` (mode, directory, url, port, bind, web, name,
    controller). `render()` sends the steps so far to a live viewer; `close()` finishes the
    episode in progress and closes the sink."""

    def __init__(self, env: gym.Env, **kwargs: Any) -> None:
        super().__init__(env)
        self.recording = EpisodeRecording(env.unwrapped, kwargs)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        self.recording.begin(seed)
        return self.env.reset(seed=seed, options=options)

    def step(self, action):
        out = self.env.step(action)
        self.recording.record(out[1], out[2], out[3], out[4])
        return out

    def render(self) -> None:
        self.recording.render()

    def close(self) -> None:
        self.recording.close()
        super().close()
