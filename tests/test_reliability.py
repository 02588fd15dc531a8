"""Reliability: faults survived, bad input refused cleanly, nothing lost.

Extends (does not repeat) the robustness tests elsewhere: test_env / test_heli (one quick soak
each, bad actions), test_train (one SIGKILL, SIGINT to the trainer's pid, corrupt checkpoint,
crafted pickle, six bad configs), test_csv_trajectory (malformed CSVs, fuzzing), test_flightlog
(corrupt logs), test_rerun (dead viewer), test_flight_replay (non-.rrd to replay).

The slow tests (`pytest -m slow tests/test_reliability.py`) are the long versions: 200,000
adversarial env steps, five SIGKILLs of a training run, a 10-million-row CSV. With
FLIGHTRL_RELIABILITY_OUT=<file.jsonl> set, the tests that measure something (steps, blow-ups,
kills, lost steps, threads, times) append it to that file.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
import random
import re
import shlex
import shutil
import signal
import socket
import subprocess
import sys
import time
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

import flightrl  # noqa: F401  (registers the env ids)
from flightrl.agents.networks import make_actor
from flightrl.agents.policy_file import POLICY_FORMAT, load_policy
from flightrl.agents.replay import ReplayBuffer
from flightrl.envs import ENV_IDS, FlightEnv
from flightrl.manoeuvres import MANOEUVRES, load_csv, make
from flightrl.sim.aircraft import AIRCRAFT
from flightrl.sim.wind import make_wind
from flightrl.training.config import load_toml, to_toml
from flightrl.training.offpolicy import DEFAULT_CONFIG, MetricsLog, load_checkpoint, resolve_config

ROOT = Path(__file__).resolve().parents[1]
REASONS = {"ground contact", "extreme body rate", "extreme speed", "nan",
           "position error beyond bound"}
MODES = ("random", "bang-bang", "max", "min", "flip-sign")
VIOLENT = ("power-loop", "flip:n=3", "matty-flip")


def record(case: str, **counts) -> None:
    """Append measured counts to $FLIGHTRL_RELIABILITY_OUT (JSON lines), if set."""
    out = os.environ.get("FLIGHTRL_RELIABILITY_OUT")
    if out:
        with open(out, "a") as f:
            f.write(json.dumps({"case": case, **counts}) + "\n")


def last_error_line(err: str) -> str:
    """A failure mid-run (after the normal start-up lines): the last line is the one error."""
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert "Traceback" not in err, err
    assert [ln for ln in lines if ln.startswith("flightrl: error: ")] == lines[-1:], err
    return lines[-1]


# ======================================================================================
# 1. Simulator blow-ups
# ======================================================================================
def _action(mode: str, n: int, k: int, rng: np.random.Generator, signs: np.ndarray) -> np.ndarray:
    if mode == "random":
        return rng.uniform(-1.5, 1.5, n)  # beyond the box: clipped
    if mode == "bang-bang":
        return rng.choice([-1.0, 1.0], n)
    if mode == "max":
        return np.ones(n)
    if mode == "min":
        return -np.ones(n)
    return signs * (-1.0) ** k  # flip-sign: every control flips sign every step


def soak(env_id: str, manoeuvre: str | None, steps: int, seed: int, modes=MODES,
         segment: int = 250) -> dict:
    """Drive one env with adversarial actions; assert the invariants at every step."""
    kwargs = {"manoeuvre": manoeuvre} if manoeuvre else {}
    env = gym.make(env_id, **kwargs).unwrapped
    n = env.action_space.shape[0]
    rng = np.random.default_rng(seed)
    signs = np.where(np.arange(n) % 2 == 0, 1.0, -1.0)
    stats = {"steps": 0, "episodes": 0, "blowups": 0, "nan_states": 0, "reasons": {}}
    env.reset(seed=seed)
    for k in range(steps):
        mode = modes[(k // segment) % len(modes)]
        obs, r, term, trunc, info = env.step(_action(mode, n, k, rng, signs))
        stats["steps"] += 1
        assert np.all(np.isfinite(obs)) and math.isfinite(r), (env_id, manoeuvre, mode, k)
        assert env.observation_space.contains(obs), (env_id, manoeuvre, mode, k)
        assert not (term and trunc)
        st_ = env.state
        finite_state = all(np.all(np.isfinite(v)) for v in (st_.pos, st_.vel, st_.quat, st_.rates))
        if not finite_state:  # JSBSim produced NaN/inf: must end the episode as "nan"
            stats["nan_states"] += 1
            assert term and info["termination"] == "nan", (env_id, mode, k, info)
        if term:
            assert info["termination"] in REASONS, info["termination"]
            stats["blowups"] += 1
            stats["reasons"][info["termination"]] = stats["reasons"].get(info["termination"], 0) + 1
        else:
            assert info["termination"] == ""
        if term or trunc:
            stats["episodes"] += 1
            obs, _ = env.reset()
            s = env.state
            assert np.all(np.isfinite(obs)) and env.observation_space.contains(obs)
            assert s.fault == "" and env.step_index == 0
            assert all(np.all(np.isfinite(v)) for v in (s.pos, s.vel, s.quat, s.rates))
            assert s.agl > 0.5  # healthy: in the air at the start point, not where it crashed
    env.close()
    return stats


def _merge(total: dict, part: dict) -> None:
    for key in ("steps", "episodes", "blowups", "nan_states"):
        total[key] = total.get(key, 0) + part[key]
    for reason, count in part["reasons"].items():
        total.setdefault("reasons", {})[reason] = total.get("reasons", {}).get(reason, 0) + count


@pytest.mark.parametrize("env_id", sorted(ENV_IDS))
def test_quick_soak_every_registered_env_id(env_id):
    """test_env / test_heli soak one id each; this drives every id, violent manoeuvres too."""
    total: dict = {}
    for i, man in enumerate((None, "flip:n=3")):
        _merge(total, soak(env_id, man, 750, seed=i, segment=150))
    assert total["blowups"] >= 5  # the adversary does crash it: the invariants were exercised
    record("soak-quick", env_id=env_id, **total)


@pytest.mark.parametrize("env_id", sorted(ENV_IDS))
def test_a_nan_blow_up_terminates_and_the_next_reset_is_as_good_as_new(env_id):
    """The soaks never reach a NaN state (the rate/speed/position bounds end episodes first),
    so force one: a NaN command slipped past validation poisons JSBSim. The step must end as
    terminated "nan" with an all-zero observation, and reset() must give exactly the states a
    fresh env gives (nothing of the NaN history survives)."""
    env = gym.make(env_id).unwrapped
    env.reset(seed=0)
    env._check_action = lambda a: [math.nan] * env.n_act
    obs, r, term, trunc, info = env.step(np.zeros(env.n_act))
    assert term and not trunc and info["termination"] == "nan"
    assert not np.any(obs) and math.isfinite(r)
    del env._check_action
    fresh = gym.make(env_id).unwrapped
    acts = np.random.default_rng(3).uniform(-0.3, 0.3, (20, env.n_act))
    for e in (env, fresh):
        e.reset(seed=1)
        e.trace = [e.step(a)[0].tobytes() for a in acts]
    assert env.trace == fresh.trace and env.state.fault == ""


@pytest.mark.slow
def test_soak_200k_adversarial_steps_over_every_env_and_violent_manoeuvre():
    ids = sorted(ENV_IDS)
    mans = (None, *VIOLENT)
    per = 200_000 // (len(ids) * len(mans))
    total: dict = {}
    t0 = time.perf_counter()
    for i, env_id in enumerate(ids):
        for j, man in enumerate(mans):
            _merge(total, soak(env_id, man, per, seed=100 * i + j))
    assert total["steps"] >= 200_000 - len(ids) * len(mans)
    assert total["blowups"] > 100
    record("soak-200k", env_ids=ids, manoeuvres=[m or "default" for m in mans],
           wall_s=round(time.perf_counter() - t0, 1), **total)


# ======================================================================================
# 2. Killed training
# ======================================================================================
TRAIN_TOML = """
[train]
steps = {steps}
envs = {envs}
eval_every = {eval_every}
eval_episodes = 1
checkpoint_every = {ckpt}
log_every = {log_every}
save_buffer = true
logdir = "{logdir}"

[env]
manoeuvre = "hover:duration=1"

