"""Tabular Q-learning on a discretised state, CleanRL style.

Update, for a transition (x, u, r, x', terminal):

    q(x, u) <- (1 - eta) q(x, u) + eta (r + gamma (1 - terminal) max_u' q(x', u'))

with a decaying step size eta = max(eta_min, eta0 / (1 + n(x, u))^eta_power), n(x, u) being the
updates of that entry so far (eta_power in (0.5, 1] meets the Robbins-Monro conditions; 1 gives
the running mean). `terminal` is `terminated` only: a time-out still bootstraps.

Exploration: the uniformly random exploratory controller (`explore="uniform"`), or
epsilon-greedy with epsilon decaying linearly from `eps_init` to `eps_final` over `eps_steps`
steps (`explore="epsilon"`). At test time the controller is the deterministic argmax
(ties go to the lowest action index).

The table is saved to a `.npz` (numpy only, no pickle) written atomically.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import zipfile
from dataclasses import dataclass

import numpy as np

from flightrl import atomic

QTABLE_FORMAT = "flightrl-qtable-v1"


@dataclass
class QTableConfig:
    """Tabular Q-learning (and model-vi) hyperparameters. Steps are env decisions."""

    gamma: float = 0.98
    eta0: float = 1.0  # step size of an entry's first update
    eta_power: float = 0.8  # eta = eta0 / (1 + n)^eta_power; 0 = constant eta0
    eta_min: float = 0.01
    q_init: float = 0.0  # initial value of every entry
    explore: str = "uniform"  # uniform | epsilon
    eps_init: float = 1.0
    eps_final: float = 0.05
    eps_steps: int = 50_000
    plan_every: int = 5_000  # model-vi: re-solve the estimated MDP every this many steps
    vi_tol: float = 1e-6  # model-vi: value-iteration stop, max |Q_k+1 - Q_k|
    vi_max_iter: int = 10_000

    def __post_init__(self) -> None:
        checks = [
            (0.0 <= self.gamma < 1.0, "gamma must be in [0, 1)"),
            (0.0 < self.eta0 <= 1.0, "eta0 must be in (0, 1]"),
            (0.0 <= self.eta_power <= 1.0, "eta_power must be in [0, 1]"),
            (0.0 <= self.eta_min <= self.eta0, "eta_min must be in [0, eta0]"),
            (math.isfinite(self.q_init), "q_init must be finite"),
            (self.explore in ("uniform", "epsilon"), "explore must be 'uniform' or 'epsilon'"),
            (0.0 <= self.eps_final <= 1.0 and 0.0 <= self.eps_init <= 1.0, "eps_init and eps_final must be in [0, 1]"),
            (self.eps_steps >= 1, "eps_steps must be >= 1"),
            (self.plan_every >= 1, "plan_every must be >= 1"),
            (self.vi_tol > 0 and self.vi_max_iter >= 1, "need vi_tol > 0 and vi_max_iter >= 1"),
        ]
        for ok, msg in checks:
            if not ok:
                raise ValueError(f"QTableConfig: {msg}")


def linear_epsilon(step: int, eps_init: float, eps_final: float, eps_steps: int) -> float:
    """Epsilon at env `step`: linear from eps_init to eps_final over eps_steps, then flat."""
    return eps_init + (eps_final - eps_init) * min(1.0, step / eps_steps)


class QTable:
    """A Q-table over `n_states` x `n_actions` with visit counts and its exploration RNG."""

    def __init__(self, n_states: int, n_actions: int, cfg: QTableConfig | None = None, seed: int = 0):
        if n_states < 1 or n_actions < 1:
            raise ValueError(f"need n_states >= 1 and n_actions >= 1, got {n_states}, {n_actions}")
        self.cfg = cfg or QTableConfig()
        self.n_states, self.n_actions = int(n_states), int(n_actions)
        self.q = np.full((n_states, n_actions), self.cfg.q_init, np.float64)
        self.n = np.zeros((n_states, n_actions), np.int64)  # updates per entry
        self.rng = np.random.default_rng(seed)
        self.env_step = 0

    def _check_state(self, x) -> int:
        if isinstance(x, (bool, np.bool_)) or not isinstance(x, (int, np.integer)) or not 0 <= x < self.n_states:
            raise ValueError(f"state must be an integer in [0, {self.n_states - 1}], got {x!r}")
        return int(x)

    # --- acting ------------------------------------------------------------------------------
    def epsilon(self, step: int | None = None) -> float:
        """Exploration probability at env `step`: 1 for the uniform controller."""
        c = self.cfg
        if c.explore == "uniform":
            return 1.0
        return linear_epsilon(self.env_step if step is None else step, c.eps_init, c.eps_final, c.eps_steps)

    def greedy(self, x) -> int:
        """The deterministic argmax controller (ties: lowest action index)."""
        return int(np.argmax(self.q[self._check_state(x)]))

    def explore(self, x, step: int) -> int:
        """The exploratory action at env `step` (uniform, or epsilon-greedy)."""
        self.env_step = step
        if self.rng.random() < self.epsilon(step):
            return int(self.rng.integers(self.n_actions))
        return self.greedy(x)

    # --- learning ----------------------------------------------------------------------------
    def step_size(self, x: int, u: int) -> float:
        c = self.cfg
        return max(c.eta_min, c.eta0 / (1.0 + self.n[x, u]) ** c.eta_power)

    def update(self, x, u, r: float, x2, terminal: bool) -> float:
        """One Q-learning update; returns the TD error r + gamma (1 - terminal) max q(x') - q(x, u)."""
        x, x2 = self._check_state(x), self._check_state(x2)
        if not 0 <= u < self.n_actions:
            raise ValueError(f"action must be in [0, {self.n_actions - 1}], got {u!r}")
        target = float(r) + (0.0 if terminal else self.cfg.gamma * float(self.q[x2].max()))
        td = target - self.q[x, u]
        self.q[x, u] += self.step_size(x, u) * td
        self.n[x, u] += 1
        return float(td)

    # --- files -------------------------------------------------------------------------------
    def state_dict(self) -> dict:
        return {"q": self.q.copy(), "n": self.n.copy(), "config": dataclasses.asdict(self.cfg),
                "rng": self.rng.bit_generator.state, "env_step": self.env_step}

    def save(self, path: str | os.PathLike, extra: dict | None = None, arrays: dict | None = None) -> None:
        """Write the table, counts, config, RNG state and `extra` (JSON) to `path` (.npz) atomically.
        `arrays`: more numpy arrays to store alongside (e.g. the model-vi counts)."""
        meta = {"config": dataclasses.asdict(self.cfg), "rng": self.rng.bit_generator.state,
                "env_step": self.env_step, "extra": extra or {}}
        data = {"format": np.array(QTABLE_FORMAT), "q": self.q, "n": self.n,
                "meta": np.array(json.dumps(meta, default=_json_default)), **(arrays or {})}
        atomic_savez(path, data)

    @classmethod
    def load(cls, path: str | os.PathLike) -> tuple[QTable, dict, dict]:
        """(table, extra, other arrays) from a file written by `save`; ValueError naming the
        file if it is missing pieces, corrupt or not a Q-table."""
        path = os.fspath(path)
        try:
            with np.load(path, allow_pickle=False) as f:
                if "format" not in f.files or str(f["format"]) != QTABLE_FORMAT:
                    raise ValueError("not a flightrl Q-table file")
                q, n = np.array(f["q"], np.float64), np.array(f["n"], np.int64)
                meta = json.loads(str(f["meta"]))
                others = {k: np.array(f[k]) for k in f.files if k not in ("format", "q", "n", "meta")}
            if q.ndim != 2 or q.shape != n.shape or not np.all(np.isfinite(q)):
                raise ValueError(f"table of shape {q.shape} with counts {n.shape} (or non-finite values)")
            table = cls(q.shape[0], q.shape[1], QTableConfig(**meta["config"]))
            table.q[:], table.n[:] = q, n
            table.rng.bit_generator.state = meta["rng"]
            table.env_step = int(meta["env_step"])
        except FileNotFoundError:
            raise FileNotFoundError(f"{path}: no such Q-table file") from None
        except (OSError, EOFError, KeyError, TypeError, zipfile.BadZipFile, json.JSONDecodeError, ValueError) as e:
            raise ValueError(f"{path}: cannot load Q-table: {e}") from None
        return table, meta.get("extra", {}), others


def _json_default(v):
    if isinstance(v, (np.integer,)):
        return int(v)
    if isinstance(v, (np.floating,)):
        return float(v)
    if isinstance(v, np.ndarray):
        return v.tolist()
    raise TypeError(f"cannot store {type(v).__name__} in a Q-table file")


def atomic_savez(path: str | os.PathLike, arrays: dict) -> None:
    """np.savez, atomically (`flightrl.atomic`); OSError names the file."""
    atomic.write(path, lambda f: np.savez(f, **arrays))
