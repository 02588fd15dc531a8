"""Policy files (``policy.pt``): the format, its checks, loading, and what the env needs from it.

A policy file is a ``torch.save`` of a plain dict, loaded with ``torch.load(weights_only=True)``
(no pickled code runs):

- ``format`` (str): ``POLICY_FORMAT``, "flightrl-policy-v<FORMAT_VERSION>";
- ``spec``: what rebuilds the actor: ``obs_dim``, ``act_dim`` (int), ``hidden`` (list of int),
  ``activation`` (str, see `flightrl.agents.networks.ACTIVATIONS`), and for an actor anchored at
  trim ``anchor`` (`flightrl.agents.anchor.anchor_spec`; absent in older files);
- ``state_dict``: the actor's weights (tensors);
- ``extra`` (dict, free form; what flightrl's trainer writes): ``obs_layout`` (the env's
  [[name, start, end], ...] observation blocks), ``aircraft``, ``manoeuvre``, ``step``,
  ``algo``, ``env`` (the env settings the policy's inputs and outputs depend on: the
  `ENV_KEYS` of the env config it was trained in) and ``eval`` (its last evaluation).

`load_policy(path)` gives a `Policy`, ``policy(obs) -> action``, and checks the file first: the
format and version, and the layer sizes against the stored weights before anything is
allocated. `check_interface` compares what the file states about its inputs and outputs with an
env's; `env_settings` and `trained_aircraft` are what an evaluation builds its env from.
"""

from __future__ import annotations

import os
import re
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import torch
from torch import nn

from flightrl.agents.networks import make_actor

FORMAT_VERSION = 1
POLICY_FORMAT = f"flightrl-policy-v{FORMAT_VERSION}"
# The env settings a policy's inputs and outputs depend on (EnvConfig field names), stored
# under extra["env"] so that an evaluation builds the same interface. Domain randomisation
# (`randomize`) is a training setting, not part of the interface: evaluations fly nominal.
ENV_KEYS = ("agent_hz", "sim_hz", "lookahead", "lookahead_s", "lookahead_att", "action_scale",
            "max_pos_error", "pos_integral", "fine_scale", "att_fine_scale", "action_history",
            "residual", "residual_scale")


class Policy:
    """A loaded actor: ``policy(obs) -> action`` on numpy arrays, deterministic, in [-1, 1].

    ``spec`` and ``extra`` are the file's (see the module docstring)."""

    def __init__(
        self, module: nn.Module, spec: dict, extra: dict | None = None, device: str = "cpu"
    ) -> None:
        self.module, self.spec, self.extra = module.eval(), spec, extra or {}
        self.device = torch.device(device)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs, dtype=np.float32)
        x = torch.from_numpy(obs.reshape(-1, self.spec["obs_dim"])).to(self.device)
        with torch.inference_mode():
            action = self.module(x).cpu().numpy()
        return action[0] if obs.ndim == 1 else action


def payload(spec: Mapping[str, Any], state_dict: Mapping[str, torch.Tensor],
            extra: Mapping[str, Any] | None = None) -> dict:
    """The dict a policy file holds (write it with `flightrl.atomic.torch_save`)."""
    return {"format": POLICY_FORMAT, "spec": dict(spec), "state_dict": dict(state_dict),
            "extra": dict(extra or {})}


def env_settings_of(config: Any) -> dict:
    """The `ENV_KEYS` of an env config (an `EnvConfig`), for ``extra["env"]``."""
    return {k: getattr(config, k) for k in ENV_KEYS}


def load_policy(path: str | os.PathLike, device: str = "cpu") -> Policy:
    """Load a policy file (see the module docstring). ValueError naming the file and saying why
    if it cannot be read, is not a flightrl policy, is from a newer flightrl or is malformed."""
    name = os.fspath(path)
    try:
        size = os.path.getsize(path)
    except OSError as e:
        raise ValueError(f"{name}: cannot load policy: {e.strerror or e}") from None
    if size == 0:
        raise ValueError(f"{name}: cannot load policy: the file is empty (0 bytes)")
    try:
        data = torch.load(path, map_location=device, weights_only=True)
    except Exception as e:  # torch raises several types for bad files
        raise ValueError(f"{name}: cannot load policy: {_why(e)}") from None
    fmt = data.get("format") if isinstance(data, dict) else None
    if not isinstance(fmt, str) or not fmt.startswith("flightrl-policy-v"):
        raise ValueError(f"{name}: not a flightrl policy file")
    version = re.fullmatch(r"flightrl-policy-v(\d+)", fmt)
    if version is None or int(version.group(1)) != FORMAT_VERSION:
        newer = version is not None and int(version.group(1)) > FORMAT_VERSION
        raise ValueError(f"{name}: policy format {fmt!r} is "
                         + ("newer than this flightrl reads" if newer else "not one this flightrl reads")
                         + f" ({POLICY_FORMAT})")
    try:
        spec = data["spec"]
        # The layer sizes must match the stored weights before anything is allocated, so an
        # edited spec (obs_dim = 10**9) cannot make us allocate gigabytes.
        sizes = (spec["obs_dim"], *spec["hidden"], spec["act_dim"])
        n_params = sum((int(a) + 1) * int(b) for a, b in zip(sizes[:-1], sizes[1:], strict=False))
        stored = sum(v.numel() for v in data["state_dict"].values())
        if n_params != stored or min(int(x) for x in sizes) < 1:
            raise ValueError(f"spec {spec!r} does not match the {stored} stored weights")
        actor = make_actor(spec["obs_dim"], spec["act_dim"], tuple(spec["hidden"]), spec["activation"],
                           spec.get("anchor"))
        actor.load_state_dict(data["state_dict"])
        extra = data.get("extra")
        if extra is not None and not isinstance(extra, dict):
            raise TypeError(f"extra is a {type(extra).__name__}, not a dict")
    except (KeyError, TypeError, ValueError, RuntimeError) as e:  # a malformed or edited file
        msg = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise ValueError(f"{name}: malformed policy file ({type(e).__name__}: {msg})") from None
    return Policy(actor.to(device), spec, extra, device)


