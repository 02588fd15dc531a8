"""flightrl export: ONNX, TorchScript and C exports of trained actors match torch, their metadata
reads back, and bad input is refused with one line and exit code 2."""

import json
import os
import subprocess
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch

from flightrl import atomic
from flightrl.agents import export as ex
from flightrl.agents.dqn import DQN
from flightrl.agents.networks import make_actor
from flightrl.agents.policy_file import load_policy, payload
from flightrl.agents.qtable import QTable
from flightrl.cli import main

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "policies" / "quad-hover.pt"
CC = ex.find_c_compiler()

FAST = """
[train]
steps = 400
envs = 1
eval_every = 400
eval_episodes = 1
checkpoint_every = 400
log_every = 200
logdir = "{logdir}"

[env]
manoeuvre = "hover:duration=2"

[agent]
hidden = [32, 32]
activation = "elu"
learning_starts = 200
batch_size = 64
"""


def _envelope_obs(policy, n: int, seed: int = 123, envelope: float = 2.0) -> np.ndarray:
    """Fresh observations, not the ones the export checked itself on."""
    d = policy.spec["obs_dim"]
    bound = np.full(d, envelope)
    for name, i0, i1 in policy.extra["obs_layout"]:
        if name in ("attitude", "att_error_6d", "prev_action", "att_lookahead", "pos_fine"):
            bound[i0:i1] = 1.0
    return np.random.default_rng(seed).uniform(-bound, bound, (n, d)).astype(np.float32)


def _own_runner(fmt: str, model: Path, tmp: Path):
    """Run an exported model without flightrl's runners (onnxruntime, torch.jit, our own C)."""
    if fmt == "onnx":
        import onnxruntime as ort

        session = ort.InferenceSession(str(model), providers=["CPUExecutionProvider"])
        return lambda obs: session.run(None, {"obs": obs})[0]
    if fmt == "torchscript":
        with warnings.catch_warnings():  # torch.jit is deprecated in torch (and still works)
            warnings.simplefilter("ignore", DeprecationWarning)
            module = torch.jit.load(str(model))
        return lambda obs: module(torch.from_numpy(obs)).detach().numpy()
    src = tmp / "own_driver.c"
    src.write_text(f'#include <stdio.h>\n#include "{model.name}"\n'
                   "int main(void) { float o[FLIGHTRL_OBS_DIM], a[FLIGHTRL_ACT_DIM];\n"
                   "  while (fread(o, sizeof o, 1, stdin) == 1) { flightrl_policy(o, a);\n"
                   "    fwrite(a, sizeof a, 1, stdout); } return 0; }\n")
    exe = tmp / "own_driver"
    subprocess.run([CC, "-std=c99", "-O2", "-Werror", "-Wall", "-Wextra", "-pedantic",
                    f"-I{model.parent}", str(src), "-o", str(exe), "-lm"], check=True)

    def run(obs):
        out = subprocess.run([str(exe)], input=obs.tobytes(), capture_output=True, check=True)
        return np.frombuffer(out.stdout, np.float32).reshape(len(obs), -1)

    return run


def _check_export(fmt: str, policy_path: Path, out: Path, *extra_args: str) -> dict:
    assert main(["export", str(policy_path), "--format", fmt, "--out", str(out), *extra_args]) == 0
    model, meta_path = ex.output_paths(policy_path.name[:-3], fmt, out)
    assert model.is_file() and meta_path.is_file()
    meta = json.loads(meta_path.read_text())
    policy = load_policy(policy_path)
    # the export's own checks ran and passed
    for name in ("logged", "random", "full_bounds"):
        r = meta["parity"][name]
        assert r["passed"] and r["max_abs_diff"] <= r["tolerance"], (name, r)
    assert meta["parity"]["logged"]["tolerance"] == meta["parity"]["random"]["tolerance"] == 1e-5
    # and an independent check on fresh observations, through each runtime directly
    obs = _envelope_obs(policy, 3000)
    got = _own_runner(fmt, model, out)(obs)
    assert np.abs(got - policy(obs)).max() <= 1e-5
    # metadata reads back and describes this policy
    assert meta["format"] == ex.METADATA_FORMAT and meta["model"]["file"] == model.name
    assert meta["source"]["sha256"] == ex.sha256(policy_path)
    blocks = meta["observation"]["blocks"]
    assert [[b["name"], b["start"], b["end"]] for b in blocks] == [list(b) for b in policy.extra["obs_layout"]]
    assert sum(b["size"] for b in blocks) == meta["observation"]["size"] == policy.spec["obs_dim"]
    units = {b["name"]: b["unit"] for b in blocks}
    assert units["pos_error"] == "m" and units["vel_error"] == "m/s" and units["rate_error"] == "rad/s"
    assert all(b["frame"] and b["content"] for b in blocks)
    act = meta["action"]
    assert act["size"] == len(act["controls"]) == policy.spec["act_dim"]
    scale = policy.extra["env"]["action_scale"]
    assert act["action_scale"] == scale
    for c in act["controls"]:
        assert c["low"] < c["hover"] < c["high"]
        assert c["span_up"] == pytest.approx(scale * (c["high"] - c["hover"]))
        assert c["span_down"] == pytest.approx(scale * (c["hover"] - c["low"]))
    assert meta["rates"]["agent_hz"] == policy.extra["env"]["agent_hz"]
    assert meta["rates"]["sim_hz"] == policy.extra["env"]["sim_hz"]
    assert meta["aircraft"]["name"] == policy.extra["aircraft"]
    assert meta["network"]["parameters"] == sum(v.numel() for v in policy.module.state_dict().values())
    example = np.array(meta["example"]["obs"], np.float32)
    assert example.shape == (policy.spec["obs_dim"],)
    assert np.array_equal(np.array(meta["example"]["action"], np.float32), policy(example))
    return meta


