"""Running tasks in parallel: on Ray workers, or on local processes without Ray.

`run_tasks(fn, arg_lists, workers, backend, address)` runs ``fn(*args)`` for every args with at
most `workers` at a time and yields (index, result) as they complete; a task's exception is
raised in the caller as its own type. `flightrl eval --workers N` spreads its episodes with it
(`flightrl.evaluation.runner`), and `flightrl.training.sweep` shares `start_ray` / `quiet_ray`.

Backends:
- "ray": Ray tasks (`pip install "flightrl[ray]"`). Without `address` it starts a local Ray
  instance with N CPUs and stops it afterwards; with `address` ("auto", "ray://host:10001",
  "host:6379") it joins that cluster and keeps at most N tasks in flight. An instance already
  started in this process (`ray.init`) is used as it is.
- "processes": a local process pool (forkserver, or spawn where fork is unavailable).
- "auto" (default): "ray" when Ray is installed, else "processes".
"""

from __future__ import annotations

import concurrent.futures as cf
import logging
import multiprocessing
import os
import warnings
from collections.abc import Callable, Iterable, Iterator, Sequence
from typing import Any

RAY_EXTRA = 'the "ray" extra is not installed: pip install "flightrl[ray]"'
BACKENDS = ("auto", "ray", "processes")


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
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {', '.join(BACKENDS)}; got {backend!r}")
    if backend == "auto":
        backend = "ray" if (address or ray_installed()) else "processes"
    if backend == "ray" and not ray_installed():
        raise ValueError(("--address needs Ray: " if address else "--backend ray: ") + RAY_EXTRA)
    if backend == "processes" and address:
        raise ValueError("--address joins a Ray cluster: it needs backend ray (or auto)")
    return backend


def _process_context(preload: Sequence[str]):
    methods = multiprocessing.get_all_start_methods()
    if "forkserver" in methods:
        ctx = multiprocessing.get_context("forkserver")
        ctx.set_forkserver_preload(["flightrl.evaluation.parallel", *preload])
        return ctx
    return multiprocessing.get_context("spawn")


def run_tasks(fn: Callable, arg_lists: Iterable[tuple], workers: int, backend: str = "auto",
              address: str | None = None, preload: Sequence[str] = ()) -> Iterator[tuple[int, Any]]:
    """Run fn(*args) for every args in `arg_lists` with at most `workers` at a time; yield
    (index, result) in completion order. A task's exception is raised here, as its own type.
    `preload`: modules a forkserver imports once for all its workers (the one defining `fn`)."""
    backend = resolve_backend(backend, address)
    if backend == "processes":
        with cf.ProcessPoolExecutor(max_workers=workers, mp_context=_process_context(preload)) as pool:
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
    todo = list(enumerate(arg_lists))[::-1]  # (the caller bounds the number of tasks)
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
