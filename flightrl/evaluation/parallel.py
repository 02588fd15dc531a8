"""Parallel evaluation: episodes spread over Ray workers, or over local processes without Ray.

`flightrl eval ... --workers N [--address ADDR] [--backend auto|ray|processes]` lands here
(`evaluate_entries`). The unit of work is a chunk of consecutive seeds of one entry
(`flightrl.evaluation.evaluate.fly_episodes`): a worker builds the env and the agent once per chunk, flies
the episodes and scores them, and sends back the flight logs and metrics. The parent writes every
file (flight logs, recordings, eval.json), so workers on other machines need no shared disk, and
it aggregates the episodes in seed order. JSBSim episodes are bit-for-bit deterministic per seed
and the policy runs with one torch thread in both cases, so the metrics are identical to the
serial run's; only the timings (`wall_s`) differ.

Backends:
- "ray": Ray tasks (`pip install "flightrl[ray]"`). Without `address` it starts a local Ray
  instance with N CPUs and stops it afterwards; with `address` ("auto", "ray://host:10001",
  "host:6379") it joins that cluster and keeps at most N tasks in flight. An instance already
  started in this process (`ray.init`) is used as it is.
- "processes": a local process pool (forkserver, or spawn where fork is unavailable).
- "auto" (default): "ray" when Ray is installed, else "processes".

`start_ray` and `quiet_ray` are shared with `flightrl.training.sweep`.
"""

from __future__ import annotations

import concurrent.futures as cf
import logging
import math
import multiprocessing
import os
import pickle
import time
import warnings
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

RAY_EXTRA = 'the "ray" extra is not installed: pip install "flightrl[ray]"'


def ray_installed() -> bool:
    try:
        import ray  # noqa: F401
    except ImportError:
        return False
    return True


def quiet_ray() -> None:
    """Environment settings that keep Ray and Tune from flooding the terminal (and from
    phoning home); set before Ray is imported or started. Values the user set win."""
    for key, value in {
        "RAY_USAGE_STATS_ENABLED": "0",          # no usage-stats prompt or upload
        "RAY_AIR_NEW_OUTPUT": "0",               # Tune's classic reporter, which verbose=0 silences
        "TUNE_DISABLE_AUTO_CALLBACK_LOGGERS": "1",  # no CSV/JSON/TensorBoard files of Tune's own
        "RAY_CHDIR_TO_TRIAL_DIR": "0",           # trials keep the driver's working directory
        "TUNE_WARN_EXCESSIVE_EXPERIMENT_CHECKPOINT_SYNC_THRESHOLD_S": "1e9",
        "RAY_DEDUP_LOGS": "1",
        "RAY_ACCEL_ENV_VAR_OVERRIDE_ON_ZERO": "0",
    }.items():
        os.environ.setdefault(key, value)
    for name in ("ray", "ray.tune", "ray.train", "ray.data", "ray._private", "ray.air"):
        logging.getLogger(name).setLevel(logging.ERROR)
    warnings.filterwarnings("ignore", module=r"ray(\.|$)")


def start_ray(address: str | None = None, num_cpus: int | None = None) -> bool:
    """Make sure Ray is running in this process: join `address`, or start a local instance
    with `num_cpus` CPUs (None = all). Returns True when this call started it (the caller then
    shuts it down). ValueError if Ray is not installed or the cluster cannot be reached."""
    quiet_ray()
    try:
        import ray
    except ImportError:
        raise ValueError(RAY_EXTRA) from None
    if ray.is_initialized():
        return False
    kwargs: dict[str, Any] = dict(include_dashboard=False, log_to_driver=False,
                                  logging_level=logging.ERROR, configure_logging=True)
    if address:
        _check_reachable(address)
    try:
        if address:
            ray.init(address=address, **kwargs)
        else:
            ray.init(address="local", num_cpus=num_cpus, **kwargs)  # never a stray cluster
    except (ConnectionError, RuntimeError, TimeoutError) as e:
        where = f"the Ray cluster at {address!r}" if address else "a local Ray instance"
        msg = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise ValueError(f"cannot start or join {where}: {msg}") from None
    quiet_ray()  # ray.init reconfigures its loggers
    return True


def _check_reachable(address: str, timeout_s: float = 5.0) -> None:
    """ValueError if a host:port (or ray://host:port) address does not accept connections:
    Ray itself retries an unreachable address for minutes, printing warnings."""
    hostport = address.split("://", 1)[-1]
    host, sep, port = hostport.rpartition(":")
    if not sep or not port.isdigit() or not host:
        return  # "auto", "local" or a form Ray resolves itself
    import socket

    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s).close()
    except OSError as e:
        raise ValueError(f"cannot reach the Ray cluster at {address!r}: {e.strerror or e} "
                         "(is `ray start --head` running there, and the port open?)") from None


def ray_cpus() -> int:
    """CPUs of the running Ray instance or cluster (at least 1)."""
    import ray

    return max(1, int(ray.cluster_resources().get("CPU", 1)))


def resolve_backend(backend: str, address: str | None) -> str:
    if backend not in ("auto", "ray", "processes"):
        raise ValueError(f"backend must be one of auto, ray, processes; got {backend!r}")
    if backend == "auto":
        backend = "ray" if (address or ray_installed()) else "processes"
    if backend == "ray" and not ray_installed():
        raise ValueError(("--address needs Ray: " if address else "--backend ray: ") + RAY_EXTRA)
    if backend == "processes" and address:
        raise ValueError("--address joins a Ray cluster: it needs backend ray (or auto)")
    return backend


