"""flightrl.training.vector: the same transitions whatever the number of worker processes."""

from __future__ import annotations

import numpy as np
import pytest

from flightrl.envs.flight_env import EnvConfig, FlightEnv
from flightrl.training.vector import WorkerVectorEnv


def _fns(n):
    cfg = EnvConfig(episode_s=0.3)  # short episodes: autoresets happen within the test
    return [lambda: FlightEnv(config=cfg) for _ in range(n)]


def _run(workers, n_envs=3, steps=40):
    envs = WorkerVectorEnv(_fns(n_envs), workers=workers)
    try:
        obs, _ = envs.reset(seed=[11, 12, 13][:n_envs])
        rng = np.random.default_rng(0)
        out = [obs]
        finals = 0
        for _ in range(steps):
            obs, rew, term, trunc, infos = envs.step(rng.uniform(-1, 1, (n_envs, 4)))
            done = term | trunc
            for i in np.flatnonzero(done):
                out.append(infos["final_obs"][i])
                finals += 1
            out += [obs, rew, term, trunc]
            if "reward_terms" in infos:  # absent when every env just reset (same-step autoreset)
                out += [infos["reward_terms"]["pos"], infos["_reward_terms"]]
        assert envs.call("set_init_scale", 0.5) == (None,) * n_envs
        return out, finals
    finally:
        envs.close()


def test_workers_do_not_change_a_single_bit():
    ref, finals = _run(0)
    assert finals >= 3  # the episodes really ended and autoreset inside the window
    for workers in (1, 2, 3):
        got, _ = _run(workers)
        assert len(got) == len(ref)
        assert all(np.asarray(a).tobytes() == np.asarray(b).tobytes() for a, b in zip(ref, got, strict=True))


@pytest.mark.parametrize("workers", [0, 1])
def test_info_keys_keeps_only_those_infos_and_their_masks(workers):
    keys = ("final_obs", "reward_terms")
    envs = WorkerVectorEnv(_fns(2), workers=workers, info_keys=keys)
    full = WorkerVectorEnv(_fns(2), workers=workers)
    try:
        for e in (envs, full):
            e.reset(seed=[1, 2])
        seen = set()
        for _ in range(40):
            action = np.zeros((2, 4))
            *out, infos = envs.step(action)
            *ref_out, ref = full.step(action)
            assert all(np.array_equal(a, b) for a, b in zip(out, ref_out, strict=True))
            assert {k.lstrip("_") for k in infos} <= set(keys)
            assert {k: v for k, v in ref.items() if k.lstrip("_") in keys}.keys() == infos.keys()
            seen |= infos.keys()
        assert {"final_obs", "_final_obs", "reward_terms"} <= seen and len(set(ref) - seen) > 0
    finally:
        envs.close()
        full.close()


def test_a_failing_env_call_raises_with_the_worker_traceback():
    envs = WorkerVectorEnv(_fns(2), workers=1)
    try:
        envs.reset(seed=[0, 1])
        with pytest.raises(RuntimeError, match="no_such_method"):
            envs.call("no_such_method")
    finally:
        envs.close()
    with pytest.raises(ValueError, match="workers"):
        WorkerVectorEnv(_fns(1), workers=-1)


def test_an_env_that_fails_to_build_is_reported():
    def broken():
        raise ValueError("unknown aircraft 'zeppelin'")

    with pytest.raises(RuntimeError, match="zeppelin"):
        WorkerVectorEnv([broken], workers=1)


def test_workers_exit_when_the_trainer_is_killed():
    """A SIGKILLed trainer must not leave its env workers behind (they once waited forever: each
    held an inherited copy of its own pipe's trainer end, so it never saw EOF)."""
    import os
    import signal
    import subprocess
    import sys
    import time

    code = (
        "import sys, time\n"
        "from flightrl.envs.flight_env import FlightEnv\n"
        "from flightrl.training.vector import WorkerVectorEnv\n"
        "envs = WorkerVectorEnv([FlightEnv] * 3, workers=2)\n"
        "print(*[p.pid for p in envs._procs], flush=True)\n"
        "time.sleep(600)\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    pids = [int(x) for x in proc.stdout.readline().split()]
    assert len(pids) == 2
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()

    def alive(pid):
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return False
        with open(f"/proc/{pid}/stat") as f:  # a zombie waiting for init to reap it is gone too
            return f.read().split(") ")[1][0] != "Z"

    deadline = time.monotonic() + 20
    while any(alive(p) for p in pids) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not any(alive(p) for p in pids)
