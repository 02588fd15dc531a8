"""Ray: `flightrl sweep` (a 2-trial sweep writes its table; a killed driver resumes without
rerunning the finished trial; the sweep file's checks) and `flightrl eval --workers` on Ray
tasks (the same eval.json numbers as serial). One local Ray instance serves the module; the
Ray tests are skipped when the `ray` extra is not installed (`pip install "flightrl[ray]"`)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from flightrl.cli import main
from flightrl.training.sweep import load_sweep, trial_summary

# Trials of a few hundred steps: 1 env, a tiny network, an evaluation every 150 steps.
FAST = """
[train]
envs = 1
eval_every = 150
eval_episodes = 1
checkpoint_every = 150
log_every = 50
buffer_size = 2000

[env]
manoeuvre = "hover:duration=1"

[agent]
hidden = [16, 16]
learning_starts = 50
batch_size = 16
"""


def _sweep_file(tmp_path: Path, head: str, name: str = "sw") -> Path:
    path = tmp_path / f"{name}.toml"
    path.write_text(f'[sweep]\nname = "{name}"\nlogdir = "{tmp_path / "logs"}"\n{head}\n{FAST}')
    return path


@pytest.fixture(scope="module")
def local_ray():
    """One local Ray instance (2 CPUs) for the module's Ray tests."""
    pytest.importorskip("ray")
    pytest.importorskip("ray.tune")
    import ray

    from flightrl.evaluation.parallel import start_ray

    owned = start_ray(num_cpus=2)
    yield ray.get_runtime_context().gcs_address
    if owned:
        ray.shutdown()


# ------------------------------------------------------------------------------ with Ray
def test_two_trial_sweep_writes_the_table(local_ray, tmp_path, capsys):
    cfg = _sweep_file(tmp_path, "seeds = [0, 1]\n[stop]\nsteps = 300\nat_bar = false")
    assert main(["sweep", "--config", str(cfg)]) == 0
    out, err = capsys.readouterr()
    d = tmp_path / "logs" / "sw"
    res = json.loads((d / "results.json").read_text())
    assert set(res["trials"]) == {"c00-s0", "c00-s1"}
    for t in res["trials"].values():
        assert t["status"] == "finished" and t["steps"] == 300
        assert t["final_eval"]["step"] == 300 and t["final_eval"]["pos_rmse_m"] > 0
    (c,) = res["configs"]
    assert c["n_seeds"] == 2 and c["finished"] == 2 and c["seeds"] == [0, 1]
    assert {"steps_to_bar", "time_to_bar_s", "final", "reached_bar"} <= c.keys()
    assert "c00" in out and "steps to bar" in out and "best: c00-s" in out
    assert "c00-s0: step 150" in err and "2/2 done" in err  # progress lines
    assert "Traceback" not in err and "WARNING" not in err
    # The best policy is exported, and a trial is an ordinary run directory.
    assert (d / "best_policy.pt").read_bytes() == Path(res["best"]["policy"]).read_bytes()
    run = d / "c00-s1"
    assert (run / "config.toml").is_file() and (run / "checkpoints" / "last.pt").is_file()
    # 2 concurrent trials on 2 CPUs: 1 torch thread each
    assert "torch_threads = 1\n" in (run / "config.toml").read_text()
    assert "2 concurrent trial(s) x 1 torch thread(s)" in err
    assert main(["eval", "--policy", str(run / "policy.pt"), "--manoeuvre", "hover:duration=1",
                 "--episodes", "1", "--out", str(tmp_path / "ev")]) == 0
    assert main(["replay", str(tmp_path / "ev" / "flights"), "--resimulate"]) == 0
    # Seeds differ: the two trials are not the same run.
    rows = [(d / n / "metrics.jsonl").read_text() for n in ("c00-s0", "c00-s1")]
    assert rows[0] != rows[1]
    # The same sweep cannot start again over itself, nor resume from a changed file.
    capsys.readouterr()
    assert main(["sweep", "--config", str(cfg)]) == 2
    assert "already holds a sweep: continue it with --resume" in capsys.readouterr().err
    cfg.write_text(cfg.read_text().replace("seeds = [0, 1]", "seeds = [0, 2]"))
    assert main(["sweep", "--config", str(cfg), "--resume"]) == 2
    assert "no longer gives the trials" in capsys.readouterr().err


