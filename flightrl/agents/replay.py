"""Replay buffer for off-policy agents: preallocated float32 ring, n-step returns, prioritised.

Layout: every array has shape ``(rows, n_envs, ...)`` with ``rows = capacity // n_envs``. One
call to :meth:`ReplayBuffer.add` writes one row, i.e. one transition per env, so transition
``(t, e)`` is followed in time by ``(t + 1, e)``. The flat index used by :meth:`sample` and
:meth:`update_priorities` is ``t * n_envs + e``.

Stored per transition: ``obs``, ``action``, ``reward``, ``next_obs`` (the *real* next observation,
also at a time-out), ``terminated`` (bootstrap stops), ``done`` (= terminated or truncated: the
episode boundary that n-step chains never cross) and ``valid``. ``valid=False`` marks a slot that
must never be sampled, e.g. the pseudo-transition produced by gymnasium's next-step autoreset.

A sampled :class:`Batch` carries ``discount = gamma^k * (1 - terminated)``, ``k`` being the number
of rewards summed, so the agent's target is always ``reward + discount * Q'(next_obs, .)``.
"""

from __future__ import annotations

import mmap
import os
import zipfile
from typing import NamedTuple

import numpy as np
import torch

from flightrl import atomic

_FORMAT = "flightrl-replay-v1"


class Batch(NamedTuple):
    """A sampled minibatch (torch tensors on the buffer's device, float32)."""

    obs: torch.Tensor  # (B, obs_dim)
    action: torch.Tensor  # (B, act_dim), in [-1, 1]
    reward: torch.Tensor  # (B,) sum_{j<k} gamma^j r_j
    next_obs: torch.Tensor  # (B, obs_dim) observation after the k-th step
    discount: torch.Tensor  # (B,) gamma^k * (1 - terminated)
    weights: torch.Tensor | None  # (B,) importance weights in (0, 1], None for uniform replay
    indices: np.ndarray  # (B,) int64 flat indices, for update_priorities

    def split(self, n: int) -> list[Batch]:
        """``n`` equal consecutive batches (views, no copies); B must be a multiple of n."""
        size = len(self.indices) // n
        parts = [
            x.split(size) if isinstance(x, torch.Tensor) else [None] * n
            for x in self[:-1]
        ]
        return [Batch(*p, self.indices[i * size:(i + 1) * size]) for i, p in enumerate(zip(*parts, strict=True))]


class SumTree:
    """Sum tree plus min tree over ``capacity`` leaves, vectorised with numpy (float64).

    A leaf value of 0 excludes that leaf from sampling and from the minimum.
    """

    def __init__(self, capacity: int) -> None:
        self.capacity = capacity
        self.size = 1 << max(0, (capacity - 1).bit_length())  # leaves, a power of two
        self.levels = self.size.bit_length() - 1
        self.sum = np.zeros(2 * self.size, dtype=np.float64)
        self.min = np.full(2 * self.size, np.inf, dtype=np.float64)

    @property
    def total(self) -> float:
        return float(self.sum[1])

    @property
    def min_leaf(self) -> float:
        """Smallest positive leaf (inf if none)."""
        return float(self.min[1])

    @property
    def leaves(self) -> np.ndarray:
        return self.sum[self.size : self.size + self.capacity]

    def update(self, indices: np.ndarray, values: np.ndarray) -> None:
        """Set leaves ``indices`` to ``values`` (>= 0) and refresh their ancestors.

        With duplicate indices the last value wins.
        """
        i = np.asarray(indices, dtype=np.int64) + self.size
        values = np.asarray(values, dtype=np.float64)
        self.sum[i] = values
        self.min[i] = np.where(values > 0, values, np.inf)
        for _ in range(self.levels):  # duplicates among parents write the same value: harmless
            i = i // 2
            self.sum[i] = self.sum[2 * i] + self.sum[2 * i + 1]
            self.min[i] = np.minimum(self.min[2 * i], self.min[2 * i + 1])

    def set_all(self, values: np.ndarray) -> None:
        """Replace all leaves at once and rebuild the tree level by level."""
        self.sum[:] = 0.0
        self.min[:] = np.inf
        v = np.asarray(values, dtype=np.float64)
        self.sum[self.size : self.size + len(v)] = v
        self.min[self.size : self.size + len(v)] = np.where(v > 0, v, np.inf)
        lo = self.size
        while lo > 1:
            lo //= 2
            self.sum[lo : 2 * lo] = (
                self.sum[2 * lo : 4 * lo : 2] + self.sum[2 * lo + 1 : 4 * lo : 2]
            )
            self.min[lo : 2 * lo] = np.minimum(
                self.min[2 * lo : 4 * lo : 2], self.min[2 * lo + 1 : 4 * lo : 2]
            )

    def find(self, u: np.ndarray) -> np.ndarray:
        """Leaf index for each prefix-sum value ``u`` in [0, total). Never returns a zero leaf."""
        i = np.ones(len(u), dtype=np.int64)
        u = np.asarray(u, dtype=np.float64).copy()
        for _ in range(self.levels):
            left = 2 * i
            left_sum = self.sum[left]
            # go right only into a non-empty subtree, so rounding can never end on a zero leaf
            right = (u >= left_sum) & (self.sum[left + 1] > 0)
            u = np.where(right, u - left_sum, u)
            i = np.where(right, left + 1, left)
        return i - self.size


