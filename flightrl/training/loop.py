"""The run loop every trainer shares, whatever it learns.

`RunLoop` owns what is the same for every `flightrl train` run:

- the run directory: created only once the run's checks have passed (a refused config leaves
  none), probed for writing, cleared of the temp files of killed processes, `config.toml`
  written, and held under an exclusive `RunLock` for the run's life;
- `metrics.jsonl` (`MetricsLog`), with a "resume" row where a resumed run restarts;
- SIGINT and SIGTERM, from entering the loop's context (the trainer's set-up included) to
  leaving it: the first one stops the run cleanly (the loop finishes its iteration, then the
  final checkpoint; a signal during set-up stops it before its first iteration); later ones
  are ignored, so a second Ctrl-C cannot cut that short. No KeyboardInterrupt is raised in
  between: one raised inside a fork's handlers was swallowed, and the run went on;
- the progress bar (tqdm, on stderr);
- the cadence: a "train" row every `log_every` steps, an evaluation every `eval_every` (and,
  with `eval_every_s`, whenever that many seconds passed since the last one), a checkpoint every
  `checkpoint_every`, and the final checkpoint (and evaluation) at the end.

A trainer hands the loop a `Task`: what one iteration, a metrics row, an evaluation and a
checkpoint are. Anyone else plugs in through `Hooks`: `on_eval(step, result)` after every
evaluation and `should_stop()` before every iteration (the sweep's trial reporter sends the
evaluations to Ray Tune and stops a trial at the bar; `BarWatch` notes the bar, and can end a run there).
"""

from __future__ import annotations

import errno
import json
import math
import os
import re
import signal
import socket
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

from flightrl import atomic

# A run name is one folder name: no separators, no "." / "..", nothing a shell would mangle.
RUN_NAME = re.compile(r"[A-Za-z0-9_.-]+")


MAX_TORCH_THREADS = 256
MAX_EVAL_EPISODES = 10_000  # episodes per evaluation round
MAX_STEPS = 10_000_000_000  # env steps of one run (train.steps, --steps): years at 10k steps/s


def check_settings(checks: list[tuple[bool, str]], run: object) -> None:
    """A trainer's `[train]` checks: ValueError "train.<message>" for the first one that fails,
    then the run name (`check_run_name`)."""
    for ok, msg in checks:
        if not ok:
            raise ValueError(f"train.{msg}")
    check_run_name(run, "train.run")


def check_run_name(name: object, key: str = "run") -> None:
    """ValueError unless `name` is a single path component of letters, digits and `-_.`."""
    if not (isinstance(name, str) and RUN_NAME.fullmatch(name) and name not in (".", "..")):
        raise ValueError(f"{key} must be a folder name of letters, digits, '-', '_' and '.' "
                         f"(not '.' or '..'), got {name!r}")


# ------------------------------------------------------------------------------- metrics log
def _drop_torn_line(path: Path) -> None:
    """Cut a file back to its last newline (a line cut short by a full disk is dropped)."""
    with open(path, "rb+") as f:
        end = f.seek(0, os.SEEK_END)
        if end == 0:
            return
        f.seek(end - 1)
        if f.read(1) == b"\n":
            return
        pos = end
        while pos > 0:
            start = max(0, pos - 65536)
            f.seek(start)
            i = f.read(pos - start).rfind(b"\n")
            if i >= 0:
                f.truncate(start + i + 1)
                return
            pos = start
        f.truncate(0)


class MetricsLog:
    """Append-only metrics.jsonl; each line is written and flushed whole, so a kill loses nothing.

    A torn last line (a write cut short by a full disk) is dropped when the log is reopened, so
    every line of a file no process is writing parses. After a resume, a "resume" row marks where
    the steps restart (rows just before it, past its step, are from steps lost with the kill)."""

    def __init__(self, path: Path):
        self.path = path
        if path.is_file():
            _drop_torn_line(path)
        self.f = open(path, "a", buffering=1)

    def write(self, kind: str, step: int, **values) -> None:
        row = {"kind": kind, "step": step, "time": round(time.time(), 3), **values}
        try:
            self.f.write(json.dumps(row, default=float) + "\n")
            self.f.flush()
        except OSError as e:
            raise OSError(f"cannot write {self.path}: {e.strerror or e}") from None

    def close(self) -> None:
        self.f.close()


# ------------------------------------------------------------------------------ run directory
CHECKPOINT_NAMES = ("last.pt", "last.npz")  # a run's latest checkpoint, in checkpoints/


