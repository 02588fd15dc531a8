"""Collection for the off-policy trainer: explore, step the envs, write the replay buffer.

The trainer calls ``start(step)``, runs the step's updates, then ``finish()``. By default
(``train.env_workers >= 1`` and uniform replay) one worker process, forked at construction, does
the whole collection step while the learner updates: it explores with a shared-memory copy of the
actor (published by ``start``), steps its envs and adds the transitions to the replay buffer's
shared arrays (`ReplayBuffer.share_memory_`). The learner's process only samples and learns, so
on 2 cores one core learns and the other collects: the explore, pickling and buffer writes that
cost the learner ~20 % of its loop when they ran there (bench/results/train_speed_notes.md) are
off its core. With ``env_workers = 0``, or with prioritised replay (its trees are not shared),
the same step runs in this process around the updates: explore before them, the env step and
the buffer write after (the envs may still step in `flightrl.training.vector` workers).

Both ways give the same run bit for bit (tests/test_collector.py): exploration draws from the
agent's own generators (a checkpoint fetches the worker's back with :meth:`Collector.sync_agent`),
it uses the actor as it was before the step's updates, and those updates never see the step's
transitions.
"""

from __future__ import annotations

import copy
import multiprocessing as mp
import signal
from collections.abc import Callable

import gymnasium as gym
import numpy as np
import torch

from flightrl.agents.ddpg import DDPG
from flightrl.agents.replay import ReplayBuffer
from flightrl.training.vector import Worker, WorkerVectorEnv, serve

INFO_KEYS = ("final_obs", "reward_terms")  # the step infos collection reads


class _Steps:
    """Collection where the envs are: explore, then record the env step's results."""

    def __init__(self, envs: WorkerVectorEnv, agent: DDPG, buffer: ReplayBuffer) -> None:
        self.envs, self.agent, self.buffer = envs, agent, buffer
        self.obs: np.ndarray | None = None
        self.ep_return = np.zeros(envs.num_envs)
        self.term_sums: dict[str, np.ndarray] = {}
        self.n_terms = 0

    def reset(self, seeds: list[int]) -> None:
        self.obs, _ = self.envs.reset(seed=seeds)
        self.ep_return[:] = 0.0

    def close(self) -> None:
        self.envs.close()

    def act(self, step: int) -> np.ndarray:
        return self.agent.explore(self.obs, step)

    def record(self, actions: np.ndarray, result: tuple) -> list[float]:
        """Write the transitions; returns the returns of the episodes that just ended."""
        next_obs, reward, terminated, truncated, infos = result
        done = terminated | truncated
        real_next = next_obs
        if done.any():  # the real last observation, not the autoreset's first
            real_next = next_obs.copy()
            for i in np.flatnonzero(done):
                real_next[i] = infos["final_obs"][i]
        self.buffer.add(self.obs, actions, reward, real_next, terminated, truncated)
        self.obs = next_obs
        self.ep_return += reward
        finished = [float(self.ep_return[i]) for i in np.flatnonzero(done)]
        if done.any():
            self.ep_return[done] = 0.0
            self.agent.reset_noise(done)
        terms = infos.get("reward_terms")
        if terms:
            for k, v in terms.items():
                if not k.startswith("_"):  # skip the vector env's "_name" masks
                    self.term_sums[k] = self.term_sums.get(k, 0.0) + v  # per-env arrays
            self.n_terms += 1
        return finished

    def drain_reward_terms(self) -> dict[str, float]:
        """Mean of each reward term per env step since the last call."""
        out = {k: float(np.mean(v)) / max(self.n_terms, 1) for k, v in self.term_sums.items()}
        self.term_sums, self.n_terms = {}, 0
        return out


