"""`flightrl eval` and the evaluation API, on real JSBSim episodes (short ones)."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from flightrl import flightlog
from flightrl.agents.networks import make_actor
from flightrl.agents.policy_file import POLICY_FORMAT
from flightrl.cli import main
from flightrl.envs import FlightEnv
from flightrl.evaluation.agent import load_actor
from flightrl.evaluation.report import SCHEMA, format_summary, summary_markdown
from flightrl.evaluation.runner import evaluate, parse_init, run_suite
from flightrl.evaluation.suites import STANDARD_SUITE, SuiteEntry
from flightrl.manoeuvres import make, save_csv

ROOT = Path(__file__).resolve().parent.parent
TOP_KEYS = {"schema", "created", "command", "versions", "machine", "agent", "settings", "suite",
            "manoeuvres", "wall_s", "position_defined"}
RECORD_KEYS = {"id", "label", "spec", "wind", "kind", "position_defined", "metric_options",
               "headline", "seeds", "aggregate", "episodes", "wall_s"}
EPISODE_KEYS = {"seed", "steps", "terminated", "reason", "flight_log", "rrd", "wall_s", "metrics"}


def test_cli_hover_writes_eval_json_and_flight_logs(tmp_path, capsys):
    rc = main(["eval", "--controller", "pid", "--manoeuvre", "hover", "--episodes", "3",
               "--out", str(tmp_path)])
    assert rc == 0
    printed = capsys.readouterr().out
    assert "success 3/3" in printed and "pos_rmse_m" in printed

    doc = json.loads((tmp_path / "eval.json").read_text())  # strict JSON: NaN would fail here
    assert TOP_KEYS <= doc.keys()
    assert doc["schema"] == SCHEMA and doc["suite"] is None
    assert doc["agent"] == {"kind": "controller", "name": "pid"}
    assert doc["command"].startswith("flightrl eval --controller pid --manoeuvre hover")
    assert doc["versions"]["jsbsim"] and doc["settings"]["lead_in_s"] == 2.0
    assert doc["settings"]["init"]["pos"] == pytest.approx(0.1)
    (rec,) = doc["manoeuvres"].values()
    assert RECORD_KEYS <= rec.keys()
    assert rec["kind"] == "tracking" and rec["seeds"] == [0, 1, 2]
    agg = rec["aggregate"]
    assert agg["n_episodes"] == 3 and agg["success_count"] == 3 and agg["crash_count"] == 0
    assert agg["metrics"]["pos_rmse_m"]["mean"] < 0.1
    assert agg["metrics"]["pos_rmse_m"]["ci95"] >= 0
    assert len(rec["episodes"]) == 3
    for i, ep in enumerate(rec["episodes"]):
        assert EPISODE_KEYS <= ep.keys() and ep["seed"] == i and not ep["terminated"]
        assert ep["metrics"]["pos_rmse_m"] < 0.1 and ep["metrics"]["success"] == 1.0
        log = flightlog.load(tmp_path / ep["flight_log"])
        assert log.seed == i and log.controller == "pid" and log.success is True
        # The 2 s lead-in is flown and logged, but left out of the metrics.
        assert log.t[-1] == pytest.approx(12.0)
        assert ep["metrics"]["duration_s"] == pytest.approx(10.0, abs=0.05)
    assert "| hover |" in (tmp_path / "summary.md").read_text()


def _write_bad_csv(path: Path) -> Path:
    path.write_text("t,x,y,z\n0,0,0,0\n1,oops,0,0\n")
    return path


@pytest.mark.parametrize("case", ["manoeuvre", "aircraft", "missing_csv", "bad_csv", "init"])
def test_cli_errors_are_one_line_exit_2(case, tmp_path, capsys):
    base = ["eval", "--controller", "pid", "--episodes", "1", "--out", str(tmp_path / "out")]
    extra = {
        "manoeuvre": ["--manoeuvre", "figure-nine"],
        "aircraft": ["--manoeuvre", "hover", "--aircraft", "blimp"],
        "missing_csv": ["--trajectory", str(tmp_path / "nope.csv")],
        "bad_csv": ["--trajectory", str(_write_bad_csv(tmp_path / "bad.csv"))],
        "init": ["--manoeuvre", "hover", "--init", "pos=-1"],
    }[case]
    assert main(base + extra) == 2
    err = capsys.readouterr().err
    assert err.startswith("flightrl: error: ") and err.count("\n") == 1, err
    assert "Traceback" not in err
    word = {"manoeuvre": "figure-nine", "aircraft": "blimp", "missing_csv": "nope.csv",
            "bad_csv": "bad.csv", "init": "--init"}[case]
    assert word in err
    assert not (tmp_path / "out" / "eval.json").exists()


def test_cli_error_in_subprocess_is_one_clean_line(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.run(
        [sys.executable, "-m", "flightrl.cli", "eval", "--controller", "pid",
         "--trajectory", str(_write_bad_csv(tmp_path / "bad.csv")), "--out", str(tmp_path)],
        capture_output=True, text=True, env=env, cwd=tmp_path, timeout=120,
    )
    assert proc.returncode == 2
    lines = proc.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("flightrl: error: "), proc.stderr
    assert "bad.csv" in lines[0] and "Traceback" not in proc.stderr


def test_step_reports_rise_and_settling():
    rec = evaluate("pid", "step:dx=1,at=1,hold=6", episodes=2, seed=3)
    assert rec["kind"] == "step"
    assert rec["metric_options"] == {"axis": "x", "t_step": pytest.approx(3.0)}
    agg = rec["aggregate"]
    assert agg["success_count"] == 2
    for key in ("step_rise_s", "step_overshoot_pct", "step_settle_s", "step_sse"):
        assert agg["metrics"][key]["n"] == 2, key
    rise = agg["metrics"]["step_rise_s"]["mean"]
    settle = agg["metrics"]["step_settle_s"]["mean"]
    assert 0.2 < rise < 3.0 and rise < settle < 6.0
    assert rec["episodes"][0]["seed"] == 3 and rec["agent"]["name"] == "pid"


def test_trajectory_csv_eval(tmp_path):
    csv = tmp_path / "arc.csv"
    save_csv(make("circle:radius=1,speed=1,laps=0.5,ramp=1"), csv)
    out = tmp_path / "out"
    assert main(["eval", "--controller", "pid", "--trajectory", str(csv), "--episodes", "2",
                 "--out", str(out)]) == 0
    doc = json.loads((out / "eval.json").read_text())
    rec = doc["manoeuvres"]["arc"]
    assert rec["spec"] == str(csv) and rec["kind"] == "tracking"
    assert rec["aggregate"]["success_count"] == 2
    assert rec["aggregate"]["metrics"]["pos_rmse_m"]["mean"] < 0.2
    assert sorted(p.name for p in (out / "flights").iterdir()) == ["arc_seed0.npz", "arc_seed1.npz"]


def test_seeds_are_reproducible_and_env_reuse_is_clean():
    a = evaluate("pid", "hover:duration=1", episodes=2, seed=5, wind="dryden:w20=25")
    b = evaluate("pid", "hover:duration=1", episodes=1, seed=6, wind="dryden:w20=25")
    ma, mb = a["episodes"][1]["metrics"], b["episodes"][0]["metrics"]
    assert ma["pos_rmse_m"] == mb["pos_rmse_m"] and ma["effort"] == mb["effort"]
    assert a["episodes"][0]["metrics"]["pos_rmse_m"] != ma["pos_rmse_m"]


def test_suite_flip_kind_errors_and_position_defined(tmp_path):
    suite = [
        SuiteEntry("H", "hover:duration=2", "hover 2 s"),
        SuiteEntry("X", "no-such-manoeuvre", "broken entry"),
        SuiteEntry("F", "flip:n=1", "flip", position_defined=False),
    ]
    res = run_suite("pid", suite, episodes=2, out_dir=tmp_path, init={"pos": 0.0, "att": 0.0})
    flip = res["manoeuvres"]["F"]
    assert flip["kind"] == "flip"
    assert flip["metric_options"] == {"t_start": pytest.approx(3.0), "t_end": pytest.approx(3.5)}
    assert {"flip_alt_loss_m", "flip_end_dist_m"} <= flip["aggregate"]["metrics"].keys()
    assert "error" in res["manoeuvres"]["X"] and "no-such-manoeuvre" in res["manoeuvres"]["X"]["error"]
    # The errored entry counts as a failed position-defined entry; the flip is not one.
    assert res["position_defined"] == {"entries": 2, "entries_all_success": 1,
                                       "success_count": 2, "n_episodes": 4}
    text = format_summary(res)
    assert "ERROR" in text and "2/2" in text and "alt loss" in text
    assert summary_markdown(res).count("\n| ") >= 3
    doc = json.loads((tmp_path / "eval.json").read_text())
    assert list(doc["manoeuvres"]) == ["H", "X", "F"]


def test_standard_suite_is_well_formed():
    ids = [e.id for e in STANDARD_SUITE]
    assert len(ids) == len(set(ids))
    for prefix in ("Q0", "Q1", "Q2", "Q3", "Q4", "Q5", "Q6", "Q7", "Q8"):
        assert any(i.startswith(prefix) for i in ids), prefix
    for e in STANDARD_SUITE:
        make(e.spec)
        assert e.position_defined == (not e.id.startswith("Q8"))


def test_parse_init():
    assert parse_init("pos=1,att=15") == {"pos": 1.0, "att": 15.0, "vel": 0.05, "rates": 0.05}
    with pytest.raises(ValueError, match="unknown initial-offset"):
        parse_init("spin=1")
    with pytest.raises(ValueError, match="--init"):
        parse_init("pos=abc")


def test_rerun_save_writes_one_rrd_per_episode(tmp_path):
    pytest.importorskip("rerun")
    if os.environ.get("RERUN", "").lower() == "off":
        pytest.skip("RERUN=off")
    rec = evaluate("pid", "hover:duration=1", episodes=2, out_dir=tmp_path, rerun="save")
    rrds = sorted((tmp_path / "rerun").glob("*.rrd"))
    assert [p.name for p in rrds] == ["pid_quadrotor_hover_seed0.rrd", "pid_quadrotor_hover_seed1.rrd"]
    assert all(p.stat().st_size > 0 for p in rrds)
    assert rec["episodes"][0]["rrd"] == "rerun/pid_quadrotor_hover_seed0.rrd"
    again = evaluate("pid", "hover:duration=1", episodes=1, out_dir=tmp_path, rerun="save")
    assert again["episodes"][0]["rrd"] == "rerun/pid_quadrotor_hover_seed0-2.rrd"  # kept both
    assert len(list((tmp_path / "rerun").glob("*.rrd"))) == 3


def test_load_actor_checks_the_observation_layout(tmp_path):
    import torch

    env = FlightEnv(manoeuvre="hover:duration=1")
    n_obs = env.observation_space.shape[0]

    def write(obs_dim: int, extra: dict) -> Path:
        actor = make_actor(obs_dim, 4, (8,), "relu")
        payload = {"format": POLICY_FORMAT, "extra": extra,
                   "spec": {"obs_dim": obs_dim, "act_dim": 4, "hidden": [8], "activation": "relu"},
                   "state_dict": actor.state_dict()}
        path = tmp_path / f"p{obs_dim}_{len(extra)}.pt"
        torch.save(payload, path)
        return path

    with pytest.raises(ValueError, match="policy was trained for observation layout .*env has"):
        load_actor(write(10, {}), env)
    bad_layout = [["pos_error", 0, 3], ["vel_error", 3, 6], ["rest", 6, n_obs]]
    with pytest.raises(ValueError, match=r"p\d+_1\.pt: policy was trained for observation layout"):
        load_actor(write(n_obs, {"obs_layout": bad_layout}), env)
    good = write(n_obs, {"obs_layout": [list(b) for b in env.obs_layout]})
    policy = load_actor(good, env)
    assert np.all(np.abs(policy(np.zeros(n_obs, np.float32))) <= 1.0)
    rec = evaluate(good, "hover:duration=0.5", episodes=1)
    assert rec["agent"]["kind"] == "policy" and rec["aggregate"]["n_episodes"] == 1
    assert math.isfinite(rec["episodes"][0]["metrics"]["pos_rmse_m"])


def test_cli_flies_a_policy_on_the_aircraft_it_was_trained_on(tmp_path, capsys):
    """No --aircraft: an rc-heli policy flies the rc-heli (its file says so), not the quadrotor."""
    from flightrl.agents.ddpg import DDPG, preset

    env = FlightEnv(aircraft="rc-heli")
    agent = DDPG(env.observation_space.shape[0], env.n_act, preset("td3"), seed=0)
    path = tmp_path / "heli.pt"
    agent.save_policy(path, extra={"obs_layout": [list(x) for x in env.obs_layout], "aircraft": "rc-heli"})
    rc = main(["eval", "--policy", str(path), "--manoeuvre", "hover:duration=1", "--episodes", "1",
               "--out", str(tmp_path / "out")])
    assert rc == 0, capsys.readouterr().err
    result = json.loads((tmp_path / "out" / "eval.json").read_text())
    assert result["settings"]["aircraft"] == "rc-heli"
    # an explicit, wrong --aircraft is refused with the layout mismatch, not flown
    assert main(["eval", "--policy", str(path), "--manoeuvre", "hover:duration=1", "--episodes", "1",
                 "--aircraft", "quadrotor", "--out", str(tmp_path / "out2")]) == 2
    assert "observation layout" in capsys.readouterr().err


def test_a_policy_file_is_read_once_per_evaluation(tmp_path, monkeypatch):
    """It used to be read once for its aircraft and twice more for every entry (its env
    settings, then its actor): 5 times for a two-entry suite."""
    import torch

    policy = ROOT / "policies" / "quad-hover.pt"
    reads = []
    real_load = torch.load

    def counting_load(f, *args, **kwargs):
        reads.append(os.fspath(f) if isinstance(f, (str, os.PathLike)) else f)
        return real_load(f, *args, **kwargs)

    monkeypatch.setattr(torch, "load", counting_load)
    assert main(["eval", "--policy", str(policy), "--suite", "standard", "--only", "Q0,Q2a",
                 "--episodes", "1", "--lead-in", "0.5", "--out", str(tmp_path)]) == 0
    assert reads == [str(policy)]
    doc = json.loads((tmp_path / "eval.json").read_text())
    assert list(doc["manoeuvres"]) == ["Q0", "Q2a"] and doc["agent"]["kind"] == "policy"


def test_the_precise_hover_policy_sees_its_last_actions_and_beats_the_pid(tmp_path):
    """`policies/quad-hover-precise.pt` (trained with `env.action_history = 3`): `flightrl eval`
    rebuilds its observation, action history included, from the file alone, and it holds the
    hover more precisely than the PID on the same episodes."""
    import torch

    policy = ROOT / "policies" / "quad-hover-precise.pt"
    extra = torch.load(policy, weights_only=True)["extra"]
    assert extra["env"]["action_history"] == 3
    assert "action_history" in [block[0] for block in extra["obs_layout"]]
    args = ["--manoeuvre", "hover:duration=10", "--episodes", "3",
            "--init", "pos=1,att=15,vel=0.3,rates=0.3"]
    rmse = {}
    for name, agent in (("policy", ["--policy", str(policy)]), ("pid", ["--controller", "pid"])):
        assert main(["eval", *agent, *args, "--out", str(tmp_path / name)]) == 0
        doc = json.loads((tmp_path / name / "eval.json").read_text())
        (entry,) = doc["manoeuvres"].values()
        assert entry["aggregate"]["success_rate"] == 1.0
        rmse[name] = entry["aggregate"]["metrics"]["pos_rmse_m"]["mean"]
    assert rmse["policy"] < 0.5 * rmse["pid"], rmse
