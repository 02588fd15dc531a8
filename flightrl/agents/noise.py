"""Exploration noise for deterministic policies: a sigma schedule, Gaussian and OU processes.

Actions live in [-1, 1], so sigma is in action units (0.1 = 10 % of half the range).
"""

from __future__ import annotations

import math

import numpy as np


def sigma_at(step: int, sigma_init: float, sigma_final: float, steps: int, schedule: str) -> float:
    """Exploration sigma at env ``step``: constant, linear or exponential from init to final.

    ``steps`` counts env steps from 0; after it the schedule stays at ``sigma_final``.
    """
    if schedule == "constant":
        return sigma_init
    frac = min(1.0, max(0.0, step / max(1, steps)))
    if schedule == "linear":
        return sigma_init + frac * (sigma_final - sigma_init)
    if schedule == "exponential":  # geometric interpolation; needs both sigmas > 0
        return sigma_init * math.exp(frac * math.log(sigma_final / sigma_init))
    raise ValueError(f"unknown sigma schedule {schedule!r}")


class GaussianNoise:
    """Independent N(0, sigma^2) per action and step."""

    def __init__(self, act_dim: int) -> None:
        self.act_dim = act_dim

    def sample(self, sigma: float, rng: np.random.Generator, n: int) -> np.ndarray:
        """(n, act_dim) float32 noise."""
        return sigma * rng.standard_normal((n, self.act_dim), dtype=np.float32)

    def reset(self, mask: np.ndarray | None = None) -> None:
        pass

    def state_dict(self) -> dict:
        return {}

    def load_state_dict(self, state: dict) -> None:
        pass


class OUNoise:
    """Ornstein-Uhlenbeck process per env: x += theta (0 - x) dt + sigma sqrt(dt) N(0, 1).

    Its stationary std is sigma sqrt(dt / (1 - (1 - theta dt)^2)) ~ sigma / sqrt(2 theta); the
    defaults (theta 0.15, dt 1) give about 1.9 sigma. The state has one row per env, sized on the
    first call (a later call with another ``n`` restarts it at 0). Call :meth:`reset` on done.
    """

    def __init__(self, act_dim: int, theta: float = 0.15, dt: float = 1.0) -> None:
        self.act_dim, self.theta, self.dt = act_dim, theta, dt
        self.x = np.zeros((0, act_dim), dtype=np.float32)

    def sample(self, sigma: float, rng: np.random.Generator, n: int) -> np.ndarray:
        """(n, act_dim) float32: the next state of the process for each of n envs."""
        if len(self.x) != n:
            self.x = np.zeros((n, self.act_dim), dtype=np.float32)
        w = rng.standard_normal(self.x.shape, dtype=np.float32)
        self.x += self.theta * (0.0 - self.x) * self.dt + sigma * math.sqrt(self.dt) * w
        return self.x.copy()

    def reset(self, mask: np.ndarray | None = None) -> None:
        """Zero the state of all envs, or of those where ``mask`` is True."""
        if mask is None or len(self.x) != len(mask):
            self.x[:] = 0.0
        else:
            self.x[np.asarray(mask, dtype=bool)] = 0.0

    def state_dict(self) -> dict:
        return {"x": self.x.tolist()}

    def load_state_dict(self, state: dict) -> None:
        self.x = np.asarray(state["x"], dtype=np.float32).reshape(-1, self.act_dim)