def test_resume_after_killing_the_driver_skips_the_finished_trial(local_ray, tmp_path):
    # c00 finishes quickly; c01 is killed with its driver after its first checkpoint.
    cfg = _sweep_file(tmp_path, "[stop]\nat_bar = false\n[grid.train]\nsteps = [150, 450]",
                      name="kill")
    d = tmp_path / "logs" / "kill"
    # The driver joins the module's Ray instance (--address): killing it ends its trials.
    proc = subprocess.Popen([sys.executable, "-m", "flightrl.cli", "sweep", "--config", str(cfg),
                             "--max-concurrent", "1", "--address", local_ray],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.time() + 300  # generous: a loaded 2-core machine is slow to start Ray trials
        while not (d / "c01-s0" / "checkpoints" / "last.pt").is_file():
            assert proc.poll() is None, proc.stderr.read().decode()
            assert time.time() < deadline, "the second trial never checkpointed"
            time.sleep(0.2)
        os.kill(proc.pid, signal.SIGKILL)  # the driver, without warning
        proc.wait(30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(30)
        proc.stderr.close()
    assert (d / "c00-s0" / "done.json").is_file() and not (d / "c01-s0" / "done.json").exists()
    finished = {p: p.read_bytes() for p in (d / "c00-s0").rglob("*") if p.is_file()}
    from flightrl.training.sweep import run_sweep

    res = run_sweep(cfg, resume=True)
    # The finished trial was not touched; the other one continued from its checkpoint.
    assert {p: p.read_bytes() for p in (d / "c00-s0").rglob("*") if p.is_file()} == finished
    rows = [json.loads(x) for x in (d / "c01-s0" / "metrics.jsonl").read_text().splitlines()]
    resumed = [r for r in rows if r["kind"] == "resume"]
    assert len(resumed) == 1 and resumed[0]["step"] >= 150
    assert json.loads((d / "c01-s0" / "done.json").read_text())["resumed"] is True
    assert res["trials"]["c01-s0"]["steps"] == 450 and res["trials"]["c00-s0"]["steps"] == 150
    # Resuming a finished sweep runs nothing and prints the table again.
    before = (d / "c01-s0" / "metrics.jsonl").read_bytes()
    run_sweep(cfg, resume=True)
    assert (d / "c01-s0" / "metrics.jsonl").read_bytes() == before


def test_parallel_eval_on_ray_equals_serial(local_ray, tmp_path):
    from test_parallel_eval import ARGS, same_as_serial

    serial, out = tmp_path / "serial", tmp_path / "ray"
    assert main([*ARGS, "--out", str(serial)]) == 0
    assert main([*ARGS, "--out", str(out), "--workers", "2", "--backend", "ray"]) == 0
    same_as_serial(serial, out)


def test_a_trial_stops_at_the_bar_and_a_failing_trial_is_reported(local_ray, tmp_path, capsys):
    # c00: a bar any evaluation meets, so it ends at its first evaluation, step 150 of 600.
    # c01: every key is valid, so the file passes its checks, but the trial fails as it starts.
    cfg = _sweep_file(tmp_path, "[stop]\nsteps = 600\nat_bar = true\n[bar]\npos_rmse_m = 50.0\n"
                      f'[grid.train]\nprefill = ["", "{tmp_path}/none-*.npz"]', name="bar")
    assert main(["sweep", "--config", str(cfg)]) == 1  # a trial failed
    out, err = capsys.readouterr()
    res = json.loads((tmp_path / "logs" / "bar" / "results.json").read_text())
    t = res["trials"]["c00-s0"]
    assert t["status"] == "bar" and t["steps"] == 150 and t["bar_step"] == 150 and t["bar_time_s"] > 0
    c = res["configs"][0]
    assert c["reached_bar"] == 1 and c["steps_to_bar"] == {"median": 150, "worst": 150}
    assert "1/1" in out and "150 / 150" in out
    assert "c01-s0: FAILED" in err and "FAILED c01-s0" in out and "no flight logs match" in out
    assert res["trials"]["c01-s0"]["status"] != "finished" and "c01-s0" in res["failed"]
    assert res["best"]["trial"] == "c00-s0"


def test_asha_sweep_marks_stopped_trials_done(local_ray, tmp_path):
    cfg = _sweep_file(tmp_path, "[stop]\nsteps = 300\nat_bar = false\n[scheduler]\nkind = \"asha\"\n"
                      "grace_steps = 150\n[grid.agent]\nactor_lr = [1e-5, 1e-3]", name="asha")
    res = main(["sweep", "--config", str(cfg)])
    assert res == 0
    done = [json.loads((tmp_path / "logs" / "asha" / f"c0{i}-s0" / "done.json").read_text())
            for i in range(2)]
    assert {d["status"] for d in done} <= {"finished", "early-stopped"}
    assert all(d["step"] in (150, 300) for d in done)


def test_schedulers(local_ray, tmp_path):
    from ray.tune.schedulers import ASHAScheduler, MedianStoppingRule

    from flightrl.training.sweep import _scheduler

    for kind, cls in (("asha", ASHAScheduler), ("median", MedianStoppingRule)):
        sweep = load_sweep(_sweep_file(tmp_path, f'[scheduler]\nkind = "{kind}"\nmetric = "pos_rmse_m"'))
        sched = _scheduler(sweep, max_t=1000, eval_every=150)
        assert isinstance(sched, cls) and sched._metric == "pos_rmse_m" and sched._mode == "min"
    assert _scheduler(load_sweep(_sweep_file(tmp_path, "")), 1000, 150) is None


# --------------------------------------------------------------------------- without Ray
def test_sweep_file_grid_random_and_seeds(tmp_path):
    cfg = _sweep_file(tmp_path, "seeds = [3, 4]\nsamples = 2\n[stop]\nsteps = 200\n"
                      "[grid.agent]\nactor_lr = [1e-4, 3e-4]\n"
                      "[random.agent]\ncritic_lr = { loguniform = [1e-4, 1e-3] }\n"
                      "[random.env.reward]\npos = { choice = [1.0, 2.0] }")
    sweep = load_sweep(cfg)
    assert len(sweep.trials) == 2 * 2 * 2 and sweep.trials[0].name == "c00-s3"
    assert {t.config_id for t in sweep.trials} == {"c00", "c01", "c02", "c03"}
    lrs = {t.params["agent.critic_lr"] for t in sweep.trials}
    assert len(lrs) == 2 and all(1e-4 <= x <= 1e-3 for x in lrs)
    assert [t.name for t in load_sweep(cfg).trials] == [t.name for t in sweep.trials]  # reproducible
    c = sweep.trial_config(sweep.trials[-1], torch_threads=2)
    assert c.train.seed == 4 and c.train.steps == 200 and c.train.torch_threads == 2
    assert c.agent.actor_lr == 3e-4 and c.train.run == "c03-s4" and c.agent.hidden == (16, 16)
    assert Path(c.train.logdir) == (tmp_path / "logs" / "sw").resolve()


@pytest.mark.parametrize("head, message", [
    ("colour = 1\nshape = 2", "unknown key(s) 'colour', 'shape' in [sweep]; valid keys: name, base"),
    ("[stopp]\nsteps = 3", "unknown table(s) or key(s) 'stopp'"),
    ("[stop]\nstep = 3", "unknown key(s) 'step' in [stop]"),
    ("[bar]\nrmse = 0.1", "unknown key(s) 'rmse' in [bar]"),
    ("[grid.train]\nseed = [1, 2]", "train.seed cannot be swept: use [sweep] seeds"),
    ("[grid.agent]\nactor_lrr = [1e-4]", "unknown config key 'agent.actor_lrr'"),
    ("[grid.agent]\nactor_lr = 1e-4", "must be a non-empty list"),
    ("[random.agent]\nactor_lr = { normal = [0, 1] }", "[random] agent.actor_lr must be one of"),
    ("[random.agent]\nactor_lr = { loguniform = [0, 1] }", "loguniform needs low > 0"),
    ("[scheduler]\nkind = \"hyperband\"", "kind must be one of fifo, asha, median"),
    ("samples = 3", "needs a [random] table"),
    ("base = \"nowhere.toml\"", "base config not found: nowhere.toml"),
    ("[grid.agent]\nbatch_size = [16, 0]", "configuration c01 (agent.batch_size=0)"),
])
def test_bad_sweep_files_are_one_line_errors_naming_the_file(tmp_path, capsys, head, message):
    cfg = _sweep_file(tmp_path, head)
    assert main(["sweep", "--config", str(cfg)]) == 2
    err = capsys.readouterr().err
    assert message in err and str(cfg) in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1
    assert not (tmp_path / "logs").exists()  # nothing started


def test_missing_sweep_file_and_help(tmp_path, capsys):
    assert main(["sweep", "--config", str(tmp_path / "none.toml")]) == 2
    assert "sweep file not found" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        main(["sweep", "--help"])
    assert e.value.code == 0 and "[grid.agent]" in capsys.readouterr().out


def test_without_ray_sweep_says_how_to_install(tmp_path, capsys, monkeypatch):
    import flightrl.evaluation.parallel

    monkeypatch.setattr(flightrl.evaluation.parallel, "ray_installed", lambda: False)
    assert main(["sweep", "--config", str(_sweep_file(tmp_path, ""))]) == 2
    assert 'pip install "flightrl[ray]"' in capsys.readouterr().err


def test_time_to_bar_adds_up_resumed_sessions(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    ev = dict(kind="eval", crash_rate=0.0, actor="online")
    rows = [
        {**ev, "step": 100, "time": 1000.0, "wall_s": 10.0, "success_rate": 0.0, "pos_rmse_m": 0.5},
        {"kind": "train", "step": 150, "time": 1015.0},  # the first part: 990 .. 1015 = 25 s
        {"kind": "resume", "step": 100, "time": 2000.0},
        {**ev, "step": 200, "time": 2010.0, "wall_s": 8.0, "success_rate": 1.0, "pos_rmse_m": 0.05},
        {**ev, "step": 200, "time": 2011.0, "wall_s": 9.0, "success_rate": 1.0, "pos_rmse_m": 0.04,
         "actor": "target"},
    ]
    (run / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    bar = {"success_rate": 1.0, "crash_rate": 0.0, "pos_rmse_m": 0.1}
    s = trial_summary(run, bar)
    assert s["bar_step"] == 200 and s["bar_time_s"] == pytest.approx(25.0 + 8.0)
    assert s["status"] == "incomplete" and s["final_eval"]["actor"] == "target"
    assert trial_summary(run, {**bar, "pos_rmse_m": 0.01})["bar_step"] is None
