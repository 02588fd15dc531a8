"""The two-stage (model-based) view of Q-learning: estimate the MDP, then solve it.

1. From exploratory transitions (x, u, r, x', terminated), count N(x, u, x'), the terminal
   transitions T(x, u) and the reward sums. The estimate is
   P^(x' | x, u) = N(x, u, x') / n(x, u),  P^(end | x, u) = T(x, u) / n(x, u),
   R^(x, u) = (sum of r) / n(x, u), with n(x, u) = sum_x' N(x, u, x') + T(x, u).
2. Value iteration on the estimate:
   Q_{k+1}(x, u) = R^(x, u) + gamma sum_x' P^(x' | x, u) max_u' Q_k(x', u'),
   where a terminal transition contributes no future value (as in the Q-learning update).
Unvisited (x, u) pairs keep `q_init`, as an untouched Q-learning entry does.
"""

from __future__ import annotations

import numpy as np


def value_iteration(p: np.ndarray, r: np.ndarray, gamma: float, q_init: float = 0.0,
                    known: np.ndarray | None = None, tol: float = 1e-8,
                    max_iter: int = 100_000) -> tuple[np.ndarray, int]:
    """Q* of a finite MDP. `p`: (S, A, S) transition probabilities (a row may sum to less than 1:
    the rest is the probability of ending), `r`: (S, A) expected rewards. Entries where `known`
    (S, A) is False are held at `q_init`. Returns (Q, iterations); stops when the largest change
    is below `tol`."""
    p, r = np.asarray(p, np.float64), np.asarray(r, np.float64)
    s, a = r.shape
    if p.shape != (s, a, s):
        raise ValueError(f"p must have shape {(s, a, s)} for r of shape {r.shape}, got {p.shape}")
    if not 0.0 <= gamma < 1.0:
        raise ValueError(f"gamma must be in [0, 1), got {gamma}")
    if np.any(p < 0) or np.any(p.sum(-1) > 1 + 1e-9):
        raise ValueError("p must be probabilities with rows summing to at most 1")
    known = np.ones((s, a), bool) if known is None else np.asarray(known, bool)
    flat = p.reshape(s * a, s)
    q = np.where(known, 0.0, q_init)
    for it in range(1, max_iter + 1):
        q_new = np.where(known, r + gamma * (flat @ q.max(axis=1)).reshape(s, a), q_init)
        delta = float(np.max(np.abs(q_new - q)))
        q = q_new
        if delta < tol:
            return q, it
    return q, max_iter


class CountModel:
    """Frequency-count estimate of P(x' | x, u), of the ending probability and of R(x, u)."""

    def __init__(self, n_states: int, n_actions: int):
        self.n_states, self.n_actions = int(n_states), int(n_actions)
        self.counts = np.zeros((n_states, n_actions, n_states), np.int64)
        self.terminal = np.zeros((n_states, n_actions), np.int64)
        self.reward_sum = np.zeros((n_states, n_actions), np.float64)

    def add(self, x: int, u: int, r: float, x2: int, terminated: bool) -> None:
        if terminated:  # the episode ends: no next state to bootstrap from
            self.terminal[x, u] += 1
        else:
            self.counts[x, u, x2] += 1
        self.reward_sum[x, u] += r

    @property
    def visits(self) -> np.ndarray:
        """n(x, u): transitions seen from each pair."""
        return self.counts.sum(-1) + self.terminal

    def estimate(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(P^ (S, A, S), R^ (S, A), known (S, A)): the estimated MDP and which pairs were seen."""
        n = self.visits
        known = n > 0
        d = np.maximum(n, 1)
        return self.counts / d[..., None], self.reward_sum / d, known

    def solve(self, gamma: float, q_init: float = 0.0, tol: float = 1e-6,
              max_iter: int = 10_000) -> tuple[np.ndarray, int]:
        """Value iteration on the estimated MDP: (Q, iterations)."""
        p, r, known = self.estimate()
        return value_iteration(p, r, gamma, q_init, known, tol, max_iter)

    def arrays(self) -> dict[str, np.ndarray]:
        return {"model_counts": self.counts, "model_terminal": self.terminal,
                "model_reward_sum": self.reward_sum}

    def load_arrays(self, arrays: dict) -> None:
        for name, attr in (("model_counts", "counts"), ("model_terminal", "terminal"),
                           ("model_reward_sum", "reward_sum")):
            a = arrays[name]
            if a.shape != getattr(self, attr).shape:
                raise ValueError(f"{name} has shape {a.shape}, expected {getattr(self, attr).shape}")
            getattr(self, attr)[...] = a
