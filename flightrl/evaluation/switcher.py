"""An airshow flown by one policy per piece, switched at the pieces' boundaries.

A switcher file (TOML) names a policy file for each piece, by the piece's manoeuvre name, with
paths relative to the file:

    [policies]
    flip = "../policies/heli-flip.pt"
    roll = "../policies/heli-roll.pt"
    inverted-hover = "../policies/heli-inverted-hover.pt"
    default = "../policies/heli-hover.pt"   # optional: every piece not named, and the gaps

`flightrl eval --policy show.toml --manoeuvre airshow:program=...` (or `--suite airshow --only
AS0`) flies it. Piece k's policy flies piece k, its own hover before and after included; the
default policy, if there is one, flies the show's hover gaps between pieces (else the piece
before the gap does).

The policies must agree on every env setting their inputs depend on except two: the env is built
with the union of their observation blocks (the attitude look-ahead if any policy observes it)
and the full action range (`action_scale` 1). Each policy sees its own blocks, with the previous
action in its own units, and its action is scaled by its own `action_scale`: the commands are
the ones its own env would send.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import tomllib

from flightrl.agents import policy_file
from flightrl.envs.flight_env import EnvConfig, FlightEnv
from flightrl.manoeuvres import Airshow

# The settings policies may differ in: the env takes the union (look-ahead) or the widest (range).
UNION_KEYS = ("lookahead_att", "action_scale")


class Switcher:
    """Policies by piece name (``policies``; "default" for the rest), loaded from a switcher
    file (`load_switcher`)."""

    def __init__(self, policies: dict[str, Any], path: str = "switcher") -> None:
        self.policies, self.path = policies, path
        defaults = policy_file.env_settings_of(EnvConfig())  # what an older file leaves out
        settings = [{**defaults, **policy_file.env_settings(p)} for p in policies.values()]
        common = {k: v for k, v in settings[0].items() if k not in UNION_KEYS}
        for name, s in zip(policies, settings, strict=True):
            mine = {k: v for k, v in s.items() if k not in UNION_KEYS}
            diff = sorted(k for k in set(common) | set(mine) if common.get(k) != mine.get(k))
            if diff:
                raise ValueError(f"{path}: policy {name!r} was trained with other env settings "
                                 f"({', '.join(f'{k}={mine.get(k)!r}' for k in diff)}) than "
                                 f"{next(iter(policies))!r}; a switcher needs them equal")
        self.settings = {**common, "action_scale": 1.0,
                         "lookahead_att": any(s["lookahead_att"] for s in settings)}
        crafts = {policy_file.trained_aircraft(p) for p in policies.values()} - {None}
        if len(crafts) > 1:
            raise ValueError(f"{path}: its policies fly different aircraft "
                             f"({', '.join(sorted(crafts))})")
        self.aircraft = crafts.pop() if crafts else None

    def policy_for(self, env: FlightEnv) -> SwitchedPolicy:
        """The `policy(obs) -> action` flying `env`, whose reference must be an airshow."""
        e = env.unwrapped
        pieces = getattr(e.reference, "pieces", None)
        if pieces is None:
            raise ValueError(f"{self.path}: a switcher flies an airshow (a sequence of pieces); "
                             f"the reference is {e.reference.spec!r}")
        chosen = []
        for k, piece in enumerate(pieces):
            name = piece.name if piece.name in self.policies else "default"
            if name not in self.policies:
                raise ValueError(f"{self.path}: no policy for piece {k + 1} ({piece.name}) and no "
                                 f"default; it names {', '.join(self.policies)}")
            chosen.append(name)
        blocks = {n: (s, t) for n, s, t in e.obs_layout}
        flyers = {name: _Flyer(self.policies[name], blocks, e.n_act, f"{self.path}: {name}")
                  for name in set(chosen) | ({"default"} & set(self.policies))}
        ends = [t0 + p.duration for t0, p in zip(e.reference.starts, pieces, strict=True)]
        return SwitchedPolicy(e, [flyers[name] for name in chosen], ends, flyers.get("default"))


class _Flyer:
    """One policy of a switcher: which env observation elements it reads, and its action scale."""

    def __init__(self, policy: Any, blocks: dict[str, tuple[int, int]], n_act: int, label: str):
        layout = (getattr(policy, "extra", None) or {}).get("obs_layout")
        if not layout:
            raise ValueError(f"{label}: the policy file states no observation layout")
        index, prev = [], []
        for name, start, end in layout:
            if name not in blocks or blocks[name][1] - blocks[name][0] != end - start:
                env_layout = [(n, *b) for n, b in blocks.items()]
                raise ValueError(f"{label}: its observation block {name}:{end - start} is not in "
                                 f"the show's env ({policy_file.layout_text(env_layout)})")
            if name in ("prev_action", "action_history"):  # actions, in the env's units
                prev.extend(range(len(index), len(index) + end - start))
            index.extend(range(*blocks[name]))
        if int(policy.spec["act_dim"]) != n_act:
            raise ValueError(f"{label}: the policy outputs {policy.spec['act_dim']} actions, the "
                             f"aircraft takes {n_act}")
        self.policy, self.index, self.prev = policy, np.array(index), np.array(prev, dtype=int)
        self.scale = float(policy_file.env_settings(policy).get("action_scale", 1.0))

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        mine = obs[self.index]
        if len(self.prev):  # the env's past commands in this policy's units
            mine[self.prev] = np.clip(mine[self.prev] / self.scale, -1.0, 1.0)
        return self.scale * np.clip(np.asarray(self.policy(mine), np.float64), -1.0, 1.0)


class SwitchedPolicy:
    """``policy(obs) -> action`` for one env: the policy of the piece being flown now."""

    def __init__(self, env: FlightEnv, flyers: list[_Flyer], ends: list[float],
                 gap: _Flyer | None = None) -> None:
        self.env, self.flyers, self.ends, self.gap = env, flyers, ends, gap
        self.piece = 0  # of the last call, for recordings and tests
        self.in_gap = False

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        e = self.env
        t = e.step_index * e.dt - e.config.lead_in_s  # the reference's clock
        self.piece = e.reference.piece_at(t)
        self.in_gap = self.gap is not None and t >= self.ends[self.piece]
        flyer = self.gap if self.in_gap else self.flyers[self.piece]
        return flyer(np.asarray(obs, dtype=np.float32))


def load_switcher(path: str | os.PathLike) -> Switcher:
    """A `Switcher` from a switcher file (see the module docstring); ValueError naming the file
    if it is not valid TOML, has no [policies] table, or names a policy file that cannot load."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise ValueError(f"{path}: not a valid TOML file ({e})") from None
    extra = sorted(set(data) - {"policies"})
    table = data.get("policies")
    if extra or not isinstance(table, dict) or not table:
        unknown = f" (unknown: {', '.join(extra)})" if extra else ""
        raise ValueError(f"{path}: a switcher file has one [policies] table of piece = "
                         f"\"policy.pt\" lines{unknown}")
    pieces = sorted(n for n, c in Airshow.library.items()
                    if c is not Airshow and not hasattr(c, "draw"))  # as a program's pieces
    policies = {}
    for name, file in table.items():
        if name != "default" and name not in pieces:
            raise ValueError(f"{path}: policies.{name}: not a piece (a manoeuvre name, or "
                             f"default); pieces: {', '.join(pieces)}")
        if not isinstance(file, str):
            raise ValueError(f"{path}: policies.{name} must be a policy file path (a string)")
        target = path.parent / file
        if not target.is_file():
            raise FileNotFoundError(f"{path}: policies.{name}: no such policy file {target}")
        policies[str(name)] = policy_file.load_policy(target)
    return Switcher(policies, os.fspath(path))