def resolve_run(resolve: Callable[[str | None, dict], object], config: str | None,
                run: str | None, resume: str | None, overrides: dict | None) -> tuple:
    """(config, run directory) of a `flightrl train` call. A resumed run reads its own
    config.toml; a new one reads `config` (or the default) and must not find a checkpoint in
    its directory. `run` names the new run; `resolve(path, overrides)` reads a config."""
    overrides = json.loads(json.dumps(overrides or {}))  # a deep copy
    if resume:
        run_dir = Path(resume)
        cfg_path = run_dir / "config.toml"
        if not cfg_path.is_file():
            raise FileNotFoundError(f"--resume {resume}: no config.toml in that run directory")
        return resolve(str(cfg_path), overrides), run_dir
    if run is not None:
        overrides.setdefault("train", {})["run"] = run
    cfg = resolve(config, overrides)
    run_dir = Path(cfg.train.logdir) / cfg.train.run
    if any((run_dir / "checkpoints" / name).exists() for name in CHECKPOINT_NAMES):
        raise ValueError(f"run directory {run_dir} already has a checkpoint: "
                         f"use --resume {run_dir} or another --run name")
    return cfg, run_dir


def pid_alive(pid: int) -> bool:
    """Whether a process with this pid exists on this machine."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # it exists, but is not ours to signal
        return True
    return True


def sweep_temp_files(*dirs: Path) -> None:
    """Remove `*.tmp<pid>` files left by a killed process (never read: resume uses final names)."""
    for d in dirs:
        for p in d.glob("*.tmp[0-9]*"):
            pid = p.name.rpartition(".tmp")[2]
            if pid.isdigit() and int(pid) != os.getpid() and not pid_alive(int(pid)):
                p.unlink(missing_ok=True)


class RunDirectoryBusy(ValueError):
    """Another live process holds the run directory's lock."""


_HELD_LOCKS: set[int] = set()  # file descriptors of the locks this process holds


def _forget_locks_in_child() -> None:
    """After a fork: close the child's copies of the lock files (the parent still holds the
    locks). A child that kept one open would keep the lock after the trainer is killed."""
    for fd in list(_HELD_LOCKS):
        try:
            os.close(fd)
        except OSError:
            pass
    _HELD_LOCKS.clear()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_forget_locks_in_child)


def _flock(fd: int) -> bool | None:
    """Try to take an exclusive flock: True, False (another process holds it) or None (this
    platform or file system has no flock)."""
    try:
        import fcntl
    except ImportError:
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as e:
        if e.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
            return False
        return None
    return True


class RunLock:
    """An exclusive lock on a run directory for the run's life: the file `lock` in it holds the
    owner's pid and host, under an `fcntl.flock` that the kernel drops when the owner dies.

    A second trainer on the same directory is refused with the owner's pid. A lock file left
    by a killed run (its flock gone with the process, or, where there is no flock, its pid no
    longer running on this host) is taken over. Released (the file removed) by `release`."""

    NAME = "lock"

    def __init__(self, run_dir: Path):
        self.run_dir = Path(run_dir)
        self.path = self.run_dir / self.NAME
        self.fd: int | None = None
        self.stale: str | None = None  # the owner of the lock file this lock took over

    def _error(self, e: OSError) -> OSError:
        return OSError(f"cannot lock run directory {self.run_dir}: {e.strerror or e}")

    def acquire(self) -> RunLock:
        me = f"{os.getpid()} {socket.gethostname()}"
        for _ in range(10):  # retried only while an owner removes the file under us
            created = False
            try:
                try:
                    fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_EXCL | os.O_CLOEXEC, 0o644)
                    created = True
                except FileExistsError:
                    fd = os.open(self.path, os.O_RDWR | os.O_CLOEXEC)
            except FileNotFoundError:
                continue  # removed between the two opens
            except OSError as e:
                raise self._error(e) from None
            locked = None
            try:
                locked = _flock(fd)
                owner = os.pread(fd, 200, 0).decode("utf-8", "replace").split()
                pid = int(owner[0]) if owner and owner[0].isdigit() else None
                host = owner[1] if len(owner) > 1 else ""
                mine = host in ("", socket.gethostname())
                if locked is False or (locked is None and pid not in (None, os.getpid())
                                       and (not mine or pid_alive(pid))):
                    where = f" on {host}" if host and not mine else ""
                    who = f"pid {pid}{where}" if pid is not None else "another process"
                    raise RunDirectoryBusy(
                        f"run directory {self.run_dir} is in use by another flightrl process "
                        f"({who}, see {self.path}): wait for it to end or stop it first")
                try:
                    same = os.path.samestat(os.fstat(fd), os.stat(self.path))
                except FileNotFoundError:
                    same = False
                if not same:  # its owner released it (removed the file) meanwhile: start over
                    os.close(fd)
                    continue
                if pid is not None and pid != os.getpid():
                    self.stale = f"pid {pid}" + (f" on {host}" if host and not mine else "")
                os.ftruncate(fd, 0)
                os.pwrite(fd, (me + "\n").encode(), 0)
            except BaseException as e:
                if created and locked is not False:  # ours: a file another process locks stays
                    self.path.unlink(missing_ok=True)
                os.close(fd)
                if isinstance(e, OSError):
                    raise self._error(e) from None
                raise
            self.fd = fd
            _HELD_LOCKS.add(fd)
            return self
        raise OSError(f"cannot lock run directory {self.run_dir}: {self.path} keeps changing")

    def release(self) -> None:
        if self.fd is None:
            return
        try:
            if os.path.samestat(os.fstat(self.fd), os.stat(self.path)):
                self.path.unlink()
        except OSError:
            pass
        _HELD_LOCKS.discard(self.fd)
        os.close(self.fd)
        self.fd = None

    def __del__(self) -> None:
        try:
            self.release()
        except Exception:  # noqa: BLE001 - interpreter shutdown
            pass


