"""A vector env whose environments live in a few worker processes (by default one).

Gymnasium's AsyncVectorEnv gives every environment its own process. A trainer that learns while
it collects then has three busy processes on a 2-core machine: every step wakes two workers, and
they preempt the learner (measured: 2 async envs trained slower than 1 env in-process). Here the
environments are split among `workers` processes, each stepping its share with a SyncVectorEnv,
so with one worker the learner keeps one core and JSBSim the other.

The API is the subset the trainer uses, with Gymnasium's semantics (same-step autoreset, infos
as dicts of arrays with "_key" masks): ``reset(seed=[...])``, ``step_async`` / ``step_wait``,
``step``, ``call(name, *args)``, ``close``. ``workers=0`` steps the envs in this process.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import time
import traceback
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

_SAME_STEP = gym.vector.AutoresetMode.SAME_STEP


SPIN_S = 0.02  # the trainer polls this long before blocking: a blocked process wakes up late


class _WorkerError(RuntimeError):
    pass


def spin_recv(conn):
    """``conn.recv()`` for the trainer's side of a worker pipe: spin on ``poll`` for up to SPIN_S
    first. The trainer waits for an answer due within a few ms, and a process that blocks
    instead is woken ~0.1-1 ms late on the 2-core VM. The workers block: one spinning on the
    other vCPU slowed the learner's update 5-27 %, and their wake-up is hidden behind the
    learner's updates (bench/results/train_speed_notes.md)."""
    deadline = time.perf_counter() + SPIN_S
    while not conn.poll(0) and time.perf_counter() < deadline:
        pass
    return conn.recv()


def _select(infos: dict, keys: tuple[str, ...] | None) -> dict:
    """The vector infos under ``keys`` and their "_key" masks (all of them if keys is None)."""
    if keys is None:
        return infos
    return {k: v for k, v in infos.items() if k.lstrip("_") in keys}


class _TrainerGone(Exception):
    """The trainer's end of the pipe is closed (it exited or was killed)."""


def _send(conn, message) -> None:
    try:
        conn.send(message)
    except (OSError, EOFError):  # BrokenPipeError, ConnectionResetError: nobody to answer
        raise _TrainerGone from None


def serve(conn, build: Callable[[], Any], handle: Callable[[Any, str, Any], Any],
          parent_ends: list) -> None:
    """A worker process's loop: ``state = build()`` (its ``close()`` is called at the end), then
    answer each (command, data) request with ("ok", handle(state, command, data)), or ("error",
    traceback), until "close" or the trainer's end of the pipe closes. A trainer that is gone
    (killed, even mid-request) ends the loop quietly: there is no one left to tell."""
    for end in parent_ends:  # inherited by fork: while open here, a dead trainer gives no EOF
        end.close()
    state = None
    try:
        try:
            state = build()
        except Exception:  # noqa: BLE001 - e.g. the envs failed to build: the trainer raises it
            _send(conn, ("error", traceback.format_exc()))
            return
        _send(conn, ("ok", None))
        while True:
            try:
                cmd, data = conn.recv()
            except (OSError, EOFError):  # EOF, or ECONNRESET when it died with a request unread
                raise _TrainerGone from None
            if cmd == "close":
                break
            try:
                out = ("ok", handle(state, cmd, data))
            except Exception:  # noqa: BLE001 - reported to the trainer, which raises it
                out = ("error", traceback.format_exc())
            _send(conn, out)
    except (_TrainerGone, KeyboardInterrupt):
        pass
    finally:
        try:
            if state is not None:
                state.close()
        except Exception:  # noqa: BLE001 - closing after the trainer is gone: nothing to report to
            pass
        conn.close()


class Worker:
    """The trainer's end of one :func:`serve` process: start it, receive its answers, stop it.

    ``target(child_conn, *args, parent_ends)`` runs in the child; ``parent_ends`` are this and
    ``siblings``' pipe ends, and ``inherited`` (other connections of this process, e.g. a
    collector's own pipe to its trainer), which the child closes (so a dead parent gives EOF).
    """

    def __init__(self, ctx, target: Callable, args: tuple, siblings: list[Worker] = (),
                 inherited: list = ()) -> None:
        self.conn, child = ctx.Pipe()
        ends = [w.conn for w in siblings] + [self.conn] + list(inherited)
        self.proc = ctx.Process(target=target, args=(child, *args, ends), daemon=True)
        self.proc.start()
        child.close()

    def receive(self, error: type[Exception], name: str):
        """The next answer; ``error`` ("{name} process died" / "{name} failed: traceback")."""
        try:
            status, out = spin_recv(self.conn)
        except (EOFError, BrokenPipeError, ConnectionResetError):
            raise error(f"{name} process died") from None
        if status == "error":
            raise error(f"{name} failed:\n{out}")
        return out

    def stop(self) -> None:
        """Ask it to close, then join it (terminate after 5 s)."""
        try:
            self.conn.send(("close", None))
        except (BrokenPipeError, OSError):
            pass
        self.conn.close()
        self.proc.join(timeout=5)
        if self.proc.is_alive():
            self.proc.terminate()


