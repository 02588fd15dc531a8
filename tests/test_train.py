"""flightrl train end to end: artefacts, resume, SIGKILL survival, bad checkpoints and configs."""

import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from flightrl.agents.ddpg import load_policy
from flightrl.cli import main
from flightrl.training.offpolicy import load_checkpoint, resolve_config

FAST = """
[train]
steps = {steps}
envs = 2
eval_every = 1000
eval_episodes = 1
checkpoint_every = 1000
log_every = 500
logdir = "{logdir}"

[env]
manoeuvre = "hover:duration=2"

[agent]
hidden = [32, 32]
learning_starts = 500
batch_size = 64
"""


def _config(tmp_path: Path, steps: int = 2000) -> Path:
    path = tmp_path / "fast.toml"
    path.write_text(FAST.format(steps=steps, logdir=tmp_path / "logs"))
    return path


def _rows(run: Path, kind: str) -> list[dict]:
    return [r for r in map(json.loads, (run / "metrics.jsonl").read_text().splitlines())
            if r["kind"] == kind]


def test_short_run_writes_every_artefact(tmp_path):
    cfg = _config(tmp_path)
    assert main(["train", "--config", str(cfg), "--run", "short", "--no-progress"]) == 0
    run = tmp_path / "logs" / "short"
    assert (run / "config.toml").is_file()
    resolved = resolve_config(str(run / "config.toml"))
    assert resolved.train.steps == 2000 and resolved.agent.hidden == (32, 32)
    train_rows, eval_rows = _rows(run, "train"), _rows(run, "eval")
    assert train_rows[-1]["step"] == 2000
    for key in ("critic_loss", "q_mean", "td_abs", "sps", "reward_pos"):
        assert key in train_rows[-1]
    assert {"success_rate", "pos_rmse_m"} <= set(eval_rows[-1])
    ckpt = load_checkpoint(run / "checkpoints" / "last.pt")
    assert ckpt["step"] == 2000 and ckpt["agent"]["n_updates"] > 0
    assert (run / "checkpoints" / ckpt["buffer_file"]).is_file()
    policy = load_policy(run / "policy.pt")
    action = policy(np.zeros(policy.spec["obs_dim"], np.float32))
    assert action.shape == (4,) and np.all(np.abs(action) <= 1)
    assert policy.extra["obs_layout"][0] == ["pos_error", 0, 3]


def test_resume_restores_step_rng_and_buffer(tmp_path):
    cfg = _config(tmp_path, steps=1000)
    assert main(["train", "--config", str(cfg), "--run", "r", "--no-progress"]) == 0
    run = tmp_path / "logs" / "r"
    first = load_checkpoint(run / "checkpoints" / "last.pt")
    # Continue the same run to 2000 steps.
    text = (run / "config.toml").read_text().replace("steps = 1000", "steps = 2000")
    (run / "config.toml").write_text(text)
    assert main(["train", "--resume", str(run), "--no-progress"]) == 0
    second = load_checkpoint(run / "checkpoints" / "last.pt")
    assert second["step"] == 2000
    assert second["agent"]["n_updates"] > first["agent"]["n_updates"]
    steps = [r["step"] for r in _rows(run, "train")]
    assert steps == sorted(steps) and steps[0] == 500 and steps[-1] == 2000
    buf = np.load(run / "checkpoints" / second["buffer_file"])
    assert buf["obs"].shape[0] * buf["obs"].shape[1] == 1000  # the ring (capacity 1000) is full