[agent]
hidden = [32, 32]
learning_starts = 100
batch_size = 32
"""


def write_config(tmp_path: Path, steps: int, envs: int = 2, ckpt: int = 500, log_every: int = 100,
                 eval_every: int = 10_000_000, name: str = "train.toml") -> Path:
    path = tmp_path / name
    path.write_text(TRAIN_TOML.format(steps=steps, envs=envs, ckpt=ckpt, log_every=log_every,
                                      eval_every=eval_every, logdir=tmp_path / "logs"))
    return path


def rows(run: Path) -> list[dict]:
    return [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]


def set_steps(run: Path, steps: int) -> None:
    cfg = run / "config.toml"
    cfg.write_text(re.sub(r"(?m)^steps = \d+$", f"steps = {steps}", cfg.read_text(), count=1))


TMP_NAME = re.compile(r".*\.tmp(\d+)$")


def check_run_dir(run: Path, killed: set[int] = frozenset()) -> tuple[dict, list[Path]]:
    """Every file of a run directory is whole and loads with flightrl's own readers.

    Temp files (`*.tmp<pid>`) and the run's `lock` are allowed only from a process in `killed`
    (cut off mid-write; they are never read and the next start sweeps them or takes the lock
    over). Returns (last checkpoint, temp files)."""
    ckpt = load_checkpoint(run / "checkpoints" / "last.pt")
    cfg = resolve_config(str(run / "config.toml"))
    obs_dim, act_dim = ckpt["obs_layout"][-1][2], ckpt["agent"]["act_dim"]
    assert (run / "checkpoints" / ckpt["buffer_file"]).is_file()
    temps = []
    for p in sorted(run.rglob("*")):
        if p.is_dir():
            continue
        m = TMP_NAME.match(p.name)
        if m:
            assert int(m.group(1)) in killed, f"temp file of a live or clean process left: {p}"
            temps.append(p)
        elif p.name in ("last.pt", "config.toml"):
            pass  # loaded above
        elif p.name == "lock" and p.parent == run:  # the run's lock: left only by a killed run
            assert killed, f"lock file of a run that ended cleanly: {p}"
        elif p.parent.name == "checkpoints" and re.fullmatch(r"buffer-\d+\.npz", p.name):
            ReplayBuffer(obs_dim, act_dim, ckpt["buffer_capacity"], n_envs=cfg.train.envs).load(p)
        elif re.fullmatch(r"policy(_last)?\.pt", p.name):
            load_policy(p)
        elif p.name == "metrics.jsonl":
            data = p.read_text()
            assert data.endswith("\n"), "torn last line in metrics.jsonl"
            for line in data.splitlines():
                json.loads(line)
        else:
            raise AssertionError(f"unexpected file in the run directory: {p}")
    return ckpt, temps


def _spawn(args: list[str], cwd: Path) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.Popen([sys.executable, "-m", "flightrl.cli", "train", *args, "--no-progress"],
                            cwd=cwd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            text=True, start_new_session=True)


def _wait(pred, proc: subprocess.Popen, timeout: float = 180, poll: float = 0.05) -> None:
    deadline = time.monotonic() + timeout
    while not pred():
        if proc.poll() is not None:
            raise AssertionError(f"trainer exited early ({proc.returncode}): {proc.stderr.read()}")
        if time.monotonic() > deadline:
            raise AssertionError("timed out waiting for the trainer")
        time.sleep(poll)


def n_rows(run: Path) -> int:
    try:
        return len(rows(run))
    except FileNotFoundError:
        return 0


def _logged_since(run: Path, offset: int, min_rows: int = 1):
    """Predicate: `min_rows` train rows past the first `offset` rows (the new process's)."""
    def pred() -> bool:
        try:
            rs = rows(run)[offset:]
        except (FileNotFoundError, json.JSONDecodeError):
            return False
        return sum(r["kind"] == "train" for r in rs) >= min_rows
    return pred


def _group_gone(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return True
    return False


def test_ctrl_c_to_the_group_and_sigterm_save_a_final_checkpoint(tmp_path):
    """Ctrl-C in a terminal signals the whole process group, workers included (test_train only
    signals the trainer's pid). Before the fix the workers died of KeyboardInterrupt and training
    ended with a traceback, exit 1 and no final checkpoint. Periodic checkpoints are off here,
    so the checkpoint found afterwards can only be the final one."""
    cfg = write_config(tmp_path, steps=1_000_000, ckpt=1_000_000)
    run = tmp_path / "logs" / "sig"
    first_step = None
    for n, (sig, code) in enumerate(((signal.SIGINT, 130), (signal.SIGTERM, 0))):
        offset = n_rows(run)
        proc = _spawn(["--resume", str(run)] if n else ["--config", str(cfg), "--run", "sig"], tmp_path)
        _wait(_logged_since(run, offset, 2), proc)
        os.killpg(proc.pid, sig)
        _, err = proc.communicate(timeout=180)
        assert proc.returncode == code, err
        assert "Traceback" not in err and "stopped at step" in err, err
        assert _group_gone(proc.pid), "env worker processes outlived the trainer"
        ckpt, temps = check_run_dir(run)
        assert not temps
        rs = rows(run)
        final = [r for r in rs if r["kind"] == "checkpoint"][-1]
        assert final.get("final") and final["step"] == ckpt["step"]
        assert ckpt["step"] >= max(r["step"] for r in rs if r["kind"] == "train")
        if n:
            resume = [r for r in rs if r["kind"] == "resume"]
            assert len(resume) == 1 and resume[0]["step"] == first_step < ckpt["step"]
        first_step = ckpt["step"]
    record("signals", signals=["SIGINT to the process group", "SIGTERM to the process group"],
           survived=2)


@pytest.mark.slow
def test_five_random_sigkills_including_mid_checkpoint_write(tmp_path):
    rng = random.Random(7)
    ckpt_every, target = 400, 12_000
    cfg = write_config(tmp_path, steps=target, ckpt=ckpt_every, log_every=100)
    run = tmp_path / "logs" / "kill"
    ckpt_dir = run / "checkpoints"
    # What each of the five kills aims at; "write" kills the moment a temp file appears.
    plan = ["train", "write", "startup", "train", "write"]
    killed: set[int] = set()
    kills, mid_write, lost, resumed_at = 0, 0, [], []
    prev_step = None
    for aim in plan:
        offset = n_rows(run)
        proc = _spawn(["--resume", str(run)] if kills else ["--config", str(cfg), "--run", "kill"],
                      tmp_path)
        if aim == "startup":
            time.sleep(rng.uniform(0.5, 3.0))  # imports, env workers, restore
        else:
            _wait(_logged_since(run, offset, 1), proc)
            if not kills:  # before the first checkpoint there is nothing to resume (see below)
                _wait((ckpt_dir / "last.pt").exists, proc)
            if aim == "train":
                time.sleep(rng.uniform(0.0, 3.0))
            else:  # poll hard for a checkpoint being written
                deadline = time.monotonic() + 60
                while time.monotonic() < deadline and proc.poll() is None:
                    with os.scandir(ckpt_dir) as it:
                        if any(".tmp" in e.name for e in it):
                            break
                    time.sleep(0.0005)
        assert proc.poll() is None, proc.stderr.read()
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)  # its env workers (they exit on EOF anyway)
        proc.stderr.close()
        kills += 1
        killed.add(proc.pid)
        ckpt, temps = check_run_dir(run, killed)
        mid_write += any(int(TMP_NAME.match(t.name).group(1)) == proc.pid for t in temps)
        # Steps the killed process logged past the last complete checkpoint: the loss.
        seg = [r["step"] for r in rows(run)[offset:] if r["kind"] == "train"]
        lost.append(max(seg, default=ckpt["step"]) - ckpt["step"])
        assert lost[-1] <= ckpt_every, (aim, lost)
        if prev_step is not None:
            assert ckpt["step"] >= prev_step  # progress is never lost across resumes
        prev_step = ckpt["step"]
    # The run finishes from the last complete checkpoint.
    proc = _spawn(["--resume", str(run)], tmp_path)
    _, err = proc.communicate(timeout=600)
    assert proc.returncode == 0, err
    assert f"at step {prev_step}" in err  # "restored agent, replay buffer (...) ... at step N"
    ckpt, temps = check_run_dir(run)
    assert not temps, "the resume swept the temp files of the killed processes"
    assert ckpt["step"] == target
    resumed_at = [r["step"] for r in rows(run) if r["kind"] == "resume"]
    # One per resumed process (the one killed during start-up may not have got that far).
    assert len(resumed_at) >= kills - 1 and resumed_at[-1] == prev_step
    assert mid_write >= 1, "no kill landed mid-checkpoint-write (timing): rerun"
    record("sigkill", kills=kills, survived=kills, aims=plan, mid_checkpoint_write=mid_write,
           lost_steps=lost, checkpoint_every=ckpt_every, resumed_at=resumed_at)


# ======================================================================================
# 3. Full or read-only output directory
# ======================================================================================
@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory, cli) -> Path:
    """A finished 200-step run (checkpoint, buffer, policies) made in this process."""
    base = tmp_path_factory.mktemp("tiny")
    cfg = write_config(base, steps=200, envs=1, ckpt=100, log_every=100)
    rc, _, err = cli(["train", "--config", str(cfg), "--run", "tiny", "--no-progress"])
    assert rc == 0, err
    return base / "logs" / "tiny"


def copy_run(run: Path, dest: Path) -> Path:
    shutil.copytree(run, dest)
    return dest


def sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_output_under_a_regular_file_is_refused_naming_the_path(tmp_path, cli, one_error_line):
    blocker = tmp_path / "not-a-dir"
    blocker.write_text("a file where the log directory should go\n")
    cfg = tmp_path / "c.toml"
    cfg.write_text(f'[train]\nlogdir = "{blocker}/logs"\n')
    rc, _, err = cli(["train", "--config", str(cfg), "--run", "r", "--no-progress"])
    line = one_error_line(err)
    assert rc == 2 and str(blocker) in line and "Not a directory" in line, line


