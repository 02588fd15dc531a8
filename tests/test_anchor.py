"""The trim anchor: an anchored actor commands exactly hover on a still reference, its gradients
are autograd's, it trains, warm-starts from a plain run, and its policy files load and export."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from flightrl import atomic
from flightrl.agents import export as ex
from flightrl.agents.anchor import anchor_spec, anchor_vectors
from flightrl.agents.networks import AnchoredActor, backward, forward_saving, make_actor
from flightrl.agents.policy_file import load_policy
from flightrl.cli import main
from flightrl.envs.flight_env import EnvConfig, FlightEnv

ROOT = Path(__file__).resolve().parents[1]

RUN = """
[train]
steps = {steps}
envs = 2
eval_every = {steps}
eval_episodes = 1
checkpoint_every = {steps}
log_every = 200
logdir = "{logdir}"

[env]
manoeuvre = "hover:duration=2"
fine_scale = 0.05

[agent]
hidden = [32, 32]
learning_starts = 200
batch_size = 64
trim_anchor = {anchor}
"""


def _env(**kw) -> FlightEnv:
    return FlightEnv(config=EnvConfig(manoeuvre="figure-eight", **kw))


def _still(obs: np.ndarray, spec: dict) -> np.ndarray:
    mask, fill = anchor_vectors(spec, obs.shape[-1])
    return obs * mask + fill


def test_the_anchor_zeroes_every_error_block_and_keeps_the_attitude():
    env = _env(fine_scale=0.05, att_fine_scale=0.03, pos_integral=0.5, lookahead_att=True,
               action_history=2)
    try:
        obs, _ = env.reset(seed=3)
        for _ in range(20):  # off the reference: every block nonzero
            obs, *_ = env.step(env.action_space.sample())
        layout = {name: (s, e) for name, s, e in env.obs_layout}
        still = _still(obs, anchor_spec(env.obs_layout))
    finally:
        env.close()
    for name in ("pos_error", "vel_error", "lookahead", "rate_error", "prev_action", "action_history",
                 "pos_integral", "pos_fine", "att_fine"):
        s, e = layout[name]
        assert np.any(obs[s:e] != 0) and np.all(still[s:e] == 0), name
    identity = np.array([1, 0, 0, 0, 1, 0], np.float32)
    for name in ("att_error_6d", "att_lookahead"):
        s, e = layout[name]
        assert not np.allclose(obs[s:e], np.tile(identity, (e - s) // 6))
        assert np.array_equal(still[s:e], np.tile(identity, (e - s) // 6)), name
    s, e = layout["attitude"]
    assert np.array_equal(still[s:e], obs[s:e])
    with pytest.raises(ValueError, match="no still-reference value for observation block 'wind'"):
        anchor_spec([("pos_error", 0, 3), ("wind", 3, 6)])
    with pytest.raises(ValueError, match="outside the 6 observations"):
        anchor_vectors({"zero": [[0, 9]], "one": []}, 6)


def test_an_anchored_actor_outputs_hover_exactly_on_a_still_reference_and_differs_elsewhere():
    env = _env(fine_scale=0.05)
    try:
        obs = np.stack([env.reset(seed=s)[0] for s in range(8)])
        spec = anchor_spec(env.obs_layout)
    finally:
        env.close()
    torch.manual_seed(0)
    actor = make_actor(obs.shape[1], 4, (32, 32), "relu", spec)
    plain = make_actor(obs.shape[1], 4, (32, 32), "relu")
    plain.load_state_dict(actor.state_dict())  # the same parameters, the same state dict keys
    with torch.no_grad():
        still = actor(torch.from_numpy(_still(obs, spec)))
        moving = actor(torch.from_numpy(obs))
        unanchored = plain(torch.from_numpy(_still(obs, spec)))
    assert torch.count_nonzero(still) == 0
    assert torch.all(moving.abs().amax(1) > 1e-3)
    assert torch.all(unanchored.abs().amax(1) > 1e-3)  # a plain actor is not at hover there


def test_anchored_actor_gradients_match_autograd():
    torch.manual_seed(2)
    spec = {"zero": [[0, 3], [5, 11]], "one": [5, 9]}
    actor = make_actor(12, 3, (16, 8), "tanh", spec)
    x, grad_out = torch.randn(32, 12), torch.randn(32, 3)
    xg = x.clone().requires_grad_(True)
    ref = torch.autograd.grad(actor(xg), [*actor.parameters(), xg], grad_out)
    out, tape = forward_saving(actor, x)
    grads, grad_x = backward(actor, tape, grad_out, input_grad=True)
    torch.testing.assert_close(out, actor(x))
    for mine, theirs in zip([*grads, grad_x], ref, strict=True):
        torch.testing.assert_close(mine, theirs, rtol=1e-5, atol=1e-6)


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> Path:
    """A plain run of 400 steps, then an anchored one warm-started from it (300 more)."""
    tmp = tmp_path_factory.mktemp("anchor")
    for name, steps, anchor in (("plain", 400, "false"), ("anchored", 300, "true")):
        cfg = tmp / f"{name}.toml"
        cfg.write_text(RUN.format(steps=steps, logdir=tmp / "logs", anchor=anchor))
        extra = ["--init-from", str(tmp / "logs" / "plain")] if name == "anchored" else []
        assert main(["train", "--config", str(cfg), "--run", name, "--no-progress", *extra]) == 0
    return tmp / "logs"


def test_an_anchored_run_trains_and_its_policy_file_flies_hover_on_the_reference(runs):
    policy = load_policy(runs / "anchored" / "policy.pt")
    assert isinstance(policy.module, AnchoredActor)
    env = FlightEnv(config=EnvConfig(manoeuvre="hover:duration=2", fine_scale=0.05))
    try:
        spec = anchor_spec(env.obs_layout)
        assert policy.spec["anchor"] == spec
        obs, _ = env.reset(seed=0)
        assert np.count_nonzero(policy(_still(obs, spec))) == 0
        assert np.abs(policy(obs)).max() > 1e-4
    finally:
        env.close()
    # Warm-started from the plain run's networks, then trained: the weights moved.
    plain = load_policy(runs / "plain" / "policy_last.pt")
    assert not isinstance(plain.module, AnchoredActor) and "anchor" not in plain.spec
    moved = policy.module.state_dict()
    assert moved.keys() == plain.module.state_dict().keys()
    assert not all(torch.equal(moved[k], v) for k, v in plain.module.state_dict().items())


def test_a_shipped_plain_policy_still_loads_and_a_bad_anchor_is_refused(tmp_path):
    shipped = load_policy(ROOT / "policies" / "quad-hover.pt")
    assert type(shipped.module) is torch.nn.Sequential
    data = torch.load(ROOT / "policies" / "quad-hover.pt", weights_only=True)
    data["spec"]["anchor"] = {"zero": [[0, 999]], "one": []}
    atomic.torch_save(data, tmp_path / "bad.pt")
    with pytest.raises(ValueError, match="bad.pt: malformed policy file.*outside the"):
        load_policy(tmp_path / "bad.pt")


@pytest.mark.parametrize("fmt", ex.FORMATS)
def test_an_anchored_policy_exports_and_matches_torch(runs, tmp_path, fmt):
    if fmt == "c" and ex.find_c_compiler() is None:
        pytest.skip("no C compiler")
    policy = ex.read_policy(runs / "anchored" / "policy.pt")
    env = FlightEnv(config=EnvConfig(manoeuvre="hover:duration=2", fine_scale=0.05))
    try:
        obs = np.stack([env.reset(seed=s)[0] for s in range(50)])
        spec = anchor_spec(env.obs_layout)
    finally:
        env.close()
    sets = [ex.ParitySet("starts", obs), ex.ParitySet("still", _still(obs, spec))]
    result = ex.export(policy, fmt, tmp_path, "anchored", sets)
    assert all(r["passed"] for r in result.parity.values()), result.parity
    assert "z(anchor(obs))" in result.info["network"]["formula"]
    run = ex.runner(fmt, result.model)
    try:
        assert np.abs(run(_still(obs, spec))).max() < 1e-6  # hover on the reference, exported too
    finally:
        if hasattr(run, "cleanup"):
            run.cleanup()


def test_a_policy_file_warm_starts_the_actor_alone_and_actor_starts_holds_it(runs, tmp_path, capsys):
    """`init_from` a policy file: the actor (anchored here) starts as the file's, fresh critics
    learn from the first updates, and before `agent.actor_starts` the actor does not move."""
    source = runs / "plain" / "policy_last.pt"
    cfg = tmp_path / "c.toml"
    cfg.write_text(RUN.format(steps=400, logdir=tmp_path / "logs", anchor="true")
                   + "actor_starts = 100000\n")
    assert main(["train", "--config", str(cfg), "--run", "held", "--init-from", str(source),
                 "--no-progress"]) == 0
    assert "warm start: the actor of" in capsys.readouterr().err
    ckpt = torch.load(tmp_path / "logs" / "held" / "checkpoints" / "last.pt", weights_only=True)
    agent = ckpt["agent"]
    assert agent["n_updates"] > 0  # the critics learned ...
    plain = load_policy(source).module.state_dict()
    for net in ("actor", "actor_target"):  # ... and the actor stayed the file's
        assert all(torch.equal(agent[net][k], v) for k, v in plain.items()), net
    theirs = torch.load(runs / "plain" / "checkpoints" / "last.pt", weights_only=True)["agent"]
    assert not any(torch.equal(agent["critic"][k], v) for k, v in theirs["critic"].items())
    # The replay buffer cannot come from a policy file; another network shape is refused.
    cfg.write_text(cfg.read_text().replace(
        "[env]", f'init_from = "{source}"\ninit_buffer = true\n\n[env]'))
    assert main(["train", "--config", str(cfg), "--run", "nobuf", "--no-progress"]) == 2
    assert "is a policy file" in capsys.readouterr().err
    cfg.write_text(RUN.format(steps=400, logdir=tmp_path / "logs", anchor="true").replace(
        "[32, 32]", "[16, 16]"))
    assert main(["train", "--config", str(cfg), "--run", "shape", "--init-from", str(source),
                 "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "its actor is" in err[0], err
    assert not (tmp_path / "logs" / "nobuf").exists() and not (tmp_path / "logs" / "shape").exists()