def test_sigkill_then_resume_loses_at_most_one_interval(tmp_path):
    cfg = _config(tmp_path, steps=200_000)
    run = tmp_path / "logs" / "k"
    cmd = [sys.executable, "-m", "flightrl.cli", "train", "--config", str(cfg), "--run", "k",
           "--no-progress"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    ckpt_path = run / "checkpoints" / "last.pt"
    deadline = time.time() + 120
    while time.time() < deadline and not (ckpt_path.exists() and load_checkpoint(ckpt_path)["step"] >= 2000):
        time.sleep(0.5)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    ckpt = load_checkpoint(ckpt_path)  # never half-written
    trained = max(r["step"] for r in _rows(run, "train"))
    assert trained - ckpt["step"] <= 1000 + 500  # one checkpoint interval (+ one log interval)
    text = (run / "config.toml").read_text().replace("steps = 200000", f"steps = {ckpt['step'] + 1000}")
    (run / "config.toml").write_text(text)
    assert main(["train", "--resume", str(run), "--no-progress"]) == 0
    assert load_checkpoint(ckpt_path)["step"] == ckpt["step"] + 1000


def test_sigint_saves_a_checkpoint_and_exits_cleanly(tmp_path):
    cfg = _config(tmp_path, steps=200_000)
    run = tmp_path / "logs" / "i"
    proc = subprocess.Popen([sys.executable, "-m", "flightrl.cli", "train", "--config", str(cfg),
                             "--run", "i", "--no-progress"], stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while time.time() < deadline and not (run / "metrics.jsonl").exists():
        time.sleep(0.5)
    time.sleep(3)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode in (0, 130), err
    assert "Traceback" not in err
    ckpt = load_checkpoint(run / "checkpoints" / "last.pt")
    assert ckpt["step"] > 0


def test_corrupt_checkpoint_gives_clear_error(tmp_path, capsys):
    run = tmp_path / "logs" / "c"
    (run / "checkpoints").mkdir(parents=True)
    cfg = _config(tmp_path)
    (run / "config.toml").write_text(cfg.read_text())
    (run / "checkpoints" / "last.pt").write_bytes(b"\x80\x02garbage" * 10)
    assert main(["train", "--resume", str(run), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "corrupt" in err[0] and "last.pt" in err[0]


def test_policy_file_cannot_run_code(tmp_path):
    class Evil:
        def __reduce__(self):
            return (os.system, (f"touch {tmp_path / 'pwned'}",))

    path = tmp_path / "evil.pt"
    torch.save({"format": "flightrl-policy-v1", "x": Evil()}, path)
    with pytest.raises(ValueError, match="cannot load policy"):
        load_policy(path)
    assert not (tmp_path / "pwned").exists()


@pytest.mark.parametrize("body,needle", [
    ("[train]\nstepz = 3\n", "train.stepz"),
    ("[train]\nsteps = -5\n", "steps must be > 0"),
    ("[agent]\ntau = 1.5\n", "tau"),
    ("[agent]\ngamma = 1.0\n", "gamma"),
    ("[env]\nsim_hz = 1001\n", "whole multiple"),
    ("[train]\nsteps = \"many\"\n", "expected an integer"),
])
def test_bad_config_exits_2_with_one_line_naming_the_key(tmp_path, capsys, body, needle):
    path = tmp_path / "bad.toml"
    path.write_text(body)
    assert main(["train", "--config", str(path), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0], err


def test_rerun_save_records_eval_episodes_with_q_and_td(tmp_path):
    from flightrl.viz.rerun import read_rrd_column, read_rrd_summary

    cfg = _config(tmp_path, steps=1000)
    assert main(["train", "--config", str(cfg), "--run", "rr", "--rerun", "save", "--no-progress"]) == 0
    rrds = sorted((tmp_path / "logs" / "rr" / "rerun").glob("eval-step*.rrd"))
    assert [p.name for p in rrds] == ["eval-step00001000.rrd"]
    summary = read_rrd_summary(rrds[0])
    steps = summary["/world/vehicle"]
    assert steps > 10
    assert summary["/plots/training/q_value"] == steps == summary["/plots/training/td_error"]
    q = read_rrd_column(rrds[0], "/plots/training/q_value", "Scalars:scalars")
    assert np.all(np.isfinite(np.asarray(q, dtype=float)))


def test_caps_and_attitude_lookahead_train_and_evaluate(tmp_path):
    """A run with CAPS smoothness and the attitude look-ahead: the policy file stores
    `lookahead_att`, and `flightrl eval --policy` rebuilds the env with it (the wider obs)."""
    cfg = tmp_path / "caps.toml"
    cfg.write_text(FAST.format(steps=1000, logdir=tmp_path / "logs").replace(
        '[env]\n', '[env]\nlookahead_att = true\n').replace(
        '[agent]\n', '[agent]\ncaps_temporal = 0.5\ncaps_spatial = 0.5\n'))
    assert main(["train", "--config", str(cfg), "--run", "caps", "--no-progress"]) == 0
    run = tmp_path / "logs" / "caps"
    assert resolve_config(str(run / "config.toml")).agent.caps_temporal == 0.5
    policy = load_policy(run / "policy.pt")
    assert policy.extra["env"]["lookahead_att"] is True
    assert ["att_lookahead", 43, 73] in policy.extra["obs_layout"]
    out = tmp_path / "eval"
    assert main(["eval", "--policy", str(run / "policy.pt"), "--manoeuvre", "flip:n=1",
                 "--episodes", "1", "--out", str(out)]) == 0
    doc = json.loads((out / "eval.json").read_text())
    (entry,) = doc["manoeuvres"].values()
    assert len(entry["episodes"]) == 1 and entry["episodes"][0]["steps"] > 0


def test_a_run_started_high_up_evaluates_from_the_same_height(tmp_path):
    """The training-time evaluation flies from the run's `origin_agl`: a reference that
    descends further than the aircraft's default start height (a 4 m descent from the
    quadrotor's 2 m) trains and is evaluated without flying into the ground."""
    cfg = tmp_path / "high.toml"
    cfg.write_text(FAST.format(steps=600, logdir=tmp_path / "logs").replace(
        'manoeuvre = "hover:duration=2"', 'manoeuvre = "step:dz=-4,at=0.5,smooth=1,hold=0.5"\norigin_agl = 6.0'))
    assert main(["train", "--config", str(cfg), "--run", "high", "--no-progress"]) == 0
    evals = _rows(tmp_path / "logs" / "high", "eval")
    assert evals and all(r["episodes"] == 1 for r in evals)


def test_rounds_can_be_kept_and_evaluated_in_another_wind(tmp_path):
    """`keep_policies` keeps both actors of every round, each file naming its step and actor;
    `eval_wind` flies the rounds in calm air while training flies in a breeze."""
    cfg = tmp_path / "keep.toml"
    cfg.write_text(FAST.format(steps=2000, logdir=tmp_path / "logs").replace(
        "logdir =", 'keep_policies = true\neval_online = true\neval_wind = "calm"\nlogdir =').replace(
        'manoeuvre = "hover:duration=2"', 'manoeuvre = "hover:duration=2"\nwind = "steady:speed=4"'))
    assert main(["train", "--config", str(cfg), "--run", "keep", "--no-progress"]) == 0
    run = tmp_path / "logs" / "keep"
    steps = [r["step"] for r in _rows(run, "eval") if r["actor"] == "online"]
    kept = sorted(p.name for p in (run / "rounds").iterdir())
    assert kept == sorted(f"policy-{s}-{a}.pt" for s in steps for a in ("online", "target"))
    last = load_policy(run / "rounds" / f"policy-{steps[-1]}-target.pt")
    assert last.extra["step"] == steps[-1] and last.extra["actor"] == "target"
    resolved = resolve_config(str(run / "config.toml"))
    assert resolved.train.eval_wind == "calm"
    # The round's episodes flew calm: the eval row's RMSE is that of the kept actor in calm air.
    import dataclasses

    from flightrl.evaluation.runner import evaluate

    rmse = [r["pos_rmse_m"] for r in _rows(run, "eval")
            if r["step"] == steps[-1] and r["actor"] == "target"][0]
    calm = evaluate(str(run / "rounds" / f"policy-{steps[-1]}-target.pt"), "hover:duration=2",
                    episodes=1, seed=10_000, init=dataclasses.asdict(resolved.env.init))
    assert calm["aggregate"]["metrics"]["pos_rmse_m"]["mean"] == pytest.approx(rmse, rel=1e-6)


def test_an_asymmetric_critic_trains_and_its_policy_needs_only_the_actors_inputs(tmp_path):
    """With env.privileged the critics see the privileged block (wind, true errors, draws,
    rotor speeds) and the actor the 46 values before it; the policy file states those 46, and
    `flightrl eval --policy` flies it on an env without the block."""
    cfg = tmp_path / "asym.toml"
    cfg.write_text(FAST.format(steps=1000, logdir=tmp_path / "logs").replace(
        '[env]\n', '[env]\nprivileged = true\nwind = "steady:speed=2"\n'))
    assert main(["train", "--config", str(cfg), "--run", "asym", "--no-progress"]) == 0
    run = tmp_path / "logs" / "asym"
    ckpt = load_checkpoint(run / "checkpoints" / "last.pt")
    assert ckpt["obs_layout"][-1] == ["privileged", 46, 70]
    agent = ckpt["agent"]
    assert agent["actor"]["0.weight"].shape == (32, 46)  # the actor: every block before it
    assert agent["critic"]["net.0.weight"].shape == (2, 70 + 4, 32)  # the critics: all of it
    policy = load_policy(run / "policy.pt")
    assert policy.spec["obs_dim"] == 46 and policy.extra["obs_layout"][-1][0] == "pos_fine"
    assert "privileged" not in policy.extra["env"]
    out = tmp_path / "eval"
    assert main(["eval", "--policy", str(run / "policy.pt"), "--manoeuvre", "hover:duration=2",
                 "--episodes", "1", "--out", str(out)]) == 0
    (entry,) = json.loads((out / "eval.json").read_text())["manoeuvres"].values()
    assert entry["episodes"][0]["steps"] > 0


def test_a_residual_policy_trains_on_the_pid_and_its_file_brings_the_pid_back(tmp_path):
    """With env.residual = "pid" the policy adds to the PID's action; the policy file stores
    the setting, so `flightrl eval --policy` flies the same sum, as well as the PID alone."""
    cfg = tmp_path / "residual.toml"
    cfg.write_text(FAST.format(steps=1000, logdir=tmp_path / "logs").replace(
        '[env]\n', '[env]\nresidual = "pid"\nresidual_scale = 0.1\n'))
    assert main(["train", "--config", str(cfg), "--run", "res", "--no-progress"]) == 0
    policy = load_policy(tmp_path / "logs" / "res" / "policy.pt")
    assert policy.extra["env"]["residual"] == "pid" and policy.extra["env"]["residual_scale"] == 0.1
    assert policy.extra["obs_layout"][-1] == ["residual_base", 46, 50]
    out = {}
    for name, flag in (("res", ["--policy", str(tmp_path / "logs" / "res" / "policy.pt")]),
                       ("pid", ["--controller", "pid"])):
        assert main(["eval", *flag, "--manoeuvre", "hover:duration=4", "--episodes", "2",
                     "--out", str(tmp_path / name)]) == 0
        (entry,) = json.loads((tmp_path / name / "eval.json").read_text())["manoeuvres"].values()
        out[name] = entry
    # a tenth of the range on top of the PID: it flies, near the PID
    assert out["res"]["aggregate"]["crash_count"] == 0
    rmse = {k: np.mean([ep["metrics"]["pos_rmse_m"] for ep in v["episodes"]]) for k, v in out.items()}
    assert rmse["res"] < 3 * rmse["pid"] + 0.05


@pytest.mark.slow
def test_default_training_reaches_the_hover_bar(tmp_path):
    """The hover bar: the default `flightrl train` (seed 0, its whole 100k steps; the seeds in
    bench/results/time_to_bar.md reached the bar at 28k-64k) gives a policy.pt with position RMSE
    <= 0.10 m and no crash over 20 episodes from random 1 m / 15 deg offsets, by `flightrl eval`."""
    cfg = tmp_path / "logdir.toml"  # the embedded default, only written under tmp_path
    cfg.write_text(f'[train]\nlogdir = "{tmp_path / "logs"}"\n')
    assert main(["train", "--config", str(cfg), "--steps", "100000", "--no-progress"]) == 0
    policy = tmp_path / "logs" / "quad-hover" / "policy.pt"
    assert main(["eval", "--policy", str(policy), "--manoeuvre", "hover:duration=30",
                 "--episodes", "20", "--init", "pos=1,att=15,vel=0.3,rates=0.3",
                 "--out", str(tmp_path / "eval")]) == 0
    agg = json.loads((tmp_path / "eval" / "eval.json").read_text())["manoeuvres"]["hover"]["aggregate"]
    assert agg["n_episodes"] == 20 and agg["crash_count"] == 0 and agg["success_count"] == 20
    assert agg["metrics"]["pos_rmse_m"]["mean"] <= 0.10, agg["metrics"]["pos_rmse_m"]


# ------------------------------------------------------------------ run names and the run lock
def _spawn(*args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "flightrl.cli", "train", *args, "--no-progress"],
                            stderr=subprocess.PIPE, text=True)


def _wait_for(pred, proc: subprocess.Popen, timeout: float = 300) -> None:
    deadline = time.monotonic() + timeout
    while not pred():
        assert proc.poll() is None, f"the trainer exited early: {proc.stderr.read()}"
        assert time.monotonic() < deadline, "timed out waiting for the trainer"
        time.sleep(0.1)


def _one_error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("flightrl: error: "), err
    return err[0]


@pytest.mark.parametrize("name", ["..", ".", "../up", "a/b", "", "two words"])
def test_a_run_name_is_one_folder_name(tmp_path, capsys, name):
    """`--run ..` used to train into the folder above logs/."""
    cfg = _config(tmp_path, steps=300)
    assert main(["train", "--config", str(cfg), "--run", name, "--no-progress"]) == 2
    assert "train.run must be a folder name" in _one_error_line(capsys)
    assert [p.name for p in tmp_path.iterdir()] == ["fast.toml"]  # nothing written anywhere


def test_a_second_run_on_a_busy_directory_is_refused_naming_the_pid(tmp_path, capsys):
    cfg = tmp_path / "long.toml"
    cfg.write_text(FAST.format(steps=200_000, logdir=tmp_path / "logs").replace(
        "checkpoint_every = 1000", "checkpoint_every = 1000000"))
    short = _config(tmp_path, steps=300)  # the second start, were it let in, would end soon
    run = tmp_path / "logs" / "busy"
    proc = _spawn("--config", str(cfg), "--run", "busy")
    try:
        _wait_for(lambda: (run / "metrics.jsonl").is_file(), proc)
        before = (run / "metrics.jsonl").read_bytes()
        for argv in (["--config", str(short), "--run", "busy"], ["--resume", str(run)]):
            assert main(["train", *argv, "--no-progress"]) == 2
            line = _one_error_line(capsys)
            assert f"run directory {run} is in use by another flightrl process (pid {proc.pid}" in line
        assert (run / "metrics.jsonl").read_bytes().startswith(before)  # only the live run wrote
        assert (run / "lock").read_text().split()[0] == str(proc.pid)
    finally:
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=300)
    assert proc.returncode == 130, err
    assert not (run / "lock").exists()


def test_the_lock_of_a_dead_process_is_taken_over(tmp_path, capsys):
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    run = tmp_path / "logs" / "stale"
    run.mkdir(parents=True)
    (run / "lock").write_text(f"{dead.pid} {socket.gethostname()}\n")
    cfg = _config(tmp_path, steps=300)
    assert main(["train", "--config", str(cfg), "--run", "stale", "--no-progress"]) == 0
    assert f"took over the lock of pid {dead.pid}, which is no longer running" in capsys.readouterr().err
    assert not (run / "lock").exists()


# --------------------------------------------------------------------- checkpoints on --resume
@pytest.fixture(scope="module")
def finished_run(tmp_path_factory) -> Path:
    base = tmp_path_factory.mktemp("finished")
    assert main(["train", "--config", str(_config(base, steps=1000)), "--run", "f", "--no-progress"]) == 0
    return base / "logs" / "f"


def _copy_run(run: Path, dest: Path, steps: int) -> Path:
    shutil.copytree(run, dest)
    cfg = dest / "config.toml"
    cfg.write_text(re.sub(r"(?m)^steps = \d+$", f"steps = {steps}", cfg.read_text(), count=1))
    return dest


def _first(d: dict) -> str:
    return next(iter(d))


def _nan_first(d: dict) -> None:
    k = _first(d)
    d[k] = d[k].clone()
    d[k].view(-1)[0] = float("nan")


def test_a_new_run_is_refused_where_a_run_has_a_checkpoint_and_a_resume_needs_its_config(
        finished_run, tmp_path, capsys):
    run = _copy_run(finished_run, tmp_path / "logs" / "f", steps=1000)
    before = {p.name: p.read_bytes() for p in (run / "checkpoints").iterdir()}
    assert main(["train", "--config", str(_config(tmp_path)), "--run", "f", "--no-progress"]) == 2
    assert f"run directory {run} already has a checkpoint: use --resume {run}" in _one_error_line(capsys)
    assert {p.name: p.read_bytes() for p in (run / "checkpoints").iterdir()} == before
    (run / "config.toml").unlink()
    assert main(["train", "--resume", str(run), "--no-progress"]) == 2
    assert "no config.toml in that run directory" in _one_error_line(capsys)
    assert {p.name: p.read_bytes() for p in (run / "checkpoints").iterdir()} == before


CKPT_EDITS = {  # name -> (edit of the checkpoint dict, words of the refusal)
    "actor-shape": (lambda c: c["agent"]["actor"].__setitem__(
        _first(c["agent"]["actor"]), torch.zeros(5, 7)), "has shape (5, 7), the run's config gives"),
    "critic-nan": (lambda c: _nan_first(c["agent"]["critic"]), "non-finite"),
    "target-inf": (lambda c: c["agent"]["actor_target"].__setitem__(
        _first(c["agent"]["actor_target"]),
        torch.full_like(c["agent"]["actor_target"][_first(c["agent"]["actor_target"])], float("inf"))),
        "non-finite"),
    "adam-moment-shape": (lambda c: next(iter(c["agent"]["critic_opt"]["state"].values())).__setitem__(
        "exp_avg", torch.zeros(3)), "critic_opt.state"),
    "negative-step": (lambda c: c.__setitem__("step", -5), "step = -5"),
    "fractional-episodes": (lambda c: c.__setitem__("episodes", 2.5), "episodes = 2.5"),
    "negative-updates": (lambda c: c["agent"].__setitem__("n_updates", -1), "n_updates = -1"),
    "buffer-outside": (lambda c: c.__setitem__("buffer_file", "../../outside.npz"), "buffer_file"),
    "nan-best": (lambda c: c.__setitem__("best", float("nan")), "best = nan"),
    "bar-text": (lambda c: c.__setitem__("bar", "soon"), "bar = 'soon', not [step, s into training]"),
    "bar-nan-wall": (lambda c: c.__setitem__("bar", [500, float("nan")]), "bar = [500, nan]"),
    "bar-negative-step": (lambda c: c.__setitem__("bar", [-1, 2.0]), "bar step = -1"),
}


@pytest.mark.parametrize("edit", list(CKPT_EDITS))
def test_a_checkpoint_that_does_not_fit_is_refused_before_anything_is_loaded(finished_run, tmp_path,
                                                                            capsys, edit):
    run = _copy_run(finished_run, tmp_path / "run", steps=1300)
    last = run / "checkpoints" / "last.pt"
    ckpt = torch.load(last, weights_only=True)
    if edit == "buffer-outside":  # a real buffer where the path points: it must not be read
        shutil.copy(run / "checkpoints" / ckpt["buffer_file"], tmp_path / "outside.npz")
    change, words = CKPT_EDITS[edit]
    change(ckpt)
    torch.save(ckpt, last)
    before = {p.name: p.read_bytes() for p in (run / "checkpoints").iterdir()}
    metrics = (run / "metrics.jsonl").read_bytes()
    assert main(["train", "--resume", str(run), "--no-progress"]) == 2
    line = _one_error_line(capsys)
    assert str(last) in line and words in line, line
    assert {p.name: p.read_bytes() for p in (run / "checkpoints").iterdir()} == before
    assert (run / "metrics.jsonl").read_bytes() == metrics  # not even a "resume" row
    assert not (run / "lock").exists()


def test_a_warm_start_begins_from_the_other_runs_networks_with_fresh_counters(finished_run, tmp_path):
    """`--init-from RUN_DIR`: a new run whose networks and optimiser moments are the source's
    last checkpoint's, whose buffer and step count start from zero, and which explores with
    that actor from its first step."""
    source = load_checkpoint(finished_run / "checkpoints" / "last.pt")["agent"]
    cfg = _config(tmp_path, steps=400)  # below learning_starts (500): no update changes them
    # policy_last.pt is then the online actor, the one that explores
    cfg.write_text(cfg.read_text().replace("logdir =", "eval_online = true\nlogdir =", 1))
    assert main(["train", "--config", str(cfg), "--run", "w", "--init-from", str(finished_run),
                 "--no-progress"]) == 0
    run = tmp_path / "logs" / "w"
    warm = load_checkpoint(run / "checkpoints" / "last.pt")
    assert warm["step"] == 400 and warm["agent"]["n_updates"] == 0
    for net in ("actor", "critic", "actor_target", "critic_target"):
        for key, value in source[net].items():
            assert torch.equal(warm["agent"][net][key], value), (net, key)
    for opt in ("actor_opt", "critic_opt"):
        for i, state in source[opt]["state"].items():
            assert float(state["step"]) > 0
            assert torch.equal(warm["agent"][opt]["state"][i]["exp_avg"], state["exp_avg"])
    assert f'init_from = "{finished_run}"' in (run / "config.toml").read_text()
    # It explored with the source's actor plus noise (sigma 0.1), not uniformly in [-1, 1].
    buf = np.load(run / "checkpoints" / warm["buffer_file"])
    actor = load_policy(run / "policy_last.pt")  # the source's actor: no update ran
    obs, act = buf["obs"].reshape(-1, buf["obs"].shape[-1]), buf["action"].reshape(-1, 4)
    greedy = np.stack([actor(o) for o in obs])
    assert np.abs(act - greedy).mean() < 0.15  # uniform actions would be ~0.5 away
    # Trained on, the warm-started networks move away from the source's.
    assert main(["train", "--config", str(cfg), "--run", "w2", "--init-from", str(finished_run),
                 "--steps", "800", "--no-progress"]) == 0
    moved = load_checkpoint(tmp_path / "logs" / "w2" / "checkpoints" / "last.pt")["agent"]
    assert moved["n_updates"] > 0
    assert not all(torch.equal(moved["actor"][k], v) for k, v in source["actor"].items())


def test_a_warm_start_with_init_buffer_carries_the_replay_buffer_over(finished_run, tmp_path):
    src = load_checkpoint(finished_run / "checkpoints" / "last.pt")
    cfg = tmp_path / "warm.toml"
    cfg.write_text(FAST.format(steps=10, logdir=tmp_path / "logs").replace(
        "[env]", f'init_from = "{finished_run}"\ninit_buffer = true\n\n[env]'))
    assert main(["train", "--config", str(cfg), "--run", "b", "--no-progress"]) == 0
    warm = load_checkpoint(tmp_path / "logs" / "b" / "checkpoints" / "last.pt")
    assert warm["buffer_capacity"] == src["buffer_capacity"] == 1000  # the source's, not steps
    old = np.load(finished_run / "checkpoints" / src["buffer_file"])
    new = np.load(tmp_path / "logs" / "b" / "checkpoints" / warm["buffer_file"])
    # The source's full ring, then the 10 new transitions (5 rows of 2 envs) written over its oldest.
    pos = int(old["meta"][4])
    kept = [(pos + 5 + i) % 500 for i in range(495)]
    assert np.array_equal(new["obs"][kept], old["obs"][kept])
    assert not np.array_equal(new["obs"][[(pos + i) % 500 for i in range(5)]],
                              old["obs"][[(pos + i) % 500 for i in range(5)]])


def test_a_warm_start_from_networks_of_another_shape_is_refused(finished_run, tmp_path, capsys):
    cfg = tmp_path / "wide.toml"
    cfg.write_text(FAST.format(steps=400, logdir=tmp_path / "logs").replace("[32, 32]", "[16, 16]"))
    assert main(["train", "--config", str(cfg), "--run", "w", "--init-from", str(finished_run),
                 "--no-progress"]) == 2
    line = _one_error_line(capsys)
    assert str(finished_run / "checkpoints" / "last.pt") in line and "shape" in line, line
    assert not (tmp_path / "logs" / "w").exists()  # a refused start leaves no run directory
    assert main(["train", "--config", str(cfg), "--run", "w", "--init-from",
                 str(tmp_path / "missing"), "--no-progress"]) == 2
    assert "no checkpoint at" in _one_error_line(capsys)
    cfg.write_text(FAST.format(steps=400, logdir=tmp_path / "logs").replace(
        "envs = 2", "envs = 4").replace("[env]", f'init_from = "{finished_run}"\ninit_buffer = true\n\n[env]'))
    assert main(["train", "--config", str(cfg), "--run", "w", "--no-progress"]) == 2
    assert "cannot load replay buffer" in _one_error_line(capsys)
    assert not (tmp_path / "logs" / "w").exists()


def test_orphan_replay_buffers_are_removed_when_a_run_resumes(finished_run, tmp_path):
    """A full disk between the buffer write and last.pt leaves a buffer-N.npz last.pt does not
    name; the next start removes it (before its first checkpoint)."""
    run = _copy_run(finished_run, tmp_path / "run", steps=200_000)
    cfg = run / "config.toml"
    cfg.write_text(cfg.read_text().replace("checkpoint_every = 1000", "checkpoint_every = 1000000"))
    ckpt_dir = run / "checkpoints"
    named = load_checkpoint(ckpt_dir / "last.pt")["buffer_file"]
    orphan = ckpt_dir / "buffer-1500.npz"
    shutil.copy(ckpt_dir / named, orphan)
    proc = _spawn("--resume", str(run))
    try:
        _wait_for(lambda: '"kind": "resume"' in (run / "metrics.jsonl").read_text(), proc)
        assert not orphan.exists() and (ckpt_dir / named).is_file()
    finally:
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=300)
    assert proc.returncode == 130, err


# -------------------------------------------------------------- sizes bounded before allocating
def _deep_array(levels: int) -> str:
    return "[train]\nx = " + "[" * levels + "]" * levels + "\n"


BIG_CONFIGS = [  # (body, words of the error): each was accepted and then crashed or hung
    ("[agent]\ncritic_lr = inf\n", "critic_lr must be a finite number"),
    ("[agent]\nactor_lr = inf\n", "actor_lr must be a finite number"),
    ("[agent]\ngradient_steps = 1e9\n", "gradient_steps must be > 0 and <= 1000"),
    ("[agent]\nn_step = 1000000000\n", "n_step must be in 1..1000"),
    ("[agent]\nhidden = [1000000000, 1000000000]\n", "at most 4096 units"),
    ("[agent]\nn_critics = 100000\n", "n_critics must be in 1..64"),
    ("[agent]\nhidden = [4096, 4096, 4096, 4096]\n", "more than 50,000,000"),
    ("[agent]\nbatch_size = 1000000000000\n", "agent.batch_size x agent.gradient_steps x train.envs"),
    ("[agent]\nbatch_size = 100000\ngradient_steps = 100.0\n", "replay samples per iteration"),
    ("[agent]\nlate_batch_size = 1000000000000\n", "agent.batch_size x agent.gradient_steps x train.envs"),
    ("[agent]\nlate_batch_size = -1\n", "late_batch_size and late_batch_from must be >= 0"),
    ("[train]\nenvs = 100000\n", "envs must be in 1..256"),
    ("[train]\ntorch_threads = 100000\n", "torch_threads must be in 1..256"),
    ("[train]\neval_episodes = 1000000000000\n", "eval_episodes must be in 1..10,000"),
    ("[train]\nbuffer_size = 100000000000\nsteps = 10000000000\n", "buffer_size must be <= 1,000,000,000"),
    (_deep_array(100_000), "nested more than 32 levels deep"),
    (_deep_array(40), "nested more than 32 levels deep"),
]


@pytest.fixture
def no_training(monkeypatch):
    """A config that gets as far as the metrics log was accepted: fail instead of training."""
    from flightrl.training.loop import MetricsLog

    def refuse(self, path):
        raise AssertionError("the config was accepted")

    monkeypatch.setattr(MetricsLog, "__init__", refuse)


@pytest.mark.parametrize("body,words", BIG_CONFIGS, ids=[f"{i}" for i in range(len(BIG_CONFIGS))])
def test_sizes_past_their_limits_are_one_line_errors(tmp_path, capsys, no_training, body, words):
    path = tmp_path / "big.toml"
    logdir = f'logdir = "{tmp_path / "logs"}"\n'
    if body.startswith("[train]"):
        path.write_text(body.replace("[train]\n", "[train]\n" + logdir, 1))
    else:
        path.write_text(f"{body}\n[train]\n{logdir}")
    assert main(["train", "--config", str(path), "--run", "big", "--no-progress"]) == 2
    assert words in _one_error_line(capsys)
    assert not (tmp_path / "logs").exists()


def test_a_replay_buffer_that_fits_only_without_its_shared_copy_is_refused(tmp_path):
    """Collection in a worker moves the buffer to shared memory, holding its largest array
    twice for a moment. A buffer that fits, but not with that copy, is refused before it is
    allocated (checked in a child with a 4 GiB address-space limit: a missing check fails
    there with MemoryError instead of costing the machine its memory)."""
    code = f"""
import resource, sys
resource.setrlimit(resource.RLIMIT_AS, (4 << 30, 4 << 30))
from flightrl.cli import main
from flightrl.training.resources import available_memory
n = int(available_memory() / 450)  # 370 B a transition: fits; + 172 B of shared obs copy: not
cfg = {str(tmp_path / 'mem.toml')!r}
open(cfg, "w").write(f'[train]\\nbuffer_size = {{n}}\\nsteps = {{n}}\\nlogdir = "{tmp_path / 'logs'}"\\n')
sys.exit(main(["train", "--config", cfg, "--no-progress"]))
"""
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2, proc.stderr
    line = proc.stderr.strip().splitlines()[-1]
    assert "train.buffer_size: a replay buffer of" in line and "while it moves to shared memory" in line, line
    assert not (tmp_path / "logs").exists()


def test_a_cap_on_the_value_below_the_most_a_return_can_be_is_refused(tmp_path, capsys):
    """The default caps the bootstrapped value at alive / (1 - gamma) = 100; a config that
    raises gamma (or alive) without raising the cap would bias every target: refused."""
    cfg = tmp_path / "gamma.toml"
    cfg.write_text(f'[train]\nlogdir = "{tmp_path / "logs"}"\n[agent]\ngamma = 0.995\n')
    assert main(["train", "--config", str(cfg), "--no-progress"]) == 2
    line = _one_error_line(capsys)
    assert "agent.q_max (100) is below the most a return can be" in line and "= 200" in line, line
    assert not (tmp_path / "logs").exists()


# ------------------------------------------------------------------------------- quiet exits
def _spawn_until_the_run_line(cfg: Path, run: str) -> tuple[subprocess.Popen, list[str]]:
    """`flightrl train` in a child, read up to its "run ..." line (the collector starts next)."""
    proc = _spawn("--config", str(cfg), "--run", run)
    lines: list[str] = []
    for line in proc.stderr:
        lines.append(line)
        if line.startswith("run "):
            break
    return proc, lines


def test_a_double_ctrl_c_during_start_up_exits_quietly(tmp_path):
    """Two SIGINTs 50 ms apart while the collector starts (just after the "run ..." line):
    the second used to land in an exit handler and print a KeyboardInterrupt traceback."""
    cfg = _config(tmp_path, steps=200_000)
    for attempt in range(3):
        proc, lines = _spawn_until_the_run_line(cfg, f"cc{attempt}")
        proc.send_signal(signal.SIGINT)
        time.sleep(0.05)
        proc.send_signal(signal.SIGINT)
        _, rest = proc.communicate(timeout=120)
        err = "".join(lines) + rest
        assert proc.returncode == 130, err
        assert "Traceback" not in err and "Exception ignored" not in err, err


def test_a_ctrl_c_during_start_up_stops_the_run_at_its_first_step(tmp_path):
    """A SIGINT while the collector is forked used to raise KeyboardInterrupt inside the fork's
    handlers, where Python swallows it ("Exception ignored in ... _releaseLock"): the run went
    on training. The loop's handler is in from the start: the run stops before its first
    iteration, with a final checkpoint, and no evaluation."""
    cfg = _config(tmp_path, steps=200_000)
    for attempt in range(3):
        run = tmp_path / "logs" / f"s{attempt}"
        proc, lines = _spawn_until_the_run_line(cfg, run.name)
        proc.send_signal(signal.SIGINT)
        _, rest = proc.communicate(timeout=120)
        err = "".join(lines) + rest
        assert proc.returncode == 130, err
        assert "stopped at step 0 " in err and "Exception ignored" not in err, err
        assert load_checkpoint(run / "checkpoints" / "last.pt")["step"] == 0
        assert not (run / "policy.pt").exists()

# ---------------------------------------------------------------------- Rerun server options
def test_rerun_serve_gets_the_port_bind_and_web_options(tmp_path, monkeypatch):
    """`train --rerun serve --port P --bind ADDR --web` hands them to the Rerun sink (the
    training-time recordings used to be served on the defaults whatever the flags said)."""
    import flightrl.viz.rerun as rerun

    seen = {}

    class Sink:
        def __init__(self, mode, **options):
            seen.update(options, mode=mode)

        def log_episode(self, log, name):
            seen.setdefault("episodes", []).append(name)

        def log_event(self, *args, **kwargs):
            pass

        def close(self):
            pass

    monkeypatch.setattr(rerun, "RerunSink", Sink)
    cfg = _config(tmp_path, steps=300)
    assert main(["train", "--config", str(cfg), "--run", "rs", "--rerun", "serve", "--port", "0",
                 "--bind", "0.0.0.0", "--web", "--no-progress"]) == 0
    assert (seen["mode"], seen["grpc_port"], seen["bind"], seen["web"]) == ("serve", 0, "0.0.0.0", True)
    assert seen["episodes"] == ["eval-step00000300"]

# ------------------------------------------------------------------------- config `extends`
def test_a_config_extends_a_base_as_if_it_were_the_full_copy(tmp_path):
    (tmp_path / "sub").mkdir()
    (tmp_path / "base.toml").write_text('[train]\nrun = "base"\nsteps = 5000\n[env]\naircraft = "rc-heli"\n'
                                        '[env.reward]\natt = 2.0\nrate = 0.02\n[agent]\nhidden = [32, 32]\n')
    (tmp_path / "sub" / "child.toml").write_text('extends = "../base.toml"\n[train]\nrun = "child"\n'
                                                 '[env.reward]\natt = 4.0\n[agent]\nhidden = [16]\n')
    (tmp_path / "full.toml").write_text('[train]\nrun = "child"\nsteps = 5000\n[env]\naircraft = "rc-heli"\n'
                                        '[env.reward]\natt = 4.0\nrate = 0.02\n[agent]\nhidden = [16]\n')
    assert resolve_config(str(tmp_path / "sub" / "child.toml")) == resolve_config(str(tmp_path / "full.toml"))


@pytest.mark.parametrize("files,words", [
    ({"a.toml": 'extends = "b.toml"\n', "b.toml": 'extends = "a.toml"\n'}, "makes a cycle"),
    ({"a.toml": 'extends = "a.toml"\n'}, "makes a cycle"),
    ({f"c{i}.toml": f'extends = "c{i + 1}.toml"\n' for i in range(12)} | {"c12.toml": ""},
     "extends chain longer than 8 files"),
    ({"a.toml": 'extends = "missing.toml"\n'}, "extends 'missing.toml': config file not found"),
    ({"a.toml": "extends = 3\n"}, "extends must be the path of a config file"),
])
def test_bad_extends_chains_are_one_line_errors(tmp_path, capsys, files, words):
    for name, text in files.items():
        (tmp_path / name).write_text(text)
    first = next(iter(files))
    assert main(["train", "--config", str(tmp_path / first), "--no-progress"]) == 2
    assert words in _one_error_line(capsys)


CONFIGS = Path(__file__).resolve().parent.parent / "configs"


@pytest.mark.parametrize("path", sorted(CONFIGS.glob("experiments/*.toml")), ids=lambda p: p.stem)
def test_every_experiment_config_resolves(path):
    cfg = resolve_config(str(path))
    assert cfg.train.run  # each names its own run (none inherits its base's run directory)
    if "extends" in path.read_text():
        assert cfg.train.run == path.stem


# The settings the embedded default has moved on since the shipped policies were trained, each
# with a value that is none of theirs (a flag flips): every shipped config pins them, so a new
# default never changes the recipe of a shipped policy.
MOVED_DEFAULTS = {"train": {"average_rounds": 3, "eval_online": None},
                  "env": {"sim_hz": 333.0},
                  "agent": {"trim_anchor": None, "critic_norm_layers": 2, "q_max": 1234.0}}


@pytest.mark.parametrize("path", sorted(p for p in CONFIGS.glob("*.toml") if p.stem != "sweep-hover"),
                         ids=lambda p: p.stem)
def test_shipped_configs_do_not_follow_the_default_where_it_moved(path):
    import dataclasses

    from flightrl.training.offpolicy import DEFAULT_CONFIG

    def moved_table(table: str, values: dict):
        now = getattr(DEFAULT_CONFIG, table)
        return dataclasses.replace(now, **{k: (not getattr(now, k)) if v is None else v
                                           for k, v in values.items()})

    moved = dataclasses.replace(DEFAULT_CONFIG, **{t: moved_table(t, v) for t, v in MOVED_DEFAULTS.items()})
    for table, values in MOVED_DEFAULTS.items():  # every moved value differs from the default's
        for key in values:
            assert getattr(getattr(moved, table), key) != getattr(getattr(DEFAULT_CONFIG, table), key)
    here, there = resolve_config(str(path)), resolve_config(str(path), base=moved)
    for table, values in MOVED_DEFAULTS.items():
        for key in values:
            assert getattr(getattr(here, table), key) == getattr(getattr(there, table), key), (
                f"{path.name}: {table}.{key} follows the embedded default; pin it")
