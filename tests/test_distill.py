"""`flightrl distill`: DAgger from a teacher policy into one network, on the real JSBSim."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
import torch

from flightrl.agents.networks import make_actor
from flightrl.agents.policy_file import load_policy
from flightrl.envs.flight_env import FlightEnv
from flightrl.evaluation.agent import resolve_agent
from flightrl.training.distill import MAX_SAMPLES, DistillConfig, _Labelling, distill

TEACHER = "policies/quad-hover.pt"


def test_labels_are_the_teachers_actions_and_the_flown_ones_carry_the_noise():
    teacher = lambda obs: np.full(4, 0.25)  # noqa: E731
    student = lambda obs: np.full(4, -0.5)  # noqa: E731
    flyer = _Labelling(teacher, student, noise=0.3, rng=np.random.default_rng(0))
    flown = np.array([flyer(np.zeros(3)) for _ in range(200)])
    np.testing.assert_array_equal(np.stack(flyer.labels), np.full((200, 4), 0.25, np.float32))
    assert abs(flown.mean() + 0.5) < 0.05 and 0.25 < flown.std() < 0.35  # the student's, noisy
    by_teacher = _Labelling(teacher, None, noise=0.0, rng=np.random.default_rng(0))
    np.testing.assert_array_equal(by_teacher(np.zeros(3)), np.full(4, 0.25))


def test_distill_fits_the_teacher_and_writes_a_policy_eval_can_fly(tmp_path):
    cfg = DistillConfig(teacher=TEACHER, manoeuvre="hover:duration=3", run="hover-student",
                        logdir=str(tmp_path), rounds=3, episodes=2, hidden=(64, 64), epochs=40,
                        batch_size=128)
    out = distill(cfg, progress=False)
    run = tmp_path / "hover-student"
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert [r["flown_by"] for r in rows] == ["teacher", "student", "student"]
    assert rows[0]["success_rate"] == 1.0  # the teacher flies round 0
    assert rows[0]["samples"] < rows[1]["samples"] < rows[2]["samples"]  # aggregated
    assert out["policy"] == str(run / "policy.pt")

    student = load_policy(run / "policy.pt")
    teacher = resolve_agent(TEACHER)
    env = FlightEnv(aircraft="quadrotor", manoeuvre="hover:duration=3", **teacher.env_settings())
    assert student.extra["obs_layout"] == [list(x) for x in env.obs_layout]
    assert student.extra["env"]["action_scale"] == teacher.env_settings()["action_scale"]
    # On states the teacher flies through (fresh seeds), the student acts much as it does,
    # and far closer than the same network untrained.
    obs, _ = env.reset(seed=123)
    seen = []
    for _ in range(150):
        seen.append(obs)
        obs, *_ = env.step(teacher.source(obs))
    env.close()
    seen = np.stack(seen)
    want = teacher.source(seen)
    torch.manual_seed(1)
    fresh = make_actor(seen.shape[1], 4, (64, 64), "relu")
    with torch.no_grad():
        untrained = fresh(torch.as_tensor(seen)).numpy()
    err, err0 = np.mean((student(seen) - want) ** 2), np.mean((untrained - want) ** 2)
    assert err < 0.2 * err0, (err, err0)

    # `flightrl eval` flies the student file as it flies any policy file.
    done = subprocess.run([sys.executable, "-m", "flightrl.cli", "eval", "--policy",
                           str(run / "policy.pt"), "--manoeuvre", "hover:duration=2",
                           "--episodes", "1", "--out", str(tmp_path / "eval")],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    result = json.loads((tmp_path / "eval" / "eval.json").read_text())
    assert result["agent"]["name"] == str(run / "policy.pt")


def test_sizes_are_bounded_before_anything_flies(tmp_path):
    with pytest.raises(ValueError, match="MAX_SAMPLES"):
        distill(DistillConfig(teacher=TEACHER, manoeuvre="hover:duration=3000", rounds=100,
                              episodes=1000, logdir=str(tmp_path)), progress=False)
    assert not (tmp_path / "distill").exists()
    for bad, key in [({"rounds": 0}, "rounds"), ({"episodes": 10**9}, "episodes"),
                     ({"hidden": (10**6,)}, "hidden"), ({"noise": float("nan")}, "noise"),
                     ({"run": "../x"}, "run")]:
        with pytest.raises(ValueError, match=key):
            DistillConfig(teacher=TEACHER, manoeuvre="hover", **bad)
    assert MAX_SAMPLES <= 10_000_000


def test_cli_bad_input_is_one_line_exit_2(tmp_path):
    done = subprocess.run([sys.executable, "-m", "flightrl.cli", "distill", "--teacher",
                           str(tmp_path / "none.pt"), "--manoeuvre", "hover"],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 2
    assert done.stderr.strip().count("\n") == 0 and "no such policy file" in done.stderr