def test_checkpoint_to_a_full_device_keeps_the_last_checkpoint(tiny_run, tmp_path, cli):
    """/dev/full in place of the checkpoint's temp file: ENOSPC on write, without root tools.
    Before the fix: a traceback (the OSError escaped the CLI) and a half-written temp file."""
    run = copy_run(tiny_run, tmp_path / "run")
    before = {p.name: sha(p) for p in (run / "checkpoints").iterdir()}
    set_steps(run, 300)
    tmp = run / "checkpoints" / f".last.pt.tmp{os.getpid()}"
    tmp.symlink_to("/dev/full")
    rc, _, err = cli(["train", "--resume", str(run), "--no-progress"])
    line = last_error_line(err)
    assert rc == 2 and f"cannot write {run / 'checkpoints' / 'last.pt'}" in line, line
    assert "No space left on device" in line
    assert not tmp.exists() and not tmp.is_symlink()
    assert sha(run / "checkpoints" / "last.pt") == before["last.pt"]
    ckpt, temps = check_run_dir(run)
    assert ckpt["step"] == 200 and not temps


def test_policy_and_metrics_writes_to_a_full_device_name_the_file(tmp_path):
    from flightrl.agents.ddpg import DDPG, DDPGConfig

    agent = DDPG(43, 4, DDPGConfig(hidden=(8,)))
    good = tmp_path / "policy.pt"
    agent.save_policy(good)
    (tmp_path / f".policy.pt.tmp{os.getpid()}").symlink_to("/dev/full")
    with pytest.raises(OSError, match=rf"cannot write {good}: No space left on device"):
        agent.save_policy(good)
    load_policy(good)  # the old one is intact
    assert sorted(p.name for p in tmp_path.iterdir()) == ["policy.pt"]
    full = tmp_path / "metrics.jsonl"
    full.symlink_to("/dev/full")
    log = MetricsLog(full)
    with pytest.raises(OSError, match=rf"cannot write {full}: No space left on device"):
        log.write("train", 1, loss=0.5)
    # A torn last line (a write cut short) is dropped when the log is reopened.
    torn = tmp_path / "torn.jsonl"
    torn.write_text('{"kind": "train", "step": 1}\n{"kind": "train", "st')
    MetricsLog(torn).write("resume", 1)
    assert [json.loads(x)["kind"] for x in torn.read_text().splitlines()] == ["train", "resume"]


def _unshare_available() -> bool:
    if not shutil.which("unshare") or not shutil.which("mount"):
        return False
    try:
        return subprocess.run(["unshare", "-m", "true"], capture_output=True, timeout=10).returncode == 0
    except (OSError, subprocess.TimeoutExpired):
        return False


FS_DRIVER = r'''
import contextlib, io, json, os, shutil, subprocess, sys
from pathlib import Path
from flightrl.cli import main
src, mnt, out = Path(sys.argv[1]), Path(sys.argv[2]), Path(sys.argv[3])
mnt.mkdir(parents=True, exist_ok=True)
subprocess.run(["mount", "-t", "tmpfs", "-o", "size=4m", "tmpfs", str(mnt)], check=True)
res = {}

def attempt(name, argv):
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        rc = main(argv)
    res[name] = {"rc": rc, "err": err.getvalue()}

def fill(leave):
    with open(mnt / "filler", "wb", buffering=0) as f:
        while True:
            try:
                f.write(b"\0" * 4096)
            except OSError:
                break
    os.truncate(mnt / "filler", max(0, os.path.getsize(mnt / "filler") - leave))

for name, leave in (("full", 0), ("nearly-full", 48 * 1024)):
    run = mnt / name
    shutil.copytree(src, run)
    fill(leave)
    attempt(name, ["train", "--resume", str(run), "--no-progress"])
    os.remove(mnt / "filler")
    shutil.copytree(run, out / name)
run = mnt / "read-only"
shutil.copytree(src, run)
subprocess.run(["mount", "-o", "remount,ro", str(mnt)], check=True)
attempt("read-only", ["train", "--resume", str(run), "--no-progress"])
cfg = out / "fresh.toml"
cfg.write_text(f'[train]\nlogdir = "{mnt}/logs"\n')
attempt("read-only-fresh", ["train", "--config", str(cfg), "--run", "fresh", "--no-progress"])
shutil.copytree(run, out / "read-only")
res["fresh-dir-exists"] = (mnt / "logs").exists()
(out / "results.json").write_text(json.dumps(res))
'''