def available_memory() -> int | None:
    """Bytes of memory available to allocate now (Linux MemAvailable), or None if unknown."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def _zeros(shape: tuple[int, ...], dtype: type) -> np.ndarray:
    """np.zeros that touches every page now, so memory use is paid at start, not mid-run."""
    a = np.empty(shape, dtype=dtype)
    a.fill(0)
    return a


class ReplayBuffer:
    """Ring buffer of transitions from ``n_envs`` parallel envs.

    Args:
        obs_dim, act_dim: vector sizes.
        capacity: transitions (rounded down to a multiple of ``n_envs``).
        n_envs: transitions per :meth:`add` call.
        n_step: rewards summed per sample (1 = plain TD).
        gamma: discount used for n-step sums and the sampled ``discount``.
        prioritized: proportional prioritised replay (Schaul et al. 2016) on a sum tree.
        alpha: priority exponent, p = (|td| + eps)^alpha.
        beta0, beta_steps: IS exponent annealed linearly from beta0 to 1 over ``beta_steps``
            calls to :meth:`sample`.
        eps: added to |td| so no transition gets priority 0.
        device: torch device of the sampled tensors.
    """

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        capacity: int,
        n_envs: int = 1,
        n_step: int = 1,
        gamma: float = 0.99,
        prioritized: bool = False,
        alpha: float = 0.6,
        beta0: float = 0.4,
        beta_steps: int = 100_000,
        eps: float = 1e-6,
        device: str | torch.device = "cpu",
    ) -> None:
        if n_envs < 1 or capacity < n_envs:
            raise ValueError(f"capacity ({capacity}) must be >= n_envs ({n_envs}) >= 1")
        if n_step < 1:
            raise ValueError(f"n_step must be >= 1, got {n_step}")
        if not 0.0 <= gamma <= 1.0:
            raise ValueError(f"gamma must be in [0, 1], got {gamma}")
        if prioritized and not (alpha >= 0 and 0 <= beta0 <= 1 and beta_steps >= 1 and eps > 0):
            raise ValueError("need alpha >= 0, beta0 in [0, 1], beta_steps >= 1, eps > 0")
        self.obs_dim, self.act_dim, self.n_envs = int(obs_dim), int(act_dim), int(n_envs)
        self.rows = capacity // n_envs
        self.capacity = self.rows * n_envs
        self.n_step, self.gamma = int(n_step), float(gamma)
        self.prioritized = prioritized
        self.alpha, self.beta0, self.beta_steps, self.eps = alpha, beta0, beta_steps, eps
        self.device = torch.device(device)

        need = self.capacity * (4 * (2 * self.obs_dim + self.act_dim + 2) + 2 + (64 if prioritized else 0))
        have = available_memory()
        if have is not None and need > have:  # _zeros touches every page: this would be an OOM kill
            raise ValueError(
                f"a replay buffer of {self.capacity:,} transitions needs {need / 2**30:.1f} GiB, more "
                f"than the {have / 2**30:.1f} GiB of memory available: lower the capacity (buffer_size)"
            )
        shape = (self.rows, n_envs)
        self.obs = _zeros((*shape, obs_dim), np.float32)
        self.action = _zeros((*shape, act_dim), np.float32)
        self.reward = _zeros(shape, np.float32)
        self.next_obs = _zeros((*shape, obs_dim), np.float32)
        self.terminated = _zeros(shape, np.float32)
        self.done = _zeros(shape, np.bool_)
        self.valid = _zeros(shape, np.bool_)
        self._gamma_pow = self.gamma ** np.arange(self.n_step + 1, dtype=np.float64)
        self.pos = 0  # next row to write
        self.full = False
        self.n_valid = 0
        self.n_sampled = 0  # sample() calls, for the beta schedule
        self.max_priority = 1.0  # largest |td| + eps seen
        self.tree = SumTree(self.capacity) if prioritized else None

    # --- size and memory -----------------------------------------------------------------------
    def __len__(self) -> int:
        """Transitions stored (including invalid slots)."""
        return (self.rows if self.full else self.pos) * self.n_envs

    @property
    def nbytes(self) -> int:
        """Memory held by the arrays (and trees), in bytes."""
        arrays = (
            self.obs,
            self.action,
            self.reward,
            self.next_obs,
            self.terminated,
            self.done,
            self.valid,
        )
        n = sum(a.nbytes for a in arrays)
        if self.tree is not None:
            n += self.tree.sum.nbytes + self.tree.min.nbytes
        return n

    def describe(self) -> str:
        """One line: capacity, layout and memory use."""
        kind = (
            f"prioritised (alpha {self.alpha}, beta {self.beta0}->1)"
            if self.prioritized
            else "uniform"
        )
        return (
            f"replay: {self.capacity:,} transitions ({self.rows:,} x {self.n_envs} envs), "
            f"obs {self.obs_dim}, act {self.act_dim}, n_step {self.n_step}, {kind}: "
            f"{self.nbytes / 2**20:,.1f} MiB ({self.nbytes / self.capacity:.0f} B/transition), "
            f"preallocated"
        )

    @property
    def beta(self) -> float:
        """Current importance-sampling exponent."""
        return min(1.0, self.beta0 + (1.0 - self.beta0) * self.n_sampled / self.beta_steps)

    # --- writing -------------------------------------------------------------------------------
    def add(
        self,
        obs: np.ndarray,
        action: np.ndarray,
        reward: np.ndarray,
        next_obs: np.ndarray,
        terminated: np.ndarray,
        truncated: np.ndarray | None = None,
        valid: np.ndarray | None = None,
    ) -> None:
        """Write one transition per env (leading axis = n_envs; a bare vector is fine if n_envs=1).

        ``next_obs`` must be the real next observation (gymnasium's ``final_obs`` at an episode
        end), never the reset observation. ``truncated`` only marks the episode boundary for n-step
        chains; it does not stop bootstrapping. ``valid=False`` slots are never sampled.
        """
        n = self.n_envs
        t = self.pos
        self.obs[t] = np.reshape(obs, (n, self.obs_dim))
        self.action[t] = np.reshape(action, (n, self.act_dim))
        self.reward[t] = np.reshape(reward, (n,))
        self.next_obs[t] = np.reshape(next_obs, (n, self.obs_dim))
        term = np.reshape(terminated, (n,)).astype(bool)
        trunc = np.zeros(n, bool) if truncated is None else np.reshape(truncated, (n,)).astype(bool)
        ok = np.ones(n, bool) if valid is None else np.reshape(valid, (n,)).astype(bool)
        self.terminated[t] = term
        self.done[t] = term | trunc | ~ok  # an invalid slot is also a boundary
        self.n_valid += int(ok.sum()) - int(self.valid[t].sum())
        self.valid[t] = ok
        if self.tree is not None:
            p = np.where(ok, self.max_priority**self.alpha, 0.0)
            self.tree.update(np.arange(t * n, (t + 1) * n), p)
        self.pos = (t + 1) % self.rows
        self.full = self.full or self.pos == 0

    # --- sharing with a collector process ------------------------------------------------------
    def share_memory_(self) -> ReplayBuffer:
        """Move the arrays into shared memory (an anonymous shared mmap each), so a process forked
        after this call writes the transitions this one samples. Uniform replay only: the
        priority trees are not shared. Returns self."""
        if self.tree is not None:
            raise ValueError("share_memory_: a prioritised buffer cannot be shared")
        for name in ("obs", "action", "reward", "next_obs", "terminated", "done", "valid"):
            old = getattr(self, name)
            new = np.frombuffer(mmap.mmap(-1, max(old.nbytes, 1)), old.dtype, old.size).reshape(old.shape)
            new[...] = old
            setattr(self, name, new)
        return self

    def cursor(self) -> tuple[int, bool, int]:
        """(pos, full, n_valid): the bookkeeping :meth:`add` changes besides the arrays."""
        return self.pos, self.full, self.n_valid

    def set_cursor(self, cursor: tuple[int, bool, int]) -> None:
        """Adopt the bookkeeping of the copy a collector process added to (see share_memory_)."""
        self.pos, self.full, self.n_valid = int(cursor[0]), bool(cursor[1]), int(cursor[2])

    # --- sampling ------------------------------------------------------------------------------
    def sample(self, batch_size: int, rng: np.random.Generator) -> Batch:
        """Sample ``batch_size`` valid transitions (uniform, or by priority)."""
        if self.n_valid == 0:
            raise ValueError("cannot sample from a replay buffer with no valid transitions")
        weights = None
        if self.tree is None:
            idx = self._draw(rng, batch_size)
            bad = ~self.valid.reshape(-1)[idx]
            while bad.any():  # rejection: invalid slots are rare (one per episode at most)
                idx[bad] = self._draw(rng, int(bad.sum()))
                bad = ~self.valid.reshape(-1)[idx]
        else:
            total = self.tree.total
            u = (np.arange(batch_size) + rng.random(batch_size)) * (
                total / batch_size
            )  # stratified
            idx = self.tree.find(np.minimum(u, np.nextafter(total, 0.0)))
            p = self.tree.sum[idx + self.tree.size]
            # w_i = (N P_i)^-beta / max_j (N P_j)^-beta = (p_i / p_min)^-beta
            w = (p / self.tree.min_leaf) ** (-self.beta)
            weights = torch.from_numpy(w.astype(np.float32)).to(self.device)
        self.n_sampled += 1
        return self.gather(idx)._replace(weights=weights)

    def _draw(self, rng: np.random.Generator, k: int) -> np.ndarray:
        """``k`` uniform flat indices of stored transitions. Once the ring is full, the oldest row
        (the next to be overwritten) is left out: a collector process may be writing it now."""
        if not (self.full and self.rows > 1):
            return rng.integers(0, len(self), size=k)
        idx = rng.integers(0, len(self) - self.n_envs, size=k)
        return idx + (idx >= self.pos * self.n_envs) * self.n_envs

    def gather(self, indices: np.ndarray) -> Batch:
        """The batch at flat indices (``t * n_envs + e``), with n-step returns; no weights."""
        idx = np.asarray(indices, dtype=np.int64)
        if self.n_step == 1:  # flat `take`s: several times faster than 2-D fancy indexing
            reward = self.reward.reshape(-1).take(idx)
            next_obs = self.next_obs.reshape(-1, self.obs_dim).take(idx, axis=0)
            discount = self.gamma * (1.0 - self.terminated.reshape(-1).take(idx))
        else:
            reward, next_obs, discount = self._returns(*np.divmod(idx, self.n_envs))
        to = self._to_torch
        return Batch(
            obs=to(self.obs.reshape(-1, self.obs_dim).take(idx, axis=0)),
            action=to(self.action.reshape(-1, self.act_dim).take(idx, axis=0)),
            reward=to(reward),
            next_obs=to(next_obs),
            discount=to(discount),
            weights=None,
            indices=idx,
        )

    def _to_torch(self, a: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(np.ascontiguousarray(a, dtype=np.float32)).to(self.device)

    def _returns(self, rows: np.ndarray, envs: np.ndarray) -> tuple[np.ndarray, ...]:
        """n-step reward sum, next observation and discount for transitions ``(rows, envs)``.

        The chain from row t takes steps t, t+1, ... while the previous step was not ``done`` and
        the row has been written (it never runs past the newest row into old data).
        """
        k = np.arange(self.n_step)
        chain = (rows[:, None] + k) % self.rows  # (B, n) rows of steps 0..n-1
        e = envs[:, None]
        newest = (self.pos - 1) % self.rows
        written = k <= (newest - rows[:, None]) % self.rows  # step k exists in the buffer
        done = self.done[chain, e]
        dones_before = np.cumsum(done, axis=1) - done  # dones among steps 0..k-1
        alive = written & (dones_before == 0)  # monotone in k, alive[:, 0] is True
        reward = (self.reward[chain, e] * alive * self._gamma_pow[: self.n_step]).sum(axis=1)
        steps = alive.sum(axis=1)  # k in gamma^k
        last = chain[np.arange(len(rows)), steps - 1]
        discount = self._gamma_pow[steps] * (1.0 - self.terminated[last, envs])
        return reward, self.next_obs[last, envs], discount

    def update_priorities(self, indices: np.ndarray, td_errors: np.ndarray | torch.Tensor) -> None:
        """Set priorities (|td| + eps)^alpha for the flat ``indices`` returned by :meth:`sample`."""
        if self.tree is None:
            raise ValueError("update_priorities needs a buffer made with prioritized=True")
        if isinstance(td_errors, torch.Tensor):
            td_errors = td_errors.detach().cpu().numpy()
        p = np.abs(np.asarray(td_errors, dtype=np.float64)).reshape(-1) + self.eps
        self.max_priority = max(self.max_priority, float(p.max()))
        p = np.where(self.valid.reshape(-1)[indices], p**self.alpha, 0.0)
        self.tree.update(indices, p)

    # --- persistence ---------------------------------------------------------------------------
    def save(self, path: str | os.PathLike) -> None:
        """Write the filled part to an uncompressed ``.npz`` atomically (temp file + os.replace)."""
        path = os.fspath(path)
        n = self.rows if self.full else self.pos
        arrays = {
            "format": np.array(_FORMAT),
            "meta": np.array(
                [
                    self.obs_dim,
                    self.act_dim,
                    self.n_envs,
                    self.rows,
                    self.pos,
                    int(self.full),
                    self.n_sampled,
                ],
                dtype=np.int64,
            ),
            "max_priority": np.array(self.max_priority),
            "alpha": np.array(self.alpha),
            "obs": self.obs[:n],
            "action": self.action[:n],
            "reward": self.reward[:n],
            "next_obs": self.next_obs[:n],
            "terminated": self.terminated[:n],
            "done": self.done[:n],
            "valid": self.valid[:n],
        }
        if self.tree is not None:
            arrays["priorities"] = self.tree.leaves[: n * self.n_envs].copy()
        atomic.write(path, lambda f: np.savez(f, **arrays))  # streamed: no second copy in memory

    def load(self, path: str | os.PathLike) -> None:
        """Load a file written by :meth:`save` into this (same-shaped) buffer.

        Raises:
            ValueError: naming the file, if it is corrupt or was saved with other dimensions.
        """
        path = os.fspath(path)
        try:
            with np.load(path, allow_pickle=False) as f:
                if "format" not in f.files or str(f["format"]) != _FORMAT:
                    raise ValueError("not a flightrl replay buffer file")
                obs_dim, act_dim, n_envs, rows, pos, full, n_sampled = (int(x) for x in f["meta"])
                want = (self.obs_dim, self.act_dim, self.n_envs, self.rows)
                if (obs_dim, act_dim, n_envs, rows) != want:
                    raise ValueError(
                        f"saved with (obs_dim, act_dim, n_envs, rows) = "
                        f"{(obs_dim, act_dim, n_envs, rows)}, this buffer has {want}"
                    )
                n = rows if full else pos
                for name in ("obs", "action", "reward", "next_obs", "terminated", "done", "valid"):
                    a = f[name]
                    dst = getattr(self, name)
                    if a.shape != (n, *dst.shape[1:]):
                        raise ValueError(f"array {name!r} has shape {a.shape}")
                    dst[:n] = a
                priorities = f["priorities"] if "priorities" in f.files else None
                alpha, max_priority = float(f["alpha"]), float(f["max_priority"])
        except (OSError, EOFError, KeyError, zipfile.BadZipFile, ValueError) as e:
            raise ValueError(f"{path}: cannot load replay buffer: {e}") from e
        self.pos, self.full, self.n_sampled = pos, bool(full), n_sampled
        self.max_priority = max_priority
        self.n_valid = int(self.valid[:n].sum())
        if self.tree is not None:
            if priorities is None:  # saved uniform: every valid transition at max priority
                p = self.valid[:n].reshape(-1) * max_priority**self.alpha
            else:  # re-exponentiate if alpha changed
                p = priorities ** (self.alpha / alpha) if alpha > 0 else priorities
            self.tree.set_all(p)
