"""What an evaluation flies, resolved once: a classical controller, a policy file, a loaded
policy or a factory.

`resolve_agent(source)` turns any of

- a controller name ("pid", `flightrl.control.registry.CONTROLLERS`);
- a policy file path (a `os.PathLike`, or a string that looks like a path), or a switcher file
  (`.toml`, `flightrl.evaluation.switcher`: one policy per airshow piece);
- a loaded policy (`flightrl.agents.policy_file.load_policy`);
- a callable `factory(env) -> policy` (to evaluate a bare `policy(obs) -> action`, pass
  `lambda env: policy`)

into an `Agent`. A policy file is read here, once per evaluation; the `Agent` then gives the
env settings and aircraft the policy was trained with and, for each env, the policy to fly
(`policy_for`, which checks the policy's observation layout and action count against the env's).
An `Agent` pickles with its loaded policy, so parallel workers do not read the file again.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from flightrl.agents import policy_file
from flightrl.control.registry import CONTROLLERS, make_controller
from flightrl.envs.flight_env import FlightEnv
from flightrl.evaluation.switcher import load_switcher

Policy = Callable[[np.ndarray], np.ndarray]
AgentSource = str | os.PathLike | Callable[[FlightEnv], Policy]


@dataclass(frozen=True)
class Agent:
    """A resolved agent. kind: "controller" | "policy" | "switcher" | "factory"; name: the
    controller name, the policy or switcher file's path (or the policy's type) or the factory's
    name; source: the controller name, the loaded policy or switcher, or the factory; label:
    what error messages call it (default name)."""

    kind: str
    name: str
    source: Any
    label: str = ""

    @property
    def info(self) -> dict[str, str]:
        """{"kind", "name"}: the ``agent`` object of eval.json."""
        return {"kind": self.kind, "name": self.name}

    def env_settings(self) -> dict:
        """The env settings a policy was trained with (rates, look-ahead, action scale...), a
        switcher's env settings; {} for controllers and factories."""
        if self.kind == "switcher":
            return dict(self.source.settings)
        return policy_file.env_settings(self.source) if self.kind == "policy" else {}

    def aircraft(self) -> str | None:
        """The aircraft a policy (or a switcher's policies) was trained on, if its file says."""
        if self.kind == "switcher":
            return self.source.aircraft
        return policy_file.trained_aircraft(self.source) if self.kind == "policy" else None

    def policy_for(self, env: FlightEnv) -> Policy:
        """The `policy(obs) -> action` to fly `env` with (ValueError if a policy's inputs or
        outputs do not fit the env)."""
        if self.kind == "controller":
            return make_controller(self.source, env)
        if self.kind == "switcher":
            return self.source.policy_for(env)
        if self.kind == "policy":
            e = env.unwrapped
            policy_file.check_interface(self.source, e.obs_layout, e.n_act, e.config.aircraft,
                                        self.label or self.name)
            return self.source
        return self.source(env)


def _looks_like_path(text: str) -> bool:
    return os.sep in text or "/" in text or bool(Path(text).suffix) or Path(text).exists()


def load_policy_file(path: str | os.PathLike) -> Any:
    """A policy file as a loaded policy; FileNotFoundError if there is none at `path`."""
    path = Path(path)
    if path.is_dir():
        raise IsADirectoryError(f"{path}: is a directory, not a policy file")
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such policy file")
    return policy_file.load_policy(path)


def load_switcher_file(path: str | os.PathLike) -> Any:
    """A switcher file (`flightrl.evaluation.switcher`); FileNotFoundError if there is none."""
    if not Path(path).is_file():
        raise FileNotFoundError(f"{path}: no such switcher file")
    return load_switcher(path)


def resolve_agent(source: AgentSource | Agent) -> Agent:
    """The `Agent` of a source (see the module docstring); a policy file is loaded here."""
    if isinstance(source, Agent):
        return source
    if isinstance(source, str) and source in CONTROLLERS:
        return Agent("controller", source, source)
    if isinstance(source, os.PathLike) or (isinstance(source, str) and _looks_like_path(source)):
        path = os.fspath(source)
        if Path(path).suffix == ".toml":
            return Agent("switcher", path, load_switcher_file(path))
        return Agent("policy", path, load_policy_file(path))
    if isinstance(source, str):
        raise ValueError(f"unknown controller {source!r}; available: {', '.join(CONTROLLERS)}")
    if policy_file.is_policy(source):
        return Agent("policy", type(source).__name__, source, label="policy")
    if callable(source):
        return Agent("factory", getattr(source, "__name__", type(source).__name__), source)
    raise ValueError(f"cannot evaluate {source!r}: expected a controller name, a policy path or "
                     "a callable factory(env) -> policy")


def load_actor(path: str | os.PathLike, env: FlightEnv) -> Policy:
    """`policy(obs) -> action` from a trained policy file, checked against `env`.

    FileNotFoundError if missing; ValueError if the file states an observation layout (or size)
    or action count that differs from `env`'s."""
    return Agent("policy", os.fspath(path), load_policy_file(path)).policy_for(env)