@pytest.mark.skipif(not _unshare_available(), reason="needs `unshare -m` and mount (a private tmpfs)")
def test_real_full_and_read_only_filesystems(tiny_run, tmp_path):
    """A real 4 MB tmpfs in a private mount namespace (gone when the test's process exits):
    completely full, nearly full (room for the log, not for the checkpoint) and read-only."""
    src = copy_run(tiny_run, tmp_path / "src")
    set_steps(src, 300)
    before = sha(src / "checkpoints" / "last.pt")
    driver = tmp_path / "driver.py"
    driver.write_text(FS_DRIVER)
    out = tmp_path / "out"
    out.mkdir()
    proc = subprocess.run(["unshare", "-m", sys.executable, str(driver), str(src),
                           str(tmp_path / "mnt"), str(out)], capture_output=True, text=True,
                          timeout=300, env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert proc.returncode == 0, proc.stderr
    res = json.loads((out / "results.json").read_text())
    mnt = tmp_path / "mnt"
    for name, words in (("full", "No space left on device"),
                        ("nearly-full", "No space left on device"),
                        ("read-only", "Read-only file system")):
        line = last_error_line(res[name]["err"])
        assert res[name]["rc"] == 2, res[name]
        assert words in line and str(mnt / name) in line, line
        MetricsLog(out / name / "metrics.jsonl").close()  # what the next start does: a torn line goes
        ckpt, temps = check_run_dir(out / name)
        assert not temps and ckpt["step"] == 200
        assert sha(out / name / "checkpoints" / "last.pt") == before
    line = last_error_line(res["read-only-fresh"]["err"])
    assert "Read-only file system" in line and str(mnt / "logs") in line, line
    record("filesystems", cases=["full", "nearly-full", "read-only", "read-only-fresh",
                                 "under-a-file", "/dev/full"], errors=[
        last_error_line(res[k]["err"]) for k in ("full", "nearly-full", "read-only")])


# ======================================================================================
# 5. Rerun server gone
# ======================================================================================
def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_train_with_dead_rerun_viewer_keeps_going_and_warns_once(tmp_path, cli):
    from flightrl.viz.rerun import read_rrd_summary

    url = f"rerun+http://127.0.0.1:{_free_port()}/proxy"
    cfg = write_config(tmp_path, steps=300, envs=1, ckpt=100, eval_every=100)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")  # count every warning, not Python's once-per-place
        rc, _, err = cli(["train", "--config", str(cfg), "--run", "dead", "--rerun", "connect",
                          "--rerun-url", url, "--no-progress"])
    assert rc == 0, err
    run = tmp_path / "logs" / "dead"
    assert load_checkpoint(run / "checkpoints" / "last.pt")["step"] == 300
    evals = [r for r in rows(run) if r["kind"] == "eval"]
    assert len({r["step"] for r in evals}) >= 3  # every eval episode was tried on the viewer
    ours = [str(w.message) for w in caught if issubclass(w.category, RuntimeWarning)
            and "Rerun" in str(w.message)]
    assert len(ours) == 1 and "not reachable" in ours[0] and url in ours[0], ours
    # Recording to a file still works in the same process.
    env = FlightEnv(manoeuvre="hover:duration=0.4", render_mode="rerun",
                    render_kwargs={"mode": "save", "directory": str(tmp_path / "rrd")})
    env.reset(seed=0)
    while not env.step(np.zeros(4))[3]:  # to the end of the 0.4 s episode
        pass
    env.close()
    (rrd,) = (tmp_path / "rrd").glob("*.rrd")
    assert read_rrd_summary(rrd)["/world/vehicle"] >= 20
    record("rerun-dead", evals=len(evals), warnings=len(ours), rrd_after=1)


def _threads() -> int:
    return len(os.listdir("/proc/self/task"))


def test_recorded_episodes_free_their_rerun_streams(tmp_path):
    """Every recorded episode used to leave two Rerun threads (and ~1.5 MB) behind for the life
    of the process: Python-made RecordingStreams are never freed (rerun-io/rerun#2116), and the
    blueprint's helper stream was never even orphaned. bench/rss_soak.py: 6 -> 674 threads in
    20k steps before the fix, flat after."""
    from flightrl.viz.rerun import read_rrd_info

    env = FlightEnv(manoeuvre="hover:duration=0.1", render_mode="rerun",
                    render_kwargs={"mode": "save", "directory": str(tmp_path)})
    for ep in range(3):  # warm-up: Rerun's own long-lived threads
        env.reset(seed=ep)
        while not env.step(np.zeros(4))[3]:
            pass
    env.recording.sink.flush()
    before = _threads()
    for ep in range(30):
        env.reset(seed=ep)
        while not env.step(np.zeros(4))[3]:
            pass
    env.close()
    assert _threads() <= before + 2, (before, _threads())
    rrds = sorted(tmp_path.glob("*.rrd"))
    assert len(rrds) == 33
    assert all(read_rrd_info(p)["has_blueprint"] for p in (rrds[0], rrds[-1]))
    record("rerun-streams", episodes=33, threads_before=before, threads_after=_threads())


# ======================================================================================
# Bad input: actions
# ======================================================================================
BAD_ACTIONS = [
    ("complex", np.array([1j, 0, 0, 0]), "real array"),
    ("complex-real-part", np.array([0.5 + 0j, 0, 0, 0]), "real array"),
    ("datetime64", np.array(["2020-01-01"] * 4, dtype="datetime64[D]"), "real array"),
    ("timedelta64", np.zeros(4, "timedelta64[s]"), "real array"),
    ("object", np.array([0.1, 0.2, 0.3, 0.4], dtype=object), "real array"),
    ("numeric-strings", ["0.1", "0", "0", "0"], "real array"),
    ("bytes", b"abcd", "real array"),
    ("dict", {"a": 1}, "real array"),
    ("set", {1, 2, 3, 4}, "real array"),
    ("ragged", [0, [0], 0, 0], "real array"),
    ("int-too-big-for-float", [10**400, 0, 0, 0], "real array"),
    ("tensor-needing-grad", torch.zeros(4, requires_grad=True), "real array"),
    ("scalar", 0.5, "shape"),
    ("0-d", np.array(0.5), "shape"),
    ("empty-list", [], "shape"),
    ("five", np.zeros(5), "shape"),
    ("column", np.zeros((4, 1)), "shape"),
    ("float32-nan", np.array([0, 0, 0, np.nan], np.float32), "finite"),
    ("-inf", [0, 0, -np.inf, 0], "finite"),
    ("inf-minus-inf", [np.inf, -np.inf, 0, 0], "finite"),
]
GOOD_ACTIONS = [  # documented coercion (list, tuple, bool/int/float dtypes) and clipping
    ("list", [5.0, -5.0, 0, 0], [1, -1, 0, 0]),
    ("tuple", (0.25, 0, 0, 0), [0.25, 0, 0, 0]),
    ("bool", np.array([True, False, True, False]), [1, 0, 1, 0]),
    ("uint64", np.array([2**63, 0, 0, 0], np.uint64), [1, 0, 0, 0]),
    ("float16", np.full(4, 0.5, np.float16), [0.5] * 4),
    ("torch", torch.full((4,), -0.5), [-0.5] * 4),
    ("huge-finite", [1e308, 1e308, -1e308, 0], [1, 1, -1, 0]),  # was "must be finite"
]


@pytest.fixture(scope="module")
def quad_env():
    env = FlightEnv(manoeuvre="hover:duration=100")
    env.reset(seed=0)
    return env


@pytest.mark.parametrize("name,action,words", BAD_ACTIONS, ids=[b[0] for b in BAD_ACTIONS])
def test_bad_actions_raise_value_error_saying_why(quad_env, name, action, words):
    with pytest.raises(ValueError, match=rf"action must .*{words}|{words}.*action") as e:
        quad_env.step(action)
    assert "\n" not in str(e.value)


@pytest.mark.parametrize("name,action,expected", GOOD_ACTIONS, ids=[g[0] for g in GOOD_ACTIONS])
def test_coerced_actions(quad_env, name, action, expected):
    quad_env.step(action)
    np.testing.assert_allclose(quad_env.prev_action, expected)


# ======================================================================================
# Bad input: CSV (beyond test_csv_trajectory's MALFORMED table)
# ======================================================================================
BOM = b"\xef\xbb\xbf"
MORE_MALFORMED_CSV = [
    ("utf16", b"\xff\xfe" + "t,x,y,z\n0,0,0,0\n1,0,0,0\n".encode("utf-16-le"), 1, "not UTF-8"),
    ("bom-only", BOM, 1, "empty file"),
    ("bom-crlf-duplicate", BOM + b"t,x,y,z,y\r\n0,0,0,0,0\r\n1,0,0,0,0\r\n", 1,
     "duplicate column name 'y'"),
    ("duplicate-after-case-fold", b"t,x,y,Z,z\n0,0,0,0,0\n", 1, "duplicate column name 'z'"),
    ("duplicate-after-strip", b"t,x, y,y \n0,0,0,0\n", 1, "duplicate column name 'y'"),
    ("unterminated-quote", b't,x,y,z\n0,0,0,0\n"1,0,0,0\n2,0,0,0\n', 4, "expected 4 fields"),
    ("field-over-limit", b"t,x,y,z\n0,0,0,0\n1,0,0," + b"1" * 200_000 + b"\n", 3,
     "field larger than field limit"),
    ("tab-separated", b"t\tx\ty\tz\n0\t0\t0\t0\n", 1, "missing required column(s) t, x, y, z"),
    ("semicolons", b"t;x;y;z\n0;0;0;0\n", 1, "missing required column(s) t, x, y, z"),
    ("cr-only-newlines", b"t,x,y,z\r0,0,0,0\r1,0,0,0\r", 1, "malformed CSV"),
    ("header-repeated", b"t,x,y,z\n0,0,0,0\nt,x,y,z\n1,0,0,0\n", 3, "'t' is not a number"),
    ("comment-line", b"# my path\nt,x,y,z\n0,0,0,0\n", 1, "missing required column(s)"),
    ("hex-number", b"t,x,y,z\n0,0,0,0\n1,0x1,0,0\n", 3, "'0x1' is not a number"),
    ("overflow", b"t,x,y,z\n0,0,0,0\n1,1e309,0,0\n", 3, "'1e309' is not finite"),
    ("zero-width-space", "t,x,y,z\n0,0,0,0\n1,\u200b1,0,0\n".encode(), 3, "is not a number"),
    ("trailing-comma", b"t,x,y,z,\n0,0,0,0,\n", 1, "column 5 of the header has an empty name"),
    ("binary", bytes(range(256)) * 4, 1, "missing required column(s)"),
    ("gzip", b"\x1f\x8b\x08\x00" + b"\x00" * 50, 1, "not UTF-8"),
]


@pytest.mark.parametrize("name,content,line,words", MORE_MALFORMED_CSV,
                         ids=[m[0] for m in MORE_MALFORMED_CSV])
def test_more_malformed_csv_files(tmp_path, name, content, line, words):
    path = tmp_path / f"{name}.csv"
    path.write_bytes(content)
    with pytest.raises(ValueError) as e:
        load_csv(path)
    assert str(e.value).startswith(f"{path}:{line}: ") and words in str(e.value), str(e.value)
    assert "\n" not in str(e.value)


def test_csv_bom_crlf_and_quotes_are_accepted(tmp_path):
    path = tmp_path / "ok.csv"
    path.write_bytes(BOM + b't,x,y,z\r\n"0","0","0","0"\r\n1,1,0,0\n2,2,0,0\r\n')
    ref = load_csv(path)
    assert ref.duration == 2.0 and ref.columns == ["t", "x", "y", "z"]


def test_csv_that_would_be_too_long_an_episode_is_refused(tmp_path):
    path = tmp_path / "long.csv"
    path.write_text("t,x,y,z\n0,0,0,0\n1e300,0,0,0\n")  # loads: a 1e300 s reference
    with pytest.raises(ValueError, match="more than 1,000,000 agent steps"):
        FlightEnv(manoeuvre=str(path))


CSV_10M = r'''
import json, sys, time
from flightrl.manoeuvres import load_csv

def peak_kb():  # VmHWM restarts at exec (ru_maxrss would carry pytest's peak over the fork)
    return int(next(ln for ln in open("/proc/self/status") if ln.startswith("VmHWM")).split()[1])

base = peak_kb()
t0 = time.perf_counter()
try:
    load_csv(sys.argv[1]); msg = "loaded"
except ValueError as e:
    msg = str(e)
print(json.dumps([msg, time.perf_counter() - t0, base, peak_kb()]))
'''


@pytest.mark.slow
def test_ten_million_row_csv_gives_a_size_error_without_hang_or_memory_blow_up(tmp_path):
    path = tmp_path / "big.csv"
    t0 = time.perf_counter()
    with open(path, "w") as f:  # written lazily, 100k rows at a time
        f.write("t,x,y,z\n")
        for start in range(0, 10_000_000, 100_000):
            f.write("".join(f"{i / 1000:.3f},0,0,1\n" for i in range(start, start + 100_000)))
    gen_s = time.perf_counter() - t0
    size_mb = path.stat().st_size / 1e6
    proc = subprocess.run([sys.executable, "-c", CSV_10M, str(path)], capture_output=True,
                          text=True, timeout=300, env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert proc.returncode == 0, proc.stderr
    msg, secs, base_kb, peak_kb = json.loads(proc.stdout.splitlines()[-1])
    assert msg.startswith(f"{path}:2000002: more than 2000000 data rows"), msg
    grew_mb = (peak_kb - base_kb) / 1024
    assert secs < 120 and grew_mb < 400, (secs, grew_mb)
    record("csv-10M", rows=10_000_000, file_mb=round(size_mb), gen_s=round(gen_s, 1),
           refuse_s=round(secs, 1), rss_growth_mb=round(grew_mb), message=msg)


# ======================================================================================
# Bad input: config TOML (beyond test_train's six)
# ======================================================================================
BAD_CONFIGS = [
    ("[env]\nagent_hz = 30\n", "agent_hz"),
    ("[env]\nsim_hz = 500.5\n", "sim_hz"),
    ("[env]\nsim_hz = inf\n", "sim_hz"),
    ("[env]\nsim_hz = 1e9\n", "sim_hz / agent_hz"),  # was: hang (2e7 sim steps an agent step)
    ("[env]\nagent_hz = 1e-300\n", "sim_hz / agent_hz"),  # was: hang
    ("[env]\nagent_hz = 0\n", "agent_hz"),
    ("[env]\nsim_hz = 100\n", "sim_hz"),
    ("[agent]\ntau = 0\n", "tau"),
    ("[agent]\ntau = -0.1\n", "tau"),
    ("[agent]\ngamma = 1.5\n", "gamma"),
    ("[agent]\ngamma = -0.1\n", "gamma"),
    ("[train]\nsteps = 0\n", "steps"),
    ("[train]\nsteps = 1.5\n", "train.steps"),
    ("[train]\nsteps = true\n", "train.steps"),
    ("[train]\nsteps = 10000000001\n", "train.steps must be in 1..10,000,000,000 (MAX_STEPS)"),
    ("[train]\nsteps = 1000000000000000000000000000000\n", "(MAX_STEPS), got 1,000,000"),
    ("[train]\nenvs = 0\n", "envs"),
    ("[train]\nseed = -1\n", "seed"),  # was: a worker traceback at the first reset
    ("[train]\nsave_buffer = \"yes\"\n", "train.save_buffer"),
    ("[train]\ncheckpoint_every = 0\n", "checkpoint_every"),
    ("[train]\nrun = \"a/b\"\n", "train.run"),
    ("[train]\nbuffer_size = 0\n", "buffer_size"),
    ("[train]\nlogdir = 5\n", "train.logdir"),
    ("[train]\ntorch_threads = 0\n", "torch_threads"),
    ("[train]\nenv_workers = -1\n", "env_workers"),
    ("[train]\ncurriculum_start = 0\n", "curriculum_start"),
    ("[train]\neval_manoeuvre = \"looping\"\n", "'looping'"),  # was: failed at the first eval
    ("[train]\neval_wind = \"tornado\"\n", "tornado"),
    ("[agent]\nhidden = \"64\"\n", "agent.hidden"),
    ("[agent]\nhidden = [64, \"a\"]\n", "agent.hidden[1]"),
    ("[agent]\nhidden = []\n", "hidden"),
    ("[agent]\nbatch_size = -1\n", "batch_size"),
    ("[agent]\nbatch_size = 100000000000\n", "agent.batch_size"),  # > the buffer: was accepted
    ("[agent]\nlearning_starts = -1\n", "learning_starts"),
    ("[agent]\nactor_lr = 0\n", "actor_lr"),
    ("[agent]\nactivation = \"sigmoidx\"\n", "activation"),
    ("[agent]\nn_step = 0\n", "n_step"),
    ("[agent]\nnoise = \"pink\"\n", "noise"),
    ("[env.reward]\npos = \"x\"\n", "env.reward.pos"),
    ("[env.reward]\npos = -1\n", "reward.pos"),  # was accepted: rewards the error
    ("[env.reward]\ncrash_penalty = -5\n", "reward.crash_penalty"),  # was accepted
    ("[env.reward]\nalive = inf\n", "reward.alive"),  # was accepted: inf rewards
    ("[env.reward]\ncost_cap = 0\n", "reward.cost_cap"),
    ("[env.init]\npos = -1\n", "init.pos"),  # was: numpy's "high - low < 0" + worker traceback
    ("[env.init]\natt = 1e9\n", "init.att"),
    ("[env.init]\nrates = nan\n", "env.init.rates"),
    ("[env]\nlookahead = 100000000\n", "lookahead"),  # was: OOM kill (tens of GB)
    ("[env]\nlookahead = 0\n", "lookahead"),
    ("[env]\nlookahead_s = 1e9\n", "lookahead_s"),
    ("[env]\nepisode_s = 1e12\n", "episode_s"),  # was: MemoryError traceback / OOM
    ("[env]\nepisode_s = -1\n", "episode_s"),
    ("[env]\nlead_in_s = -1\n", "lead_in_s"),
    ("[env]\norigin_agl = -5\n", "origin_agl"),
    ("[env]\nmax_pos_error = -1\n", "max_pos_error"),
    ("[env]\naction_scale = 2\n", "action_scale"),
    ("[env]\naircraft = \"blimp\"\n", "'blimp'"),
    ("[env]\nmanoeuvre = \"circle:radius=-1\"\n", "radius"),
    ("[env]\nwind = \"gale\"\n", "'gale'"),
    ("[nosuch]\nx = 1\n", "'nosuch'"),
    ("train = 3\n", "train"),
    ("[train\n", "not valid TOML"),
    ("[train]\nsteps = 1\nsteps = 2\n", "not valid TOML"),
    (b"[train]\nrun = \"\xff\"\n", "not UTF-8"),  # was: a codec error not naming the file
]


@pytest.fixture
def no_training(monkeypatch):
    """Any config that gets as far as the metrics log was accepted: fail instead of training."""
    def refuse(self, path):
        raise AssertionError("the config was accepted")
    monkeypatch.setattr(MetricsLog, "__init__", refuse)


@pytest.mark.parametrize("body,key", BAD_CONFIGS, ids=[f"{i}" for i in range(len(BAD_CONFIGS))])
def test_bad_config_is_one_line_naming_the_key_exit_2(tmp_path, no_training, body, key, cli,
                                                     one_error_line):
    path = tmp_path / "bad.toml"
    logdir = f'[train]\nlogdir = "{tmp_path / "logs"}"\n'
    if isinstance(body, bytes):
        path.write_bytes(body)
    elif body.startswith("[train]\n") and "logdir" not in body:
        path.write_text(logdir + body.removeprefix("[train]\n"))
    elif body.startswith(("[train\n", "train =")) or "logdir" in body:
        path.write_text(body)
    else:
        path.write_text(body + "\n" + logdir)
    rc, _, err = cli(["train", "--config", str(path), "--run", "bad", "--no-progress"])
    line = one_error_line(err)
    assert rc == 2 and key in line, line
    assert not (tmp_path / "logs").exists(), "a refused config left a run directory"


def test_bom_in_config_is_accepted(tmp_path):
    path = tmp_path / "bom.toml"
    path.write_bytes(BOM + b"[train]\nsteps = 5\n")
    assert load_toml(path) == {"train": {"steps": 5}}


def test_replay_buffer_bigger_than_memory_is_refused_before_allocating(tmp_path):
    """Checked in a child with a 3 GiB address-space limit, so a missing check could not OOM
    the machine: it would fail with MemoryError instead of the clear ValueError."""
    code = ("import resource\n"
            "resource.setrlimit(resource.RLIMIT_AS, (3 << 30, 3 << 30))\n"
            "from flightrl.agents.replay import ReplayBuffer, available_memory\n"
            "n = int(available_memory() * 2 / 370)\n"
            "try:\n    ReplayBuffer(43, 4, n)\nexcept ValueError as e:\n    print(e)\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                          env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert proc.returncode == 0, proc.stderr
    assert re.match(r"a replay buffer of [\d,]+ transitions needs [\d.]+ GiB, more than the",
                    proc.stdout), proc.stdout


# ======================================================================================
# Bad input: files
# ======================================================================================
@pytest.fixture
def resume_error(cli, one_error_line):
    """`resume_error(run) -> line`: `train --resume run` must refuse with one error line."""
    def run_it(run: Path) -> str:
        rc, _, err = cli(["train", "--resume", str(run), "--no-progress"])
        assert rc == 2, err
        return one_error_line(err)
    return run_it


def _truncated(path: Path, frac: float) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * frac)])