def torch_file_format(path: str | os.PathLike) -> str | None:
    """The ``format`` string of a torch file holding a dict (a policy file's), else None."""
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception:  # not a torch file, or not one that loads safely
        return None
    fmt = data.get("format") if isinstance(data, dict) else None
    return fmt if isinstance(fmt, str) else None


def is_policy_file(path: str | os.PathLike) -> bool:
    """True for a file that holds a flightrl policy (its ``format``), whatever its version."""
    return (torch_file_format(path) or "").startswith("flightrl-policy-v")


def is_policy(obj: Any) -> bool:
    """True for a loaded policy (a `Policy`, or anything callable with a `spec` like one's)."""
    spec = getattr(obj, "spec", None)
    return isinstance(spec, Mapping) and "obs_dim" in spec and callable(obj)


def env_settings(policy: Any) -> dict:
    """The env settings the policy was trained with (``extra["env"]``; {} if it does not say)."""
    extra = getattr(policy, "extra", None) or {}
    env = extra.get("env") if isinstance(extra, Mapping) else None
    return dict(env) if isinstance(env, Mapping) else {}


def trained_aircraft(policy: Any) -> str | None:
    """The aircraft the policy was trained on (``extra["aircraft"]``), else None."""
    extra = getattr(policy, "extra", None) or {}
    aircraft = extra.get("aircraft") if isinstance(extra, Mapping) else None
    return aircraft if isinstance(aircraft, str) and aircraft else None


def layout_text(layout: Sequence[Sequence[Any]]) -> str:
    """An observation layout as "[pos_error:3, ...] (43 elements)"."""
    items = [(str(b[0]), int(b[1]), int(b[2])) for b in layout]
    total = items[-1][2] if items else 0
    return "[" + ", ".join(f"{n}:{e - s}" for n, s, e in items) + f"] ({total} elements)"


def check_interface(policy: Any, obs_layout: Sequence[Sequence[Any]], n_act: int, aircraft: str,
                    name: str) -> None:
    """ValueError if what the policy states about its inputs/outputs differs from an env's
    (its observation layout, or size, and its number of actions).

    Looks at `policy.spec` (obs_dim, act_dim, obs_layout) and `policy.extra` (obs_layout)."""
    spec = getattr(policy, "spec", None) or {}
    extra = getattr(policy, "extra", None) or {}
    stated = extra.get("obs_layout", spec.get("obs_layout")) if isinstance(extra, Mapping) else None
    env_layout = [(str(n), int(s), int(e)) for n, s, e in obs_layout]
    n_obs = env_layout[-1][2]
    if stated is not None:
        ours = [(str(b[0]), int(b[1]), int(b[2])) for b in stated]
        if ours != env_layout:
            raise ValueError(f"{name}: policy was trained for observation layout "
                             f"{layout_text(ours)}, env has {layout_text(env_layout)}")
    obs_dim = spec.get("obs_dim") if isinstance(spec, Mapping) else None
    if obs_dim is not None and int(obs_dim) != n_obs:
        raise ValueError(f"{name}: policy was trained for observation layout of {int(obs_dim)} "
                         f"elements, env has {layout_text(env_layout)}")
    act_dim = spec.get("act_dim") if isinstance(spec, Mapping) else None
    if act_dim is not None and int(act_dim) != n_act:
        raise ValueError(f"{name}: policy outputs {int(act_dim)} actions, env "
                         f"{aircraft!r} takes {n_act}")


def _why(e: BaseException) -> str:
    """"Type: first line of the message", or the type alone when the message is empty."""
    text = str(e).splitlines()[0] if str(e) else ""
    return f"{type(e).__name__}: {text}" if text else type(e).__name__