@pytest.mark.parametrize("fmt", ex.FORMATS)
def test_shipped_policy_exports_and_matches_torch(tmp_path, fmt):
    meta = _check_export(fmt, SHIPPED, tmp_path)
    p = meta["parity"]
    assert p["logged"]["observations"] + p["random"]["observations"] == 10_000
    assert p["logged"]["observations"] == 2000
    assert meta["training"]["command"].startswith("flightrl train")
    hover = [c["hover"] for c in meta["action"]["controls"]]
    assert hover == pytest.approx([0.499] * 4, abs=1e-3)  # the quadrotor's hover command
    if fmt == "c":
        assert meta["model"]["libm"] == ["tanhf"]


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> Path:
    """A policy trained a few hundred steps (elu hidden layers)."""
    tmp = tmp_path_factory.mktemp("train")
    cfg = tmp / "fast.toml"
    cfg.write_text(FAST.format(logdir=tmp / "logs"))
    assert main(["train", "--config", str(cfg), "--run", "short", "--no-progress"]) == 0
    path = tmp / "logs" / "short" / "policy.pt"
    assert path.is_file()
    return path


@pytest.mark.parametrize("fmt", ex.FORMATS)
def test_freshly_trained_policy_exports_and_matches_torch(trained, tmp_path, fmt):
    meta = _check_export(fmt, trained, tmp_path, "--samples", "3000", "--rollout-steps", "300")
    assert meta["network"]["activation"] == "elu" and meta["network"]["hidden"] == [32, 32]
    assert meta["parity"]["logged"]["observations"] == 300
    assert meta["training"]["command"] == f"flightrl train --config {trained.parent / 'config.toml'}"
    if fmt == "c":
        assert meta["model"]["libm"] == ["tanhf", "expm1f"]


def _actor_file(tmp: Path, activation: str, hidden=(48, 40), obs_dim=43, act_dim=4, seed=0) -> Path:
    torch.manual_seed(seed)
    actor = make_actor(obs_dim, act_dim, hidden, activation)
    spec = {"obs_dim": obs_dim, "act_dim": act_dim, "hidden": list(hidden), "activation": activation}
    path = tmp / f"{activation}.pt"
    atomic.torch_save(payload(spec, actor.state_dict()), path)
    return path


@pytest.mark.parametrize("activation", ["relu", "tanh", "elu", "silu"])
def test_c_header_matches_torch_for_every_activation(tmp_path, activation):
    policy = ex.read_policy(_actor_file(tmp_path, activation))
    header = tmp_path / "p.h"
    ex.write_c(policy, header)
    obs = np.random.default_rng(0).uniform(-2, 2, (5000, 43)).astype(np.float32)
    got = _own_runner("c", header, tmp_path)(obs)
    assert np.abs(got - policy(obs)).max() <= 1e-5
    # compiled on its own with external linkage: it needs nothing but the stated libm calls
    src = tmp_path / "unit.c"
    src.write_text('#define FLIGHTRL_POLICY_API\n#include "p.h"\n')
    obj = tmp_path / "unit.o"
    subprocess.run([CC, "-std=c99", "-O2", "-Werror", "-Wall", "-Wextra", "-pedantic",
                    f"-I{tmp_path}", "-c", str(src), "-o", str(obj)], check=True)
    nm = subprocess.run(["nm", "-u", str(obj)], capture_output=True, text=True, check=True).stdout
    undefined = {line.split()[-1] for line in nm.splitlines() if line.strip()}
    assert undefined <= set(ex.C_LIBM[activation]), undefined
    defined = subprocess.run(["nm", str(obj)], capture_output=True, text=True, check=True).stdout
    assert " T flightrl_policy" in defined
    text = header.read_text()
    assert "malloc" not in text and "static const float flightrl_w0[48][43]" in text