CKPT_DAMAGE = ["deleted", "empty", "trunc-10%", "trunc-50%", "trunc-90%", "trunc-last-byte", "bitflip",
               "policy-not-checkpoint", "missing-keys"]


@pytest.mark.parametrize("damage", CKPT_DAMAGE)
def test_damaged_checkpoint_is_refused_naming_the_file(tiny_run, tmp_path, damage, resume_error):
    run = copy_run(tiny_run, tmp_path / "run")
    last = run / "checkpoints" / "last.pt"
    if damage == "deleted":  # killed before its first checkpoint: nothing to resume from
        last.unlink()
    elif damage == "empty":
        last.write_bytes(b"")
    elif damage.startswith("trunc"):
        _truncated(last, {"trunc-10%": 0.1, "trunc-50%": 0.5, "trunc-90%": 0.9,
                          "trunc-last-byte": (last.stat().st_size - 1) / last.stat().st_size}[damage])
    elif damage == "bitflip":
        data = bytearray(last.read_bytes())
        for i in range(100, len(data), 997):
            data[i] ^= 0xFF
        last.write_bytes(bytes(data))
    elif damage == "policy-not-checkpoint":
        shutil.copy(run / "policy.pt", last)
    else:
        ckpt = torch.load(last, weights_only=True)
        del ckpt["buffer_capacity"], ckpt["obs_layout"]
        torch.save(ckpt, last)
    line = resume_error(run)
    assert str(last) in line, line
    assert any(w in line for w in ("corrupt", "not a flightrl checkpoint", "no checkpoint at")), line


@pytest.mark.parametrize("damage", ["truncated", "missing", "garbage"])
def test_damaged_replay_buffer_is_refused_naming_the_file(tiny_run, tmp_path, damage, resume_error):
    run = copy_run(tiny_run, tmp_path / "run")
    buf = run / "checkpoints" / load_checkpoint(run / "checkpoints" / "last.pt")["buffer_file"]
    {"truncated": lambda: _truncated(buf, 0.6), "missing": buf.unlink,
     "garbage": lambda: buf.write_bytes(b"PK\x03\x04" + os.urandom(500))}[damage]()
    line = resume_error(run)
    assert str(buf) in line and "cannot load replay buffer" in line, line


