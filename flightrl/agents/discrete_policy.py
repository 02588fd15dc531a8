"""Discrete-control policy files: recognise and load them.

`policy.npz` holds a Q-table (q-table and model-vi runs, `flightrl.agents.qtable`), `policy.pt`
a DQN (`flightrl.agents.dqn`). Both keep the env they were trained on in `.extra`: `env_id` and
the env config (`flightrl.evaluation.discrete.policy_env` rebuilds it). Neither is read with
pickle.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from flightrl.agents.dqn import DQN_POLICY_FORMAT, load_dqn_policy
from flightrl.agents.qtable import QTABLE_FORMAT, QTable


class TablePolicy:
    """The deterministic argmax controller of a Q-table: `policy(obs) -> action index`."""

    def __init__(self, q: np.ndarray, extra: dict | None = None):
        self.q, self.extra = np.asarray(q), extra or {}

    def __call__(self, x) -> int:
        return int(np.argmax(self.q[int(x)]))


def load_discrete_policy(path: str | Path):
    """A saved discrete controller (policy.npz from q-table / model-vi, policy.pt from dqn) with
    `.extra` holding env_id and env config. ValueError if the file is neither."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such policy file")
    if path.suffix == ".npz":
        table, extra, _ = QTable.load(path)
        return TablePolicy(table.q, extra)
    return load_dqn_policy(path)


def is_discrete_policy(path: str | Path) -> bool:
    """True for a q-table / model-vi / dqn policy file (what `flightrl eval` routes to the
    discrete evaluation)."""
    path = Path(path)
    if not path.is_file():
        return False
    if path.suffix == ".npz":  # a Q-table file states its format (read without pickle)
        try:
            with np.load(path, allow_pickle=False) as f:
                return "format" in f.files and str(f["format"]) == QTABLE_FORMAT
        except Exception:
            return False
    if path.suffix != ".pt":
        return False
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception:
        return False
    return isinstance(payload, dict) and payload.get("format") == DQN_POLICY_FORMAT