def say(line: str) -> None:
    """A line on stderr, above the progress bar if one is shown."""
    from tqdm import tqdm

    tqdm.write(line, file=sys.stderr)


def progress_bar(total: int, initial: int, enabled: bool):
    """The tqdm bar of a run, on stderr (disabled: a bar that prints nothing)."""
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, unit="step", unit_scale=True, dynamic_ncols=True,
                disable=not enabled, smoothing=0.05, file=sys.stderr)


# ----------------------------------------------------------------------------------- the loop
@dataclass(frozen=True)
class Cadence:
    """When the loop logs, evaluates and checkpoints; all in env steps (the task's unit)."""

    steps: int
    log_every: int
    eval_every: int
    checkpoint_every: int
    eval_at_last_step: bool = False  # also evaluate in the loop when `steps` is reached
    eval_every_s: float = 0.0  # also evaluate once this many s have passed since the last one


@dataclass
class EvalResult:
    """One evaluation round of a task."""

    metrics: dict  # the evaluation shown on the bar and returned as the run's last_eval
    candidates: list[dict] = field(default_factory=list)  # every policy evaluated this round
    best_score: float = float("-inf")  # the best score so far, this round included


class Hooks:
    """Callbacks into a run; subclass and override what you need."""

    def on_eval(self, step: int, result: EvalResult) -> None:
        """After every evaluation (the final one too)."""

    def should_stop(self) -> bool:
        """Before every iteration: True ends the run there (final checkpoint, as for a signal)."""
        return False


class BarWatch(Hooks):
    """Notes the first evaluation where some evaluated policy crashed in no episode and its mean
    position RMSE is at most `rmse_m` (m): `reached` is (step, wall s) then, and `announce`
    (if given) gets a line saying so. With `stop`, the run ends there.

    A resumed run that was at the bar before its checkpoint is told so with `restore`: it does
    not announce the bar again, and it does not stop for it (the leg that reached it did)."""

    def __init__(self, rmse_m: float, clock: Callable[[], float], stop: bool = True,
                 announce: Callable[[str], None] | None = None) -> None:
        self.rmse_m, self.clock, self.stop, self.announce = rmse_m, clock, stop, announce
        self.reached: tuple[int, float] | None = None
        self.earlier = False  # reached before this process's leg of the run

    def restore(self, step: int, wall_s: float) -> None:
        """The bar was reached at `step`, `wall_s` s into the leg of the run that reached it."""
        self.reached, self.earlier = (int(step), float(wall_s)), True

    def on_eval(self, step: int, result: EvalResult) -> None:
        if self.reached is not None:
            return
        at = [c for c in result.candidates if at_bar(c, self.rmse_m)]
        if at:
            self.reached = (step, self.clock())
            if self.announce is not None:
                rmse = min(c["pos_rmse_m"] for c in at)
                self.announce(f"step {step}: at the bar (no crash, pos RMSE {rmse:.3f} <= "
                              f"{self.rmse_m:g} m), {self.reached[1]:.1f} s into training")

    def should_stop(self) -> bool:
        return self.stop and self.reached is not None and not self.earlier


def at_bar(ev: dict, rmse_m: float) -> bool:
    """Whether an evaluation's summary had no crash and a mean position RMSE <= rmse_m."""
    return ev.get("crash_rate", 1.0) == 0.0 and ev.get("pos_rmse_m", math.inf) <= rmse_m