# --------------------------------------------------------------------------------- workers
def _fly_task(agent, entry, seeds, aircraft, env_overrides, lead_in_s, init):
    """One chunk of episodes in a worker, with one torch thread (as the serial run)."""
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:
        pass
    from flightrl.evaluation.evaluate import fly_episodes

    return fly_episodes(agent, entry, seeds, aircraft, env_overrides, lead_in_s, init)


def _process_context():
    methods = multiprocessing.get_all_start_methods()
    if "forkserver" in methods:
        ctx = multiprocessing.get_context("forkserver")
        ctx.set_forkserver_preload(["flightrl.evaluation.evaluate", "flightrl.evaluation.parallel"])
        return ctx
    return multiprocessing.get_context("spawn")


def run_tasks(fn: Callable, arg_lists: Sequence[tuple], workers: int, backend: str = "auto",
              address: str | None = None) -> Iterator[tuple[int, Any]]:
    """Run fn(*args) for every args in `arg_lists` with at most `workers` at a time; yield
    (index, result) in completion order. A task's exception is raised here, as its own type."""
    backend = resolve_backend(backend, address)
    if backend == "processes":
        with cf.ProcessPoolExecutor(max_workers=workers, mp_context=_process_context()) as pool:
            futures = {pool.submit(fn, *args): i for i, args in enumerate(arg_lists)}
            try:
                for fut in cf.as_completed(futures):
                    yield futures[fut], fut.result()
            except BaseException:
                pool.shutdown(wait=False, cancel_futures=True)
                raise
        return
    import ray

    owned = start_ray(address, num_cpus=None if address else workers)
    remote = ray.remote(num_cpus=1, max_retries=1)(fn)
    pending: dict[Any, int] = {}
    todo = list(enumerate(arg_lists))[::-1]
    try:
        while todo or pending:
            while todo and len(pending) < workers:
                i, args = todo.pop()
                pending[remote.remote(*args)] = i
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                i = pending.pop(ref)
                try:
                    result = ray.get(ref)
                except ray.exceptions.RayTaskError as e:
                    cause = getattr(e, "cause", None)
                    if isinstance(cause, Exception):
                        raise cause from None
                    raise
                yield i, result
    finally:
        for ref in pending:
            ray.cancel(ref, force=True)
        if owned:
            ray.shutdown()


# ------------------------------------------------------------------------------ evaluation
def _chunks(seeds: list[int], size: int) -> list[list[int]]:
    return [seeds[i:i + size] for i in range(0, len(seeds), size)]


def evaluate_entries(agent, entries: Sequence, episodes: int, seed: int, aircraft: str,
                     env_overrides: Mapping[str, Any], lead_in_s: float, init: dict[str, float],
                     out_dir: Path | None, sink: Any, progress: Any, agent_info: dict, *,
                     workers: int, address: str | None = None,
                     backend: str = "auto") -> dict[str, dict]:
    """The records of `entries` (as `flightrl.evaluation.evaluate._evaluate_entry` makes them, one by one)
    with their episodes spread over `workers`. Returns {entry id: record} in entry order."""
    from flightrl.evaluation import evaluate as ev

    backend = resolve_backend(backend, address)
    if backend == "processes":
        try:
            pickle.dumps(agent)
        except Exception as e:
            raise ValueError(f"cannot send the agent {agent!r} to worker processes ({e}): pass a "
                             "policy file, a controller name or a module-level factory") from None
    # Set up the first entry here, so that a bad policy or option fails with its own message
    # before anything is sent out (and the agent's name is known).
    env, _, info, *_ = ev._entry_setup(agent, entries[0], aircraft, env_overrides, lead_in_s, init)
    env.close()
    agent_info.update(info)
    total = episodes * len(entries)
    size = max(1, min(episodes, math.ceil(total / (4 * workers))))
    tasks = [(e, chunk) for e in entries for chunk in _chunks([seed + i for i in range(episodes)], size)]
    records: dict[str, dict] = {}
    eps: dict[str, dict[int, dict]] = {e.id: {} for e in entries}
    busy: dict[str, float] = {e.id: 0.0 for e in entries}
    if progress is not None:
        progress.start()
    args = [(agent, e, chunk, aircraft, dict(env_overrides), lead_in_s, dict(init)) for e, chunk in tasks]
    for i, (record, _info, flown) in run_tasks(_fly_task, args, workers, backend, address):
        entry = tasks[i][0]
        records.setdefault(entry.id, record)
        for s, log, m, wall in flown:
            t0 = time.perf_counter() - wall  # wall_s: flying in the worker + writing here
            eps[entry.id][s] = ev._save_episode(log, m, entry.id, s, out_dir, sink, t0)
            busy[entry.id] += time.perf_counter() - t0
            if progress is not None:
                progress.step(entry.id)
    out = {}
    for e in entries:
        rec = records[e.id]
        rec["seeds"] = [seed + i for i in range(episodes)]
        # wall_s of an entry: its episodes' times summed over the workers (they overlap in time)
        out[e.id] = ev._finish_record(rec, [eps[e.id][s] for s in rec["seeds"]], busy[e.id])
    return out