def _serve(conn, env_fns: list[Callable[[], gym.Env]], info_keys: tuple[str, ...] | None,
           parent_ends: list) -> None:
    """Worker loop: own a SyncVectorEnv and answer "step", "reset" and "call" requests."""

    def handle(envs: gym.vector.SyncVectorEnv, cmd: str, data):
        if cmd == "step":
            *out, infos = envs.step(data)
            return (*out, _select(infos, info_keys))
        if cmd == "reset":
            return envs.reset(seed=data)
        return envs.call(data[0], *data[1])  # "call"

    serve(conn, lambda: gym.vector.SyncVectorEnv(env_fns, autoreset_mode=_SAME_STEP), handle,
          parent_ends)


def _merge_infos(parts: list[dict], sizes: list[int]) -> dict:
    """Concatenate per-worker vector infos (dicts of arrays, "_key" masks, nested dicts)."""
    out: dict = {}
    for key in dict.fromkeys(k for p in parts for k in p):
        values = [p.get(key) for p in parts]
        if any(isinstance(v, dict) for v in values):
            out[key] = _merge_infos([v if isinstance(v, dict) else {} for v in values], sizes)
            continue
        like = next(np.asarray(v) for v in values if v is not None)
        fill = None if like.dtype == object else np.zeros((), like.dtype)
        out[key] = np.concatenate([
            np.asarray(v) if v is not None else np.full((n, *like.shape[1:]), fill, like.dtype)
            for v, n in zip(values, sizes, strict=True)
        ])
    return out


class WorkerVectorEnv:
    """`len(env_fns)` envs stepped by `workers` processes (0 = in this process).

    ``info_keys``: the only step infos the workers send back (with their "_key" masks), e.g.
    ``("final_obs", "reward_terms")``; unpickling all of them cost the trainer ~3 % of its loop.
    None = all. ``inherited``: connections of this process the workers must not keep open
    (see `Worker`).
    """

    def __init__(self, env_fns: list[Callable[[], gym.Env]], workers: int = 1,
                 info_keys: tuple[str, ...] | None = None, inherited: list = ()) -> None:
        if workers < 0:
            raise ValueError(f"workers must be >= 0, got {workers}")
        self.num_envs = len(env_fns)
        self._local = None
        self._info_keys = info_keys
        self._workers: list[Worker] = []
        if workers == 0:
            self._local = gym.vector.SyncVectorEnv(env_fns, autoreset_mode=_SAME_STEP)
            self._sizes = [self.num_envs]
        else:
            chunks = [list(c) for c in np.array_split(np.arange(self.num_envs), min(workers, self.num_envs))]
            self._sizes = [len(c) for c in chunks]
            ctx = mp.get_context("fork" if os.name != "nt" else "spawn")
            for chunk in chunks:
                self._workers.append(Worker(ctx, _serve, ([env_fns[i] for i in chunk], info_keys),
                                            self._workers, inherited))
            self._receive()  # each worker built its envs
        self._pending = None

    # ------------------------------------------------------------------------- transport
    @property
    def _procs(self) -> list:
        return [w.proc for w in self._workers]

    def _receive(self) -> list:
        try:
            return [w.receive(_WorkerError, "an environment worker") for w in self._workers]
        except _WorkerError:
            self.close()
            raise

    def _split(self, values) -> list:
        return np.split(np.asarray(values), np.cumsum(self._sizes)[:-1])

    # ------------------------------------------------------------------------------- API
    def reset(self, seed: list[int] | None = None):
        if self._local is not None:
            return self._local.reset(seed=seed)
        seeds = self._split(seed) if seed is not None else [None] * len(self._workers)
        for w, s in zip(self._workers, seeds, strict=True):
            w.conn.send(("reset", None if s is None else [int(x) for x in s]))
        parts = self._receive()
        return np.concatenate([p[0] for p in parts]), _merge_infos([p[1] for p in parts], self._sizes)

    def step_async(self, actions: np.ndarray) -> None:
        if self._local is not None:
            self._pending = actions
            return
        for w, a in zip(self._workers, self._split(actions), strict=True):
            w.conn.send(("step", a))

    def step_wait(self):
        if self._local is not None:
            *out, infos = self._local.step(self._pending)
            return (*out, _select(infos, self._info_keys))
        parts = self._receive()
        if len(parts) == 1:
            return parts[0]
        obs, rew, term, trunc = (np.concatenate([p[i] for p in parts]) for i in range(4))
        return obs, rew, term, trunc, _merge_infos([p[4] for p in parts], self._sizes)

    def step(self, actions: np.ndarray):
        self.step_async(actions)
        return self.step_wait()

    def call(self, name: str, *args) -> tuple:
        """Call method `name` of every env; its results in env order."""
        if self._local is not None:
            return self._local.call(name, *args)
        for w in self._workers:
            w.conn.send(("call", (name, args)))
        return tuple(x for part in self._receive() for x in part)

    def close(self) -> None:
        if self._local is not None:
            self._local.close()
            self._local = None
        for w in self._workers:
            w.stop()
        self._workers = []

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # noqa: BLE001 - interpreter shutdown
            pass
