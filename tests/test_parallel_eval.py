"""`flightrl eval --workers N`: the same eval.json numbers as the serial run, on local processes
(on Ray tasks: tests/test_ray.py), and the option checks."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from flightrl import flightlog
from flightrl.cli import main

ROOT = Path(__file__).resolve().parent.parent
POLICY = ROOT / "policies" / "quad-hover.pt"
# A policy on a tracking entry and a step entry, 3 seeds each: 6 episodes in chunks of 1.
ARGS = ["eval", "--policy", str(POLICY), "--suite", "standard", "--only", "Q0,Q2a", "--episodes", "3",
        "--init", "pos=0.5,att=5"]
TIMING = {"wall_s", "created", "command"}


def _numbers(doc):
    """eval.json without what may differ between two runs of the same evaluation: timings,
    the date and the command line."""
    if isinstance(doc, dict):
        return {k: _numbers(v) for k, v in doc.items() if k not in TIMING}
    if isinstance(doc, list):
        return [_numbers(v) for v in doc]
    return doc


@pytest.fixture(scope="module")
def serial(tmp_path_factory):
    out = tmp_path_factory.mktemp("serial")
    assert main([*ARGS, "--out", str(out)]) == 0
    return out


def same_as_serial(serial: Path, out: Path) -> None:
    a = json.loads((serial / "eval.json").read_text())
    b = json.loads((out / "eval.json").read_text())
    assert "--workers 2" in b["command"] and "--workers" not in a["command"]
    assert _numbers(b) == _numbers(a)
    recs = list(b["manoeuvres"].values())
    assert [r["id"] for r in recs] == ["Q0", "Q2a"] and [e["seed"] for e in recs[1]["episodes"]] == [0, 1, 2]
    # The metrics are not trivially equal (all zero or all the same).
    rmse = [e["metrics"]["pos_rmse_m"] for r in recs for e in r["episodes"]]
    assert len(set(rmse)) == len(rmse) and min(rmse) > 0
    # The flight logs too, bit for bit.
    for rel in ("flights/Q0_seed0.npz", "flights/Q2a_seed2.npz"):
        la, lb = flightlog.load(serial / rel), flightlog.load(out / rel)
        assert np.array_equal(la.pos, lb.pos) and np.array_equal(la.action, lb.action)


def test_parallel_processes_equal_serial(serial, tmp_path):
    out = tmp_path / "par"
    assert main([*ARGS, "--out", str(out), "--workers", "2", "--backend", "processes"]) == 0
    same_as_serial(serial, out)


def test_single_manoeuvre_parallel_equals_serial(tmp_path):
    from flightrl.evaluation.report import json_safe
    from flightrl.evaluation.runner import evaluate

    kw = dict(episodes=9, seed=7, init={"pos": 0.5})  # 2 workers: chunks of 2 seeds (and 1)
    a = evaluate("pid", "step:dx=1,hold=2", **kw)
    b = evaluate("pid", "step:dx=1,hold=2", workers=2, backend="processes", **kw)
    # As eval.json has them (NaN -> null: NaN != NaN in a dict comparison)
    assert _numbers(json_safe(b)) == _numbers(json_safe(a)) and b["seeds"] == list(range(7, 16))


@pytest.mark.parametrize("argv, message", [
    (["--workers", "0"], "--workers must be an integer >= 1"),
    (["--address", "auto"], "--address needs --workers"),
    (["--workers", "2", "--backend", "processes", "--address", "auto"], "needs backend ray"),
])
def test_bad_parallel_options(tmp_path, capsys, argv, message):
    rc = main(["eval", "--controller", "pid", "--manoeuvre", "hover:duration=1", "--episodes", "2",
               "--out", str(tmp_path), *argv])
    err = capsys.readouterr().err
    assert rc == 2 and message in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1


def test_without_ray_the_ray_backend_says_how_to_install(tmp_path, capsys, monkeypatch):
    import flightrl.evaluation.parallel

    monkeypatch.setattr(flightrl.evaluation.parallel, "ray_installed", lambda: False)
    rc = main(["eval", "--controller", "pid", "--manoeuvre", "hover:duration=1", "--episodes", "2",
               "--out", str(tmp_path), "--workers", "2", "--backend", "ray"])
    assert rc == 2 and 'pip install "flightrl[ray]"' in capsys.readouterr().err
    # auto falls back to local processes
    assert main(["eval", "--controller", "pid", "--manoeuvre", "hover:duration=1", "--episodes", "2",
                 "--out", str(tmp_path), "--workers", "2"]) == 0


def test_unreachable_cluster_is_a_quick_one_line_error(tmp_path, capsys):
    rc = main(["eval", "--controller", "pid", "--manoeuvre", "hover:duration=1", "--episodes", "2",
               "--out", str(tmp_path), "--workers", "2", "--address", "127.0.0.1:1"])
    err = capsys.readouterr().err
    assert rc == 2 and len(err.strip().splitlines()) == 1
    assert "cannot reach the Ray cluster at '127.0.0.1:1'" in err or 'pip install "flightrl[ray]"' in err


def test_bad_policy_fails_before_any_worker(tmp_path, capsys):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a policy")
    rc = main(["eval", "--policy", str(bad), "--manoeuvre", "hover:duration=1", "--episodes", "2",
               "--out", str(tmp_path / "o"), "--workers", "2", "--backend", "processes"])
    err = capsys.readouterr().err
    assert rc == 2 and "bad.pt" in err and len(err.strip().splitlines()) == 1