class Task(Protocol):
    """What a trainer gives the loop."""

    def advance(self, step: int) -> int:
        """One iteration from global step `step`; returns the steps it took."""

    def train_row(self, step: int) -> dict:
        """The values of the "train" metrics row at `step`."""

    def evaluate(self, step: int) -> EvalResult | None:
        """Evaluate (and keep the policy files); write its own "eval" rows to `loop.log`. None:
        the round goes on in the background, and `poll_evals` returns it when it is done."""

    def poll_evals(self, wait: bool) -> list[tuple[int, EvalResult]]:
        """The background rounds finished since the last call, as (step, result); `wait`:
        block for the one in flight."""

    def checkpoint(self, step: int) -> None:
        """Write everything a resume needs."""

    def postfix(self, row: dict, ev: dict) -> dict:
        """The progress bar's postfix from a train row and the last evaluation."""

    def stop(self, clean: bool) -> None:
        """Leave the loop (close collection); `clean` is False when the loop raised."""

    def final_eval(self, stopped: bool) -> bool:
        """Whether to evaluate once more after the final checkpoint."""


class RunLoop:
    """One run's directory, log, signals, progress bar and cadence (see the module doc).

    Use as a context manager: entering it catches SIGINT / SIGTERM; leaving it closes the
    metrics log, releases the lock and restores the signal handlers, whatever happened.
    `after_signal="ignore"` leaves SIGINT / SIGTERM ignored once a signal stopped the
    run (for a process about to exit: a second Ctrl-C then cannot interrupt its shutdown);
    "restore" puts the previous handlers back."""

    def __init__(self, run_dir: Path, cadence: Cadence, *, resume: bool = False,
                 progress: bool = True, hooks: tuple[Hooks, ...] | list[Hooks] = (),
                 after_signal: str = "restore"):
        if after_signal not in ("restore", "ignore"):
            raise ValueError(f"after_signal must be 'restore' or 'ignore', got {after_signal!r}")
        self.run_dir = Path(run_dir)
        self.ckpt_dir = self.run_dir / "checkpoints"
        self.cadence = cadence
        self.resume, self.progress = resume, progress
        self.hooks = list(hooks)
        self.after_signal = after_signal
        self.log: MetricsLog | None = None
        self.signal: int | None = None  # the signal that stopped the run
        self.stopped_by_hook = False
        self.last_eval: dict = {}
        self.last_eval_step = -1  # the step of the latest evaluation
        self.best_score = float("-inf")
        self.start_step = 0
        self.next_log = self.next_eval = self.next_ckpt = 0
        self.t_start = time.perf_counter()
        self._lock: RunLock | None = None
        self._old_handlers: dict = {}

    # ------------------------------------------------------------------------- directory
    def __enter__(self) -> RunLoop:
        self._old_handlers = self._install_signals()
        return self

    def __exit__(self, *exc) -> None:
        try:
            self.close()
        finally:
            self._restore_signals(self._old_handlers)
            self._old_handlers = {}

    def lock(self) -> None:
        """Take the run directory's lock (it must exist); a no-op if this loop holds it."""
        if self._lock is not None:
            return
        self._lock = RunLock(self.run_dir).acquire()
        if self._lock.stale:
            print(f"run directory {self.run_dir}: took over the lock of {self._lock.stale}, "
                  "which is no longer running", file=sys.stderr)

    def open(self, config_toml: str | None, step: int = 0) -> MetricsLog:
        """Create and lock the run directory, write `config_toml` (a fresh run) and open the
        metrics log ("resume" row at `step` for a resumed run). Call after every check: a
        refused run leaves no directory behind."""
        try:
            self.ckpt_dir.mkdir(parents=True, exist_ok=True)
            probe = self.run_dir / ".write-test"
            probe.write_bytes(b"")
            probe.unlink()
        except OSError as e:
            raise PermissionError(f"cannot write to run directory {self.run_dir}: {e.strerror}") from None
        self.lock()
        sweep_temp_files(self.run_dir, self.ckpt_dir)
        if config_toml is not None:
            atomic.write_bytes(self.run_dir / "config.toml", config_toml.encode() + b"\n")
        self.log = MetricsLog(self.run_dir / "metrics.jsonl")
        if self.resume:
            self.log.write("resume", step)
        return self.log

    def close(self) -> None:
        if self.log is not None:
            self.log.close()
            self.log = None
        if self._lock is not None:
            self._lock.release()
            self._lock = None

    # ------------------------------------------------------------------------------ loop
    @property
    def stopped(self) -> bool:
        """Whether a signal or a hook ended the run before its last step."""
        return self.signal is not None or self.stopped_by_hook

    def elapsed(self) -> float:
        """Seconds since the loop started."""
        return time.perf_counter() - self.t_start

    def _should_stop(self) -> bool:
        if self.signal is not None:
            return True
        if any(h.should_stop() for h in self.hooks):
            self.stopped_by_hook = True
        return self.stopped_by_hook

    def evaluate(self, task: Task, step: int) -> EvalResult | None:
        """`task.evaluate(step)`, then every hook's `on_eval` (None: the round is in flight,
        `collect_evals` reports it). A background round that this one waited for is reported
        here, so that a hook can stop the run before another step."""
        result = task.evaluate(step)
        if result is not None:
            self._evaluated(step, result)
        else:
            self.collect_evals(task)
        return result

    def collect_evals(self, task: Task, wait: bool = False) -> None:
        """Report the rounds a task evaluates in the background that have finished."""
        for step, result in task.poll_evals(wait):
            self._evaluated(step, result)

    def _evaluated(self, step: int, result: EvalResult) -> None:
        self.last_eval, self.best_score = result.metrics, result.best_score
        self.last_eval_step = step
        for h in self.hooks:
            h.on_eval(step, result)

    def run(self, task: Task, step: int) -> int:
        """Run `task` from `step` to the cadence's last step (or a stop); then the final
        checkpoint and, if the task wants one, a final evaluation (none for a run stopped
        before its first iteration). Returns the last step."""
        c = self.cadence
        self.start_step = step
        # The next steps due; a task may read them (e.g. to prepare a row only when one is due).
        self.next_ckpt = (step // c.checkpoint_every + 1) * c.checkpoint_every
        self.next_eval = (step // c.eval_every + 1) * c.eval_every
        self.next_log = step + c.log_every
        bar = progress_bar(c.steps, step, self.progress)
        self.t_start = t_eval = time.perf_counter()
        clean = False
        try:
            while step < c.steps and not self._should_stop():
                self.collect_evals(task)
                n = task.advance(step)
                step += n
                bar.update(n)
                if step >= self.next_log:
                    self.next_log += c.log_every
                    row = task.train_row(step)
                    self.log.write("train", step, **row)
                    bar.set_postfix(task.postfix(row, self.last_eval), refresh=False)
                due_by_time = c.eval_every_s > 0 and time.perf_counter() - t_eval >= c.eval_every_s
                if step >= self.next_eval or due_by_time or (c.eval_at_last_step and step >= c.steps):
                    if step >= self.next_eval:
                        self.next_eval += c.eval_every
                    self.evaluate(task, step)
                    t_eval = time.perf_counter()
                    bar.set_postfix(task.postfix({}, self.last_eval), refresh=False)
                if step >= self.next_ckpt:
                    self.next_ckpt += c.checkpoint_every
                    task.checkpoint(step)
                    self.log.write("checkpoint", step)
            self.collect_evals(task, wait=True)
            clean = True
        finally:
            bar.close()
            task.stop(clean)
        task.checkpoint(step)
        self.log.write("checkpoint", step, final=True)
        # A final evaluation of the actors the loop has just evaluated would only repeat it.
        if ((step > self.start_step or not self.stopped) and step != self.last_eval_step
                and task.final_eval(self.stopped)):
            self.evaluate(task, step)
        return step

    def summary(self, step: int) -> dict:
        """The run's summary: step, wall_s, interrupted (by a signal), signal, stopped_early (by
        a hook), last_eval and best_score."""
        return {"step": step, "wall_s": self.elapsed(), "interrupted": self.signal is not None,
                "signal": self.signal, "stopped_early": self.stopped_by_hook,
                "last_eval": self.last_eval, "best_score": self.best_score}

    # --------------------------------------------------------------------------- signals
    def _handler(self, signum, frame) -> None:
        if self.signal is None:
            self.signal = signum

    def _install_signals(self) -> dict:
        old = {}
        for s in (signal.SIGINT, signal.SIGTERM):
            try:
                old[s] = signal.signal(s, self._handler)
            except ValueError:  # not the main thread (e.g. a sweep's trial)
                pass
        return old

    def _restore_signals(self, old: dict) -> None:
        for s, h in old.items():
            if self.signal is not None and self.after_signal == "ignore":
                signal.signal(s, signal.SIG_IGN)
            else:
                signal.signal(s, h)
