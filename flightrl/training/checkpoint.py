"""Checks a checkpoint passes before a resume uses any of it.

A checkpoint is refused, with its file named, when a counter is not a whole number >= 0, a
file name it holds is not a plain name inside the checkpoint folder, a network or optimiser
tensor has another shape than the run's config gives, or any weight is not finite. The checks
all run before the agent is loaded, so a refused checkpoint leaves nothing half-loaded.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch

from flightrl.agents.optim import FastAdam

MAX_COUNTER = 1 << 62  # steps, episodes, updates: far past any run


def bad(path: Path, what: str) -> ValueError:
    return ValueError(f"{path}: refused checkpoint: {what}")


def check_count(value: Any, key: str, path: Path) -> int:
    """A whole number in [0, MAX_COUNTER)."""
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value < MAX_COUNTER:
        raise bad(path, f"{key} = {value!r}, not a whole number >= 0")
    return value


def check_score(value: Any, key: str, path: Path) -> float:
    """A number, -inf (nothing scored yet) allowed; nan and +inf are not."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or math.isnan(value) \
            or value == math.inf:
        raise bad(path, f"{key} = {value!r}, not a score")
    return float(value)


def check_file_name(value: Any, key: str, pattern: str, path: Path) -> str:
    """A file name (no folder, no ".."), matching `pattern`, or "" for none."""
    if value == "":
        return value
    if not isinstance(value, str) or not re.fullmatch(pattern, value):
        raise bad(path, f"{key} = {value!r} is not a file name of the form {pattern} in {path.parent}")
    return value


def _check_tensor(saved: Any, like: torch.Tensor, key: str, path: Path) -> None:
    if not isinstance(saved, torch.Tensor):
        raise bad(path, f"{key} is {type(saved).__name__}, not a tensor")
    if tuple(saved.shape) != tuple(like.shape):
        raise bad(path, f"{key} has shape {tuple(saved.shape)}, the run's config gives {tuple(like.shape)}")
    if saved.dtype != like.dtype:
        raise bad(path, f"{key} is {saved.dtype}, expected {like.dtype}")
    if saved.is_floating_point() and not bool(torch.isfinite(saved).all()):
        raise bad(path, f"{key} holds non-finite values (nan or inf)")


def _check_module(saved: Any, module: torch.nn.Module, key: str, path: Path) -> None:
    like = module.state_dict()
    if not isinstance(saved, Mapping):
        raise bad(path, f"{key} is {type(saved).__name__}, not a network's state")
    extra, missing = sorted(set(saved) - set(like)), sorted(set(like) - set(saved))
    if extra or missing:
        raise bad(path, f"{key} does not match the run's network "
                        f"(missing {', '.join(missing) or '-'}; unexpected {', '.join(map(str, extra)) or '-'})")
    for name, tensor in like.items():
        _check_tensor(saved[name], tensor, f"{key}.{name}", path)


def _check_optimizer(saved: Any, opt: Any, key: str, path: Path) -> None:
    """`opt`: a `torch.optim.Optimizer` or a `FastAdam` (both have `param_groups`)."""
    if not isinstance(saved, Mapping) or not isinstance(saved.get("state"), Mapping) \
            or not isinstance(saved.get("param_groups"), list):
        raise bad(path, f"{key} is not an optimiser's state")
    groups = saved["param_groups"]
    if len(groups) != len(opt.param_groups):
        raise bad(path, f"{key} has {len(groups)} parameter groups, the run's optimiser {len(opt.param_groups)}")
    params: dict[Any, torch.Tensor] = {}
    for g_saved, g in zip(groups, opt.param_groups, strict=True):
        ids = g_saved.get("params") if isinstance(g_saved, Mapping) else None
        if not isinstance(ids, list) or len(ids) != len(g["params"]):
            raise bad(path, f"{key}: a parameter group does not match the run's network")
        params.update(zip(ids, g["params"], strict=True))
    for pid, st in saved["state"].items():
        if pid not in params or not isinstance(st, Mapping):
            raise bad(path, f"{key}: state of an unknown parameter {pid!r}")
        p = params[pid]
        for name, v in st.items():
            if not isinstance(v, torch.Tensor):
                continue
            if v.dim() > 0 and tuple(v.shape) != tuple(p.shape):
                raise bad(path, f"{key}.state.{pid}.{name} has shape {tuple(v.shape)}, "
                                f"its parameter {tuple(p.shape)}")
            if v.is_floating_point() and not bool(torch.isfinite(v).all()):
                raise bad(path, f"{key}.state.{pid}.{name} holds non-finite values (nan or inf)")
            if v.dim() == 0 and v.is_floating_point() and float(v) < 0:
                raise bad(path, f"{key}.state.{pid}.{name} = {float(v)} is negative")


def check_agent_state(state: Any, agent: Any, path: Path, key: str = "agent") -> None:
    """Check `state` (from `agent.state_dict()` of a saved agent) against the freshly built
    `agent`: the same entries; every network and optimiser tensor of the same shape and dtype,
    and finite; every other tensor of the same shape; integer counters >= 0."""
    like = agent.state_dict()
    if not isinstance(state, Mapping):
        raise bad(path, f"{key} is {type(state).__name__}, not an agent's state")
    missing = sorted(set(like) - set(state))
    if missing:
        raise bad(path, f"{key} lacks {', '.join(missing)}")
    for name, ref in like.items():
        obj = getattr(agent, name, None)
        saved, where = state[name], f"{key}.{name}"
        if isinstance(obj, torch.nn.Module):
            _check_module(saved, obj, where, path)
        elif isinstance(obj, (torch.optim.Optimizer, FastAdam)):
            _check_optimizer(saved, obj, where, path)
        elif isinstance(ref, torch.Tensor):
            _check_tensor(saved, ref, where, path)
        elif isinstance(ref, int) and not isinstance(ref, bool):
            check_count(saved, where, path)