def test_parity_check_catches_a_wrong_export(tmp_path, monkeypatch):
    """A model that differs from the actor fails the check and is not left behind."""
    policy = ex.read_policy(_actor_file(tmp_path, "relu"))
    (tmp_path / "other").mkdir()
    other = ex.read_policy(_actor_file(tmp_path / "other", "relu", seed=1))
    header = tmp_path / "wrong.h"
    ex.write_c(other, header)
    obs = np.random.default_rng(0).uniform(-1, 1, (200, 43)).astype(np.float32)
    r = ex.check_parity("c", header, policy, [ex.ParitySet("random", obs)])["random"]
    assert not r["passed"] and r["max_abs_diff"] > 1e-3
    real_write_c = ex.write_c
    monkeypatch.setattr(ex, "write_c", lambda p, path, title="": real_write_c(other, path))
    with pytest.raises(ValueError, match="does not match the torch actor"):
        ex.export(policy, "c", tmp_path / "out", "x", [ex.ParitySet("random", obs)])
    assert not (tmp_path / "out" / "x.h").exists() and not (tmp_path / "out" / "x.h.json").exists()


def _refused(capsys, argv: list[str], *needles: str) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("flightrl: error: ") and "\n" not in err, err
    for needle in needles:
        assert needle in err, err
    return err


def test_discrete_policies_are_refused(tmp_path, capsys):
    dqn = DQN(5, 3)
    dqn.save_policy(tmp_path / "dqn.pt")
    _refused(capsys, ["export", str(tmp_path / "dqn.pt"), "--format", "onnx", "--out", str(tmp_path)],
             "DQN policy", "only continuous-action actors")
    QTable(4, 3).save(tmp_path / "table.npz")
    _refused(capsys, ["export", str(tmp_path / "table.npz"), "--format", "c", "--out", str(tmp_path)],
             "tabular Q-table", "only continuous-action actors")
    assert not list(tmp_path.glob("*.json"))


def test_bad_input_exits_2_with_one_line(tmp_path, capsys):
    out = str(tmp_path / "out")
    _refused(capsys, ["export", str(SHIPPED), "--format", "tflite", "--out", out],
             "unknown export format 'tflite'", "onnx, torchscript, c")
    _refused(capsys, ["export", str(tmp_path / "missing.pt"), "--format", "c", "--out", out],
             "no such policy file")
    _refused(capsys, ["export", str(tmp_path), "--format", "c", "--out", out], "is a directory")
    junk = tmp_path / "junk.pt"
    junk.write_bytes(os.urandom(3000))
    _refused(capsys, ["export", str(junk), "--format", "c", "--out", out], "junk.pt")
    empty = tmp_path / "empty.pt"
    empty.write_bytes(b"")
    _refused(capsys, ["export", str(empty), "--format", "c", "--out", out], "empty")
    cut = tmp_path / "cut.pt"
    cut.write_bytes(SHIPPED.read_bytes()[:5000])
    _refused(capsys, ["export", str(cut), "--format", "torchscript", "--out", out], "cut.pt")
    other = tmp_path / "notes.pt"
    torch.save({"format": "something-else", "x": 1}, other)
    _refused(capsys, ["export", str(other), "--format", "c", "--out", out], "notes.pt")
    _refused(capsys, ["export", str(SHIPPED), "--format", "c", "--samples", "0", "--out", out],
             "--samples")
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())


def test_unwritable_output_directory_exits_2(tmp_path, capsys):
    blocker = tmp_path / "a-file"
    blocker.write_text("not a directory")
    _refused(capsys, ["export", str(SHIPPED), "--format", "c", "--out", str(blocker / "sub")],
             "cannot write to", "a-file")
    _refused(capsys, ["export", str(SHIPPED), "--format", "c", "--out", str(blocker)],
             "cannot write to")
    if os.geteuid() != 0:  # root writes anywhere
        locked = tmp_path / "locked"
        locked.mkdir()
        locked.chmod(0o500)
        try:
            _refused(capsys, ["export", str(SHIPPED), "--format", "c", "--out", str(locked)],
                     "cannot write to")
        finally:
            locked.chmod(0o700)