@pytest.mark.parametrize("change", ["lookahead = 3", 'aircraft = "rc-heli"'])
def test_checkpoint_from_another_observation_layout(tiny_run, tmp_path, change, resume_error):
    run = copy_run(tiny_run, tmp_path / "run")
    key = change.split(" = ")[0]
    text = (run / "config.toml").read_text()
    (run / "config.toml").write_text(re.sub(rf"(?m)^{key} = .*$", change, text, count=1))
    line = resume_error(run)
    assert "trained for observation layout [['pos_error', 0, 3]" in line and "env has" in line, line
    assert str(run / "checkpoints" / "last.pt") in line


@pytest.fixture(scope="module")
def wrong_files(tiny_run, tmp_path_factory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("wrong")
    files = {"notes.rrd": d / "notes.rrd", "policy.pt": tiny_run / "policy.pt",
             "last.pt": tiny_run / "checkpoints" / "last.pt", "dir": d / "adir",
             "truncated-policy.pt": d / "truncated-policy.pt", "text.npz": d / "text.npz",
             "flight.rrd": d / "flight.rrd", "buffer.npz": next((tiny_run / "checkpoints").glob("*.npz"))}
    files["notes.rrd"].write_text("not a recording\n")
    files["dir"].mkdir()
    data = (tiny_run / "policy.pt").read_bytes()
    files["truncated-policy.pt"].write_bytes(data[: len(data) // 2])
    files["text.npz"].write_text("t,x,y,z\n0,0,0,0\n")
    files["flight.rrd"].write_bytes(files["buffer.npz"].read_bytes())  # an .npz named .rrd
    return files


WRONG_FILE_CASES = [  # (argv with {name} placeholders, words in the error)
    (["eval", "--policy", "{notes.rrd}", "--manoeuvre", "hover"], "cannot load policy"),
    (["eval", "--policy", "{last.pt}", "--manoeuvre", "hover"], "not a flightrl policy file"),
    (["eval", "--policy", "{truncated-policy.pt}", "--manoeuvre", "hover"], "cannot load policy"),
    (["eval", "--policy", "{dir}", "--manoeuvre", "hover"], "is a directory, not a policy file"),
    (["eval", "--policy", "{buffer.npz}", "--manoeuvre", "hover"], "cannot load policy"),
    (["replay", "{policy.pt}"], "not a flightrl flight log"),
    (["replay", "{buffer.npz}"], "not a flightrl flight log"),
    (["replay", "{text.npz}"], "not a flightrl flight log"),
    (["replay", "{flight.rrd}"], "not a valid Rerun .rrd"),
    (["fly", "--manoeuvre", "{text.npz}"], "unknown manoeuvre"),
    (["fly", "--manoeuvre", "{dir}.csv"], "trajectory file not found"),
]


@pytest.mark.parametrize("argv,words", WRONG_FILE_CASES, ids=[" ".join(c[0][:2]) + f"-{i}"
                                                              for i, c in enumerate(WRONG_FILE_CASES)])
def test_wrong_file_where_another_is_expected(wrong_files, tmp_path, argv, words, cli,
                                              one_error_line):
    for name, path in wrong_files.items():
        argv = [a.replace("{" + name + "}", str(path)) for a in argv]
    if argv[0] in ("eval", "fly"):
        argv += ["--out", str(tmp_path / "out")]
    rc, _, err = cli(argv)
    line = one_error_line(err)
    assert rc == 2 and words in line, line


# --- crafted pickles ------------------------------------------------------------------------
class _Evil:
    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def test_crafted_pickles_never_run_code_through_the_cli(tiny_run, tmp_path, cli, one_error_line):
    """test_train checks load_policy; here every CLI path that reads a user-given file."""
    marker = tmp_path / "pwned"
    evil_pt = tmp_path / "evil.pt"
    torch.save({"format": POLICY_FORMAT, "spec": _Evil(marker)}, evil_pt)
    evil_npz = tmp_path / "evil.npz"
    np.savez(evil_npz, format=np.array([_Evil(marker)], dtype=object))
    run = copy_run(tiny_run, tmp_path / "run")
    torch.save({"format": "flightrl-checkpoint-v1", "step": _Evil(marker)},
               run / "checkpoints" / "last.pt")
    cases = [
        (["eval", "--policy", str(evil_pt), "--manoeuvre", "hover", "--out", str(tmp_path)],
         "cannot load policy"),
        (["train", "--resume", str(run), "--no-progress"], "corrupt or unreadable checkpoint"),
        (["replay", str(evil_npz)], "evil.npz"),
        (["train", "--prefill", str(evil_npz), "--steps", "1000", "--run", "p",
          "--no-progress"], "evil.npz"),
    ]
    for argv, words in cases:
        cwd = os.getcwd()
        os.chdir(tmp_path)  # --prefill's run would go to ./logs
        try:
            rc, _, err = cli(argv)
        finally:
            os.chdir(cwd)
        line = one_error_line(err)
        assert rc == 2 and words in line, (argv, line)
        assert not marker.exists(), f"code ran: {argv}"


def _policy_payload(obs: int = 43, hidden=(8,)) -> dict:
    actor = make_actor(obs, 4, tuple(hidden), "relu")
    return {"format": POLICY_FORMAT, "extra": {},
            "spec": {"obs_dim": obs, "act_dim": 4, "hidden": list(hidden), "activation": "relu"},
            "state_dict": actor.state_dict()}


EDITED_POLICIES = {
    "huge-obs-dim": lambda p: p["spec"].update(obs_dim=10**9, hidden=[10**6]),
    "negative-dim": lambda p: p["spec"].update(obs_dim=-1),
    "string-dim": lambda p: p["spec"].update(obs_dim="43"),
    "no-spec": lambda p: p.pop("spec"),
    "no-hidden": lambda p: p["spec"].pop("hidden"),
    "bad-activation": lambda p: p["spec"].update(activation="gelu2"),
    "spec-not-dict": lambda p: p.update(spec=[1, 2]),
    "wrong-weights": lambda p: p.update(state_dict=make_actor(43, 4, (9,), "relu").state_dict()),
    "no-weights": lambda p: p.pop("state_dict"),
}


@pytest.mark.parametrize("edit", list(EDITED_POLICIES))
def test_edited_policy_files_are_refused_without_allocating(tmp_path, edit):
    """Before the fix: KeyError/TypeError/RuntimeError tracebacks, and obs_dim = 10**9 allocated
    a 4 TB layer (MemoryError) -- sizes are now checked against the stored weights first."""
    payload = _policy_payload()
    EDITED_POLICIES[edit](payload)
    path = tmp_path / "edited.pt"
    torch.save(payload, path)
    t0 = time.perf_counter()
    with pytest.raises(ValueError, match=rf"{path}: malformed policy file"):
        load_policy(path)
    assert time.perf_counter() - t0 < 5


def test_truncated_policy_at_every_twentieth_is_a_clean_error(tmp_path):
    path = tmp_path / "p.pt"
    torch.save(_policy_payload(), path)
    data = path.read_bytes()
    for k in range(20):
        path.write_bytes(data[: len(data) * k // 20])
        with pytest.raises(ValueError, match="cannot load policy|not a flightrl policy"):
            load_policy(path)


# ======================================================================================
# CLI: names and --help
# ======================================================================================
def _subcommands() -> list[str]:
    import argparse

    from flightrl.cli import build_parser

    parser = build_parser()
    (sub,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    return sorted(sub.choices)


def test_every_subcommand_has_working_help(cli):
    cmds = _subcommands()
    assert {"train", "eval", "fly", "replay", "manoeuvres", "aircraft"} <= set(cmds)
    for cmd in [None, *cmds]:
        rc, out, err = cli([cmd, "--help"] if cmd else ["--help"])
        assert rc == 0 and out.startswith("usage: flightrl") and not err, (cmd, err)
        if cmd:
            assert f"flightrl {cmd}" in out.splitlines()[0]
    rc, out, _ = cli([])
    assert rc == 2 and "usage: flightrl" in out
    rc, _, err = cli(["fyl"])
    assert rc == 2 and "invalid choice: 'fyl'" in err and "fly" in err


AIRCRAFT_NAMES = list(AIRCRAFT)
UNKNOWN_NAMES = [  # (argv, the names the message must list)
    (["fly", "--aircraft", "blimp"], AIRCRAFT_NAMES),
    (["eval", "--controller", "pid", "--manoeuvre", "hover", "--aircraft", "blimp"], AIRCRAFT_NAMES),
    (["train", "--aircraft", "blimp"], AIRCRAFT_NAMES),
    (["fly", "--manoeuvre", "outside-loop"], list(MANOEUVRES)),
    (["eval", "--controller", "pid", "--manoeuvre", "outside-loop"], list(MANOEUVRES)),
    (["train", "--manoeuvre", "outside-loop"], list(MANOEUVRES)),
    (["fly", "--manoeuvre", "circle:radiuss=3"], list(MANOEUVRES["circle"].params())),
    (["train", "--manoeuvre", "flip:n=3,axis=x,spin=2"], list(MANOEUVRES["flip"].params())),
    (["eval", "--controller", "pid", "--manoeuvre", "power-loop:r=3"],
     list(MANOEUVRES["power-loop"].params())),
    (["fly", "--wind", "gale"], ["calm", "dryden", "gust", "steady"]),
    (["train", "--wind", "steady:sped=3"], ["speed"]),
    (["fly", "--controller", "lqr"], ["pid"]),
    (["eval", "--controller", "lqr", "--manoeuvre", "hover"], ["pid"]),
    (["eval", "--controller", "pid", "--suite", "standard", "--only", "zz"], ["ids"]),
]


@pytest.mark.parametrize("argv,names", UNKNOWN_NAMES, ids=[" ".join(u[0][:3]) + f"-{i}"
                                                           for i, u in enumerate(UNKNOWN_NAMES)])
def test_unknown_names_list_the_valid_ones(tmp_path, monkeypatch, argv, names, cli, one_error_line):
    monkeypatch.chdir(tmp_path)
    if argv[0] in ("fly", "eval"):
        argv = argv + ["--out", str(tmp_path / "out")]
    else:
        argv = argv + ["--no-progress"]
    rc, _, err = cli(argv)
    line = one_error_line(err)
    assert rc == 2, line
    for name in names:
        assert name in line, (name, line)
    assert not (tmp_path / "logs").exists(), "a refused train command left a run directory"


# ======================================================================================
# Bad input: numbers, specs and paths given to eval, fly and replay
# ======================================================================================
EVAL = ["eval", "--controller", "pid", "--manoeuvre", "hover:duration=2"]
BAD_OPTIONS = [  # (argv, words in the one error line)
    (EVAL + ["--episodes", "0"], "--episodes must be an integer from 1 to 10,000 (MAX_EPISODES), got 0"),
    (EVAL + ["--episodes", "-5"], "--episodes must be an integer from 1 to 10,000"),
    (EVAL + ["--episodes", "10001"], "(MAX_EPISODES), got 10001"),
    (EVAL + ["--seed", "-1"], "--seed must be an integer >= 0, got -1"),
    (["fly", "--manoeuvre", "hover:duration=1", "--seed", "-1"], "--seed must be an integer >= 0"),
    (EVAL + ["--rerun", "serve", "--port", "99999"], "--port must be a port 0..65535"),
    (["fly", "--rerun", "serve", "--port", "-1"], "--port must be a port 0..65535"),
    (["replay", "x.npz", "--rerun", "serve", "--port", "70000"], "--port must be a port 0..65535"),
    (EVAL + ["--rerun", "serve", "--bind", "everywhere"], "--bind must be an IP address"),
    (["eval", "--controller", "pid", "--manoeuvre", "circle:radius=1e308"],
     "circle:radius=1e+308,speed=2,laps=3,yaw=fixed,ramp=2,hold=1: these parameters give no finite"),
    (["eval", "--controller", "pid", "--manoeuvre", "flip:flip_time=1e-300"],
     "these parameters give no finite reference"),
    (["fly", "--manoeuvre", "circle:radius=1e308"], "these parameters give no finite reference"),
    # was: "action must be finite, got [nan, nan, nan, nan]" (the state overflowed), no --init
    (EVAL + ["--init", "pos=1e308"],
     "--init: init.pos must be a bound >= 0 and <= 1e+06 (INIT_LIMIT), got 1e+308"),
    (EVAL + ["--init", "att=15,vel=1e7"], "--init: init.vel must be a bound >= 0 and <= 1e+06"),
    (EVAL + ["--init", "rates=1e300"], "--init: init.rates must be a bound >= 0 and <= 1e+06"),
    # an empty selection: "" ran the whole suite, "," said "--only  matches no suite entry"
    (["eval", "--controller", "pid", "--suite", "standard", "--only", ""],
     "--only '' names no suite id; give id prefixes, e.g. --only Q0,Q2"),
    (["eval", "--controller", "pid", "--suite", "standard", "--only", ","],
     "--only ',' names no suite id"),
    (["eval", "--controller", "pid", "--suite", "standard", "--only", " , "],
     "--only ' , ' names no suite id"),
    (EVAL + ["--only", ""], "--only needs --suite"),
    # was accepted (and ignored) unless serve/connect streamed at that speed
    (["replay", "x.npz", "--speed", "-8", "--resimulate"],
     "--speed must be a number > 0 (times real time), got -8.0"),
    (["replay", "x.npz", "--speed", "0"], "--speed must be a number > 0 (times real time), got 0.0"),
    (["replay", "x.npz", "--speed", "nan"], "--speed must be a number > 0"),
    (["replay", "x.npz", "--speed", "inf"], "--speed must be a number > 0"),
]


@pytest.mark.parametrize("argv,words", BAD_OPTIONS, ids=[f"{a[0]}-{i}" for i, (a, _) in enumerate(BAD_OPTIONS)])
def test_out_of_range_options_are_one_line_exit_2(tmp_path, cli, one_error_line, argv, words):
    """Before: --episodes 0 ran 10, a negative seed or a port > 65535 gave a traceback, and the
    manoeuvres printed numpy RuntimeWarnings before their error."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        rc, out, err = cli(argv + ["--out", str(tmp_path / "out")])
    line = one_error_line(err)
    assert rc == 2 and words in line, line
    assert not [w for w in caught if issubclass(w.category, RuntimeWarning)], caught
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("steps", ["10000000001", "1" + "0" * 30])
def test_train_steps_has_an_upper_bound_checked_first(tmp_path, monkeypatch, no_training, cli,
                                                      one_error_line, steps):
    """--steps had no upper bound: 10^30 was accepted and trained until stopped."""
    monkeypatch.chdir(tmp_path)
    rc, _, err = cli(["train", "--steps", steps, "--run", "big", "--no-progress"])
    line = one_error_line(err)
    assert rc == 2 and line == ("flightrl: error: --steps must be an integer from 1 to "
                                f"10,000,000,000 (MAX_STEPS), got {int(steps):,}"), line
    assert not (tmp_path / "logs").exists()


CLOSED_PIPE = r'''
import subprocess, sys
proc = subprocess.Popen([sys.executable, "-m", "flightrl.cli", *sys.argv[1:]],
                        stdout=subprocess.PIPE, stderr=subprocess.PIPE)
proc.stdout.close()  # the reader is gone before the command writes a byte
err = proc.stderr.read()
print(proc.wait(), repr(err.decode()))
'''


@pytest.mark.parametrize("argv", [["manoeuvres"], ["aircraft"]])
def test_a_closed_stdout_pipe_ends_quietly_like_a_unix_filter(tmp_path, argv):
    """`flightrl manoeuvres | head -1` printed "flightrl: error: [Errno 32] Broken pipe" and
    exited 2 when head had gone before the output was written. Now: nothing on stderr and exit
    code 141 (128 + SIGPIPE), as cat or grep give in a pipeline whose reader has gone."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.run([sys.executable, "-c", CLOSED_PIPE, *argv], capture_output=True,
                          text=True, timeout=120, cwd=tmp_path, env=env)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split() == ["141", "''"], proc.stdout
    # the pipeline itself: head prints the first line, nothing else reaches the terminal
    full = subprocess.run([sys.executable, "-m", "flightrl.cli", *argv], capture_output=True,
                          text=True, timeout=120, cwd=tmp_path, env=env).stdout
    piped = subprocess.run(f"{shlex.quote(sys.executable)} -m flightrl.cli {argv[0]} | head -1",
                           shell=True, capture_output=True, text=True, timeout=120, cwd=tmp_path,
                           env=env)
    assert piped.stdout == full.splitlines(keepends=True)[0] and piped.stderr == ""


HUGE_EPISODES = r'''
import resource, sys
resource.setrlimit(resource.RLIMIT_AS, (2 << 30, 2 << 30))
from flightrl.cli import main
sys.exit(main(["eval", "--controller", "pid", "--manoeuvre", "hover:duration=2",
               "--episodes", "10000000000000", "--out", sys.argv[1]]))
'''


def test_huge_episode_count_is_refused_without_building_a_seed_list(tmp_path):
    """10^13 episodes used to build the seed list first (22 GB); in a child limited to 2 GiB of
    address space that would be a MemoryError traceback instead of the one-line refusal."""
    proc = subprocess.run([sys.executable, "-c", HUGE_EPISODES, str(tmp_path / "out")],
                          capture_output=True, text=True, timeout=120, cwd=tmp_path,
                          env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.strip() == ("flightrl: error: --episodes must be an integer from 1 to "
                                   "10,000 (MAX_EPISODES), got 10000000000000")


@pytest.mark.parametrize("speed", ["1e15", "1e16", "1e+16"])
def test_wind_that_blows_the_state_up_at_once_is_scored_as_a_crash(tmp_path, cli, speed):
    """steady:speed=1e16 was written back as 1e+16 and split on its "+" ("speed='1e' is not a
    number"); at 1e15 the state is NaN from the first step and eval aborted ("Track.pos is not
    finite at its first sample"). Both are episodes that crashed."""
    out = tmp_path / "out"
    rc, _, err = cli(EVAL + ["--episodes", "2", "--wind", f"steady:speed={speed}", "--out", str(out)])
    assert rc == 0, err
    (rec,) = json.loads((out / "eval.json").read_text())["manoeuvres"].values()
    agg = rec["aggregate"]
    assert agg["crash_count"] == 2 and agg["success_count"] == 0 and agg["reasons"] == {"nan": 2}
    assert "+" not in rec["wind"] and make_wind(rec["wind"]).spec == rec["wind"]


def test_a_directory_as_trajectory_says_it_is_a_directory(tmp_path, cli, one_error_line):
    rc, _, err = cli(["eval", "--controller", "pid", "--trajectory", str(tmp_path),
                      "--out", str(tmp_path / "out")])
    line = one_error_line(err)
    assert rc == 2 and f"{tmp_path}: is a directory, not a trajectory file" in line, line


def test_an_empty_policy_file_says_it_is_empty(tmp_path, cli, one_error_line):
    empty = tmp_path / "empty.pt"
    empty.write_bytes(b"")
    rc, _, err = cli(["eval", "--policy", str(empty), "--manoeuvre", "hover",
                      "--out", str(tmp_path / "out")])
    line = one_error_line(err)
    assert rc == 2 and line == f"flightrl: error: {empty}: cannot load policy: the file is empty (0 bytes)"


def test_replay_keeps_an_existing_recording_unless_forced(tmp_path, cli, one_error_line):
    """replay used to overwrite <out>/rerun/<name>.rrd silently (and wrote it mode 0600)."""
    from flightrl.evaluation.fly import fly

    fly(manoeuvre="hover:duration=0.5", out=tmp_path / "run", quiet=True)
    (flight,) = (tmp_path / "run" / "flights").glob("*.npz")
    rrd = tmp_path / "run" / "rerun" / f"{flight.stem}.rrd"
    old = os.umask(0o022)
    try:
        assert cli(["replay", str(flight)])[0] == 0
        assert rrd.stat().st_mode & 0o777 == 0o644
        before = rrd.read_bytes()
        rc, _, err = cli(["replay", str(flight)])
        line = one_error_line(err)
        assert rc == 2 and f"{rrd}: a recording of this name exists already" in line and "--force" in line
        assert rrd.read_bytes() == before and [p.name for p in rrd.parent.iterdir()] == [rrd.name]
        assert cli(["replay", str(flight), "--force"])[0] == 0
    finally:
        os.umask(old)


# ======================================================================================
# Property-based fuzzing: nothing but the documented exceptions
# ======================================================================================
FUZZ = settings(max_examples=150, deadline=None, suppress_health_check=list(HealthCheck))
SPEC_PIECES = st.sampled_from(
    list(MANOEUVRES) + [k for c in MANOEUVRES.values() for k in c.params()]
    + [":", "=", ",", " ", "_", "-", ".", "0", "1", "-1", "2.5", "1e3", "1e309", "nan", "inf",
       "-inf", "1e-300", "10000000", "0x10", "tangent", "fixed", "x", "y", "z", "é", "\x00", ".csv"])


_PARAM_KEYS = sorted({k for c in MANOEUVRES.values() for k in c.params()})
_VALUES = st.one_of(
    st.sampled_from(["0", "-0", "1", "-1", "3", "0.5", "1e3", "1e9", "1e309", "nan", "inf", "-inf",
                     "1e-300", "tangent", "fixed", "x", "y", "z", "", " 2 ", "2,", "1_0", "é"]),
    st.floats(allow_nan=True, allow_infinity=True).map(repr), st.integers(-10, 10**12).map(str))
STRUCTURED_SPECS = st.tuples(
    st.sampled_from(list(MANOEUVRES) + ["Figure_Eight", " circle ", "nope", ""]),
    st.sampled_from([":", "", "::"]),
    st.lists(st.tuples(st.sampled_from(_PARAM_KEYS + ["", "X"]), st.sampled_from(["=", "", "=="]),
                       _VALUES).map("".join), max_size=4).map(",".join),
).map("".join)


@FUZZ
@given(st.one_of(STRUCTURED_SPECS, st.lists(SPEC_PIECES, max_size=12).map("".join)))
def test_fuzz_manoeuvre_specs(spec):
    try:
        ref = make(spec)
    except ValueError:
        return
    except FileNotFoundError:  # a spec ending in .csv is a path
        assert spec.strip().lower().endswith(".csv")
        return
    assert math.isfinite(ref.duration) and ref.duration > 0
    s = ref.sample(np.linspace(0.0, ref.duration, 7))
    for arr in (s.pos, s.vel, s.quat, s.rates):
        assert np.all(np.isfinite(arr))
    assert make(ref.spec).spec == ref.spec  # the canonical spec rebuilds the same manoeuvre


WIND_PIECES = st.sampled_from(["calm", "steady", "gust", "dryden", ":", "=", ",", "speed", "dir",
                               "sigma", "scale", "at", "duration", "0", "3", "-1", "1e309", "nan",
                               "90", "1e6", "x", " "])


@FUZZ
@given(st.lists(WIND_PIECES, max_size=10).map("".join))
def test_fuzz_wind_specs(spec):
    try:
        wind = make_wind(spec)
    except ValueError:
        return
    wind.reset(np.random.default_rng(0))
    for k in range(5):
        mean, gust = wind.step(0.02 * k, 0.02, 2.0, 1.0)
        assert np.all(np.isfinite(mean)) and np.all(np.isfinite(gust))


def _leaf_values():
    return st.one_of(st.integers(-(2**70), 2**70), st.floats(allow_nan=True, allow_infinity=True),
                     st.booleans(), st.text(max_size=8), st.lists(st.integers(-3, 300), max_size=3))


def _config_dicts():
    keys = {"train": [f.name for f in DEFAULT_CONFIG.train.__dataclass_fields__.values()],
            "env": [f for f in DEFAULT_CONFIG.env.__dataclass_fields__],
            "agent": [f for f in DEFAULT_CONFIG.agent.__dataclass_fields__]}
    tables = {}
    for table, names in keys.items():
        leaf = st.dictionaries(st.sampled_from(names + ["bogus", ""]), _leaf_values(), max_size=3)
        tables[table] = leaf
    sub = st.dictionaries(st.sampled_from(["reward", "init"]),
                          st.dictionaries(st.sampled_from(["pos", "att", "alive", "cost_cap", "x"]),
                                          _leaf_values(), max_size=2), max_size=1)
    env = st.tuples(tables["env"], sub).map(lambda t: {**t[0], **t[1]})
    return st.fixed_dictionaries({}, optional={"train": tables["train"], "env": env,
                                               "agent": tables["agent"], "bogus": _leaf_values()})


@FUZZ
@given(_config_dicts())
@example({"train": {"run": "\x1f"}})  # control characters must be escaped in config.toml
@example({"train": {"run": 'a"b\\c\td\x7f'}})
def test_fuzz_config_dicts(tmp_path_factory, data):
    try:
        cfg = resolve_config(None, overrides=data)
    except ValueError as e:
        assert "\n" not in str(e)
        return
    # What a run writes to config.toml must read back as the same config (resume relies on it).
    path = tmp_path_factory.getbasetemp() / "roundtrip.toml"
    path.write_text(to_toml(cfg) + "\n")
    assert resolve_config(str(path)) == cfg


@FUZZ
@given(st.binary(max_size=200) | st.text(max_size=120).map(str.encode))
def test_fuzz_config_files(tmp_path_factory, data):
    path = tmp_path_factory.getbasetemp() / "fuzz.toml"
    path.write_bytes(data)
    try:
        resolve_config(str(path))
    except ValueError:
        return


ENV_FLOATS = st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                       st.sampled_from([0.0, 1.0, 50.0, 200.0, 1000.0, 1e-9, 1e9, -1.0]))


@settings(max_examples=40, deadline=None, suppress_health_check=list(HealthCheck))
@given(st.fixed_dictionaries({}, optional={
    "agent_hz": ENV_FLOATS, "sim_hz": ENV_FLOATS, "episode_s": ENV_FLOATS, "lead_in_s": ENV_FLOATS,
    "lookahead": st.integers(-5, 10**9), "lookahead_s": ENV_FLOATS, "origin_agl": ENV_FLOATS,
    "max_pos_error": ENV_FLOATS, "action_scale": ENV_FLOATS}))
@example(kw={"max_pos_error": 1.3407807929942597e+154})  # its square overflows a float
def test_fuzz_env_config_values(kw):
    try:
        env = FlightEnv(manoeuvre="hover:duration=1", **kw)
    except ValueError:
        return
    obs, _ = env.reset(seed=0)
    for _ in range(3):
        obs, r, *_ = env.step(np.zeros(4))
        assert np.all(np.isfinite(obs)) and math.isfinite(r)


_ELEMS = st.floats(allow_nan=True, allow_infinity=True, width=64)
ACTIONS = st.one_of(
    st.integers(1, 6).flatmap(lambda n: st.lists(_ELEMS, min_size=n, max_size=n)),
    st.lists(st.one_of(st.integers(-(2**80), 2**80), _ELEMS, st.booleans()), min_size=4, max_size=4),
    st.sampled_from([np.float16, np.float32, np.float64, np.int8, np.int64, np.uint32, np.bool_,
                     np.complex64]).flatmap(
        lambda dt: st.sampled_from([(4,), (3,), (1, 4), (), (4, 1)]).flatmap(
            lambda shape: st.lists(_ELEMS, min_size=int(np.prod(shape)),
                                   max_size=int(np.prod(shape))).map(
                lambda v: np.array(v, dtype=np.float64).astype(dt, casting="unsafe").reshape(shape)))),
    st.sampled_from([None, "hover", b"\x00" * 4, {"a": 1}, [[0.0] * 4], object()]),
)


@settings(max_examples=400, deadline=None, suppress_health_check=list(HealthCheck))
@given(ACTIONS)
def test_fuzz_env_step(quad_env, action):
    env = quad_env
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # numpy's own casts while building inputs
        try:
            obs, r, term, trunc, info = env.step(action)
        except ValueError as e:
            assert "action" in str(e)
            return
    assert np.all(np.isfinite(obs)) and math.isfinite(r) and env.observation_space.contains(obs)
    assert np.all(np.abs(env.prev_action) <= 1.0)
    if term or trunc:
        env.reset()
