"""`flightrl average`: the mean of the kept rounds of a real run, flown; refusals of files that
cannot be averaged."""

from pathlib import Path

import pytest
import torch

from flightrl.agents.policy_file import load_policy
from flightrl.cli import main

RUN = """
[train]
steps = 600
envs = 2
eval_every = 200
eval_episodes = 1
keep_policies = true
checkpoint_every = 600
log_every = 200
logdir = "{logdir}"

[env]
manoeuvre = "hover:duration=1"

[agent]
hidden = [{width}, {width}]
learning_starts = 200
batch_size = 32
trim_anchor = true
"""


def _run(tmp_path: Path, name: str, width: int = 16) -> Path:
    cfg = tmp_path / f"{name}.toml"
    cfg.write_text(RUN.format(logdir=tmp_path / "logs", width=width))
    assert main(["train", "--config", str(cfg), "--run", name, "--no-progress"]) == 0
    return tmp_path / "logs" / name / "rounds"


@pytest.fixture(scope="module")
def rounds(tmp_path_factory) -> Path:
    return _run(tmp_path_factory.mktemp("avg"), "r")


def test_the_average_of_kept_rounds_is_their_mean_and_flies(rounds, tmp_path, capsys):
    files = [rounds / f"policy-{s}-target.pt" for s in (200, 400, 600)]
    out = tmp_path / "avg.pt"
    assert main(["average", *map(str, files), "--out", str(out)]) == 0
    assert f"{out}: the mean of 3 actors" in capsys.readouterr().out
    avg, parts = load_policy(out), [load_policy(f) for f in files]
    for k, v in avg.module.state_dict().items():
        mean = torch.stack([p.module.state_dict()[k] for p in parts]).mean(0)
        torch.testing.assert_close(v, mean)
        assert not torch.equal(v, parts[0].module.state_dict()[k])  # the rounds differ
    assert avg.spec == parts[0].spec and avg.spec["anchor"]  # the trim anchor comes along
    assert avg.extra["actor"] == "average" and avg.extra["averaged_from"] == [str(f) for f in files]
    assert "eval" not in avg.extra and avg.extra["obs_layout"] == parts[0].extra["obs_layout"]
    assert main(["eval", "--policy", str(out), "--manoeuvre", "hover:duration=1", "--episodes", "1",
                 "--out", str(tmp_path / "ev")]) == 0
    assert (tmp_path / "ev" / "eval.json").is_file()


def test_files_that_cannot_be_averaged_are_refused_and_nothing_is_written(rounds, tmp_path, capsys):
    other = _run(tmp_path, "wide", width=24) / "policy-600-target.pt"
    mine = rounds / "policy-600-target.pt"
    out = tmp_path / "avg.pt"
    capsys.readouterr()  # the second run's own lines
    cases = [
        ([str(mine), str(other)], "its network (46 -> 24x24 -> 4, relu, anchored) differs"),
        ([str(mine), str(tmp_path / "wide.toml")], "cannot load policy"),
        ([str(mine), str(tmp_path / "missing.pt")], "cannot load policy"),
    ]
    for argv, words in cases:
        assert main(["average", *argv, "--out", str(out)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and words in err[0], err
        assert not out.exists()
    for empty in ("", " "):
        assert main(["average", str(mine), "--out", empty]) == 2
        assert "--out is empty" in capsys.readouterr().err
    out.write_bytes(b"keep me")
    assert main(["average", str(mine), "--out", str(out)]) == 2
    assert "exists: another name, or --force" in capsys.readouterr().err
    assert out.read_bytes() == b"keep me"
    assert main(["average", str(mine), "--out", str(out), "--force"]) == 0
    assert load_policy(out).spec == load_policy(mine).spec
