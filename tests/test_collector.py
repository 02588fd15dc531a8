"""flightrl.training.collector: collecting in a worker process changes nothing but the speed."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from flightrl.agents.ddpg import DDPG, preset
from flightrl.cli import main
from flightrl.envs.flight_env import EnvConfig, FlightEnv
from flightrl.training.collector import Collector, CollectorError
from flightrl.training.offpolicy import load_checkpoint

# A ring of 600 transitions filled 3 times over: the worker overwrites rows while the learner
# samples. OU noise, so the worker's noise state must come back for the checkpoint too.
CONFIG = """
[train]
steps = 1800
envs = 2
env_workers = {workers}
buffer_size = 600
eval_every = 100000
checkpoint_every = 900
log_every = 300
logdir = "{logdir}"

[env]
manoeuvre = "hover:duration=1"

[agent]
hidden = [16, 16]
learning_starts = 300
batch_size = 32
noise = "ou"
"""


def _train(tmp_path: Path, workers: int) -> Path:
    cfg = tmp_path / f"w{workers}.toml"
    cfg.write_text(CONFIG.format(workers=workers, logdir=tmp_path / "logs"))
    assert main(["train", "--config", str(cfg), "--run", f"w{workers}", "--no-progress"]) == 0
    return tmp_path / "logs" / f"w{workers}"


def _same(a, b) -> bool:
    if isinstance(a, torch.Tensor):
        return torch.equal(a, b)
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    return a == b


@pytest.mark.parametrize("workers", [1, 2])
def test_collecting_in_a_worker_gives_the_same_run_bit_for_bit(tmp_path, workers):
    """env_workers = 1: the collector process steps the envs; 2: it starts two env workers
    of its own (was: "daemonic processes are not allowed to have children")."""
    here, worker = _train(tmp_path, 0), _train(tmp_path, workers)
    a, b = (load_checkpoint(r / "checkpoints" / "last.pt") for r in (here, worker))
    assert a["step"] == b["step"] == 1800 and a["episodes"] == b["episodes"] > 0
    for key in a["agent"]:  # networks, optimisers, the exploration generator and OU state
        assert _same(a["agent"][key], b["agent"][key]), key
    buffers = [np.load(r / "checkpoints" / c["buffer_file"]) for r, c in ((here, a), (worker, b))]
    assert all(np.array_equal(buffers[0][k], buffers[1][k]) for k in buffers[0].files)

    def rows(run):
        out = []
        for line in (run / "metrics.jsonl").read_text().splitlines():
            r = json.loads(line)
            if r["kind"] == "train":
                out.append({k: v for k, v in r.items() if k not in ("time", "sps")})
        return out

    assert rows(here) == rows(worker) and "reward_pos" in rows(worker)[-1]


def _env_fns(n=2, fail=False):
    def make():
        if fail:
            raise RuntimeError("no such aircraft here")
        return FlightEnv(config=EnvConfig(episode_s=0.5))

    return [make] * n


def test_a_collector_whose_envs_fail_to_build_names_the_error():
    agent = DDPG(FlightEnv().observation_space.shape[0], 4, preset("td3", hidden=(8,)))
    buffer = agent.make_buffer(100, n_envs=2)
    with pytest.raises(CollectorError, match="no such aircraft here"):
        Collector(_env_fns(fail=True), agent, buffer, env_workers=1)


def test_prioritised_replay_collects_in_this_process():
    obs_dim = FlightEnv().observation_space.shape[0]
    agent = DDPG(obs_dim, 4, preset("td3", hidden=(8,), prioritized=True, learning_starts=0))
    buffer = agent.make_buffer(100, n_envs=2)
    collector = Collector(_env_fns(), agent, buffer, env_workers=1)
    try:
        assert not collector.in_worker
        collector.reset([1, 2])
        for step in range(0, 20, 2):
            collector.start(step)
            collector.finish()
        assert len(buffer) == 20 and buffer.tree.total > 0
    finally:
        collector.close()


def test_the_worker_explores_with_the_actor_published_at_start():
    obs_dim = FlightEnv().observation_space.shape[0]
    agent = DDPG(obs_dim, 4, preset("td3", hidden=(8,), learning_starts=0, sigma_init=0.0,
                                    sigma_final=0.0))
    buffer = agent.make_buffer(100, n_envs=2)
    collector = Collector(_env_fns(), agent, buffer, env_workers=1)
    try:
        collector.reset([1, 2])
        collector.start(0)
        collector.finish()
        with torch.no_grad():  # a constant actor: action = tanh(bias) whatever the observation
            for p in agent.actor.parameters():
                p.zero_()
            agent.actor[-2].bias.fill_(0.5)
        collector.start(2)
        collector.finish()
        np.testing.assert_allclose(buffer.action[1], np.tanh(0.5), rtol=1e-6)
        assert not np.allclose(buffer.action[0], np.tanh(0.5))
    finally:
        collector.close()


def test_a_killed_trainer_leaves_its_collector_quiet(tmp_path):
    """SIGKILL to the trainer alone: its collector finds the pipe gone (EOF, or a reset
    connection mid-request) and exits without a word (it used to print a BrokenPipeError
    traceback while trying to report the ConnectionResetError to the dead trainer)."""
    cfg = tmp_path / "long.toml"
    cfg.write_text(CONFIG.format(workers=1, logdir=tmp_path / "logs").replace("steps = 1800", "steps = 10000000"))
    for attempt in range(2):
        metrics = tmp_path / "logs" / f"k{attempt}" / "metrics.jsonl"
        proc = subprocess.Popen([sys.executable, "-m", "flightrl.cli", "train", "--config", str(cfg),
                                 "--run", f"k{attempt}", "--no-progress"],
                                stderr=subprocess.PIPE, text=True, start_new_session=True)
        deadline = time.monotonic() + 120
        while not (metrics.exists() and metrics.read_text().count('"train"') >= 2):
            assert proc.poll() is None and time.monotonic() < deadline, proc.stderr.read()
            time.sleep(0.1)
        os.kill(proc.pid, signal.SIGKILL)
        _, err = proc.communicate(timeout=60)  # EOF once the collector, too, has exited
        assert "Traceback" not in err and "Error" not in err, err
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:  # the collector is gone too (reaped by init)
            try:
                os.killpg(proc.pid, 0)
            except ProcessLookupError:
                break
            time.sleep(0.1)
        else:
            raise AssertionError("the collector outlived its killed trainer")