def _serve(conn, make_envs: Callable[[list], WorkerVectorEnv], agent: DDPG, buffer: ReplayBuffer,
           actor: torch.nn.Module, parent_ends: list) -> None:
    """The collector process: explore, step and write the buffer on each "collect" request."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C and SIGTERM are the trainer's to handle
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    torch.set_num_threads(1)
    agent.actor = actor  # this process's copy of the agent explores with the published actor
    # With env_workers >= 2 this process starts the env workers itself. multiprocessing forbids
    # children of a daemonic process (they could outlive it); ours cannot: they hold no end of
    # this process's pipe to the trainer (`inherited`) and exit on EOF when this process ends.
    mp.current_process().daemon = False

    def handle(steps: _Steps, cmd: str, data):
        if cmd == "collect":
            actions = steps.act(data)
            return steps.record(actions, steps.envs.step(actions)), buffer.cursor()
        if cmd == "reset":
            return steps.reset(data)
        if cmd == "call":
            return steps.envs.call(data[0], *data[1])
        if cmd == "drain_reward_terms":
            return steps.drain_reward_terms()
        return agent.explore_rng.bit_generator.state, agent.noise.state_dict()  # "explore_state"

    serve(conn, lambda: _Steps(make_envs([conn]), agent, buffer), handle, parent_ends)


class CollectorError(RuntimeError):
    pass


class Collector:
    """Collects for ``agent`` into ``buffer`` from ``len(env_fns)`` envs (see the module doc).

    ``env_workers``: 0 = all in this process; 1 = one collector process with the envs in it;
    N > 1 = one collector process whose envs step in N `flightrl.training.vector` processes. Prioritised
    replay, and platforms without ``fork``, collect in this process (the envs still in
    ``env_workers`` processes). Moving the buffer to shared memory briefly holds it twice.
    """

    def __init__(self, env_fns: list[Callable[[], gym.Env]], agent: DDPG, buffer: ReplayBuffer,
                 env_workers: int = 1) -> None:
        if env_workers < 0:
            raise ValueError(f"env_workers must be >= 0, got {env_workers}")
        self.agent, self.buffer = agent, buffer
        self.in_worker = (env_workers >= 1 and not buffer.prioritized
                          and "fork" in mp.get_all_start_methods())  # the worker shares by fork
        self._worker: Worker | None = None
        self._steps: _Steps | None = None
        if not self.in_worker:
            self._steps = _Steps(WorkerVectorEnv(env_fns, env_workers, INFO_KEYS), agent, buffer)
            return
        buffer.share_memory_()
        shared = copy.deepcopy(agent.actor).requires_grad_(False).share_memory()
        self._publish = (list(shared.parameters()), list(agent.actor.parameters()))
        inner = 0 if env_workers == 1 else env_workers

        def make_envs(inherited: list) -> WorkerVectorEnv:
            return WorkerVectorEnv(env_fns, inner, INFO_KEYS, inherited)

        self._worker = Worker(mp.get_context("fork"), _serve, (make_envs, agent, buffer, shared))
        self._request(None)  # the envs were built

    # ------------------------------------------------------------------------- transport
    def _request(self, message: tuple | None):
        """Send ``message`` (None: only receive) and return the worker's answer."""
        try:
            if message is not None:
                self._worker.conn.send(message)
            return self._worker.receive(CollectorError, "the collector")
        except BrokenPipeError:
            self.close()
            raise CollectorError("the collector process died") from None
        except CollectorError:
            self.close()
            raise

    # ------------------------------------------------------------------------------- API
    def reset(self, seeds: list[int]) -> None:
        """Reset every env (seeded) and the episode returns."""
        if self.in_worker:
            self._request(("reset", seeds))
        else:
            self._steps.reset(seeds)

    def start(self, step: int) -> None:
        """Begin collecting global env step ``step`` with the actor as it is now."""
        if self.in_worker:
            with torch.no_grad():
                torch._foreach_copy_(*self._publish)
            self._worker.conn.send(("collect", step))
        else:
            self._actions = self._steps.act(step)
            self._steps.envs.step_async(self._actions)

    def finish(self) -> list[float]:
        """End the step begun by :meth:`start`: its transitions are in the buffer. Returns the
        returns of the episodes that ended."""
        if not self.in_worker:
            return self._steps.record(self._actions, self._steps.envs.step_wait())
        finished, cursor = self._request(None)
        self.buffer.set_cursor(cursor)
        return finished

    def call(self, name: str, *args) -> tuple:
        """Call method ``name`` of every env; their results in env order."""
        if self.in_worker:
            return self._request(("call", (name, args)))
        return self._steps.envs.call(name, *args)

    def drain_reward_terms(self) -> dict[str, float]:
        """Mean of each reward term per env step since the last call."""
        if self.in_worker:
            return self._request(("drain_reward_terms", None))
        return self._steps.drain_reward_terms()

    def connections(self) -> list:
        """This process's pipe ends to the collector process (none when collecting here): a
        process forked later must close them, so that the collector sees the trainer go."""
        return [self._worker.conn] if self._worker is not None else []

    def sync_agent(self) -> None:
        """Bring the worker's exploration state (generator, OU noise) into ``agent``, so that
        ``agent.state_dict()`` holds all of it, e.g. for a checkpoint."""
        if self.in_worker:
            rng_state, noise_state = self._request(("explore_state", None))
            self.agent.explore_rng.bit_generator.state = rng_state
            self.agent.noise.load_state_dict(noise_state)

    def close(self) -> None:
        if self._steps is not None:
            self._steps.close()
            self._steps = None
        if self._worker is not None:
            self._worker.stop()
            self._worker = None

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # noqa: BLE001 - interpreter shutdown
            pass
