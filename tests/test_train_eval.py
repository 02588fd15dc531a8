"""The trainer's periodic evaluation: episodes flown side by side, the online actor in the
collector process, evaluation by time, and stopping at the bar."""

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from flightrl.agents.networks import make_actor
from flightrl.cli import main
from flightrl.evaluation.runner import evaluate, evaluate_lockstep
from flightrl.training import evaluator
from flightrl.training.evaluator import evaluate_actor
from flightrl.training.loop import BarWatch, EvalResult
from flightrl.training.offpolicy import resolve_config

RUN = """
[train]
steps = {steps}
envs = 2
env_workers = {workers}
eval_every = {eval_every}
eval_episodes = 2
checkpoint_every = 1000
log_every = 250
logdir = "{logdir}"
{extra}

[env]
manoeuvre = "hover:duration=1"
init = {{ pos = 0.05, att = 1.0, vel = 0.0, rates = 0.0 }}

[agent]
hidden = [32, 32]
learning_starts = 250
batch_size = 64
"""


def _train(tmp_path: Path, name: str, steps: int = 1000, workers: int = 1,
           eval_every: int = 500, extra: str = "", flags: tuple[str, ...] = ()) -> Path:
    cfg = tmp_path / f"{name}.toml"
    cfg.write_text(RUN.format(steps=steps, workers=workers, eval_every=eval_every,
                              logdir=tmp_path / "logs", extra=extra))
    assert main(["train", "--config", str(cfg), "--run", name, "--no-progress", *flags]) == 0
    return tmp_path / "logs" / name


def _evals(run: Path) -> list[dict]:
    rows = map(json.loads, (run / "metrics.jsonl").read_text().splitlines())
    return [r for r in rows if r["kind"] == "eval"]


def _actor(seed: int = 0) -> torch.nn.Module:
    torch.manual_seed(seed)
    return make_actor(43, 4, (32, 32), "relu")


def test_lockstep_episodes_score_as_the_serial_evaluation():
    actor = _actor()

    def batched(obs):
        with torch.inference_mode():
            return actor(torch.as_tensor(obs, dtype=torch.float32)).numpy()

    kw = dict(episodes=3, seed=5, init={"pos": 0.5, "att": 10.0})
    serial = evaluate(lambda env: batched, "hover:duration=2", **kw)
    side_by_side = evaluate_lockstep(batched, "hover:duration=2", **kw)
    for a, b in zip(serial["episodes"], side_by_side["episodes"], strict=True):
        assert a["seed"] == b["seed"] and a["steps"] == b["steps"]
        assert a["metrics"]["pos_rmse_m"] == pytest.approx(b["metrics"]["pos_rmse_m"], rel=1e-5)
    assert serial["aggregate"]["success_rate"] == side_by_side["aggregate"]["success_rate"]


def test_episodes_that_end_at_different_steps_each_get_their_own_log():
    def crash_some(obs):  # full throttle down for the episodes whose x error is negative
        a = np.zeros((len(obs), 4))
        a[obs[:, 0] < 0] = -1.0
        return a

    rec = evaluate_lockstep(crash_some, "hover:duration=3", episodes=4, seed=0,
                            init={"pos": 0.5}, lead_in_s=0.0)
    steps = [e["steps"] for e in rec["episodes"]]
    assert len(set(steps)) > 1 and max(steps) == 150  # 3 s at 50 Hz for the survivors


def test_rounds_in_the_evaluation_process_score_as_rounds_in_the_trainer(tmp_path):
    background = _train(tmp_path, "background", workers=1, extra="eval_online = true")
    here = _train(tmp_path, "here", workers=0, extra="eval_online = true\neval_async = false")
    a, b = _evals(background), _evals(here)
    assert [(r["step"], r["actor"]) for r in a] == [(500, "online"), (500, "target"),
                                                   (1000, "online"), (1000, "target")]
    for x, y in zip(a, b, strict=True):
        assert (x["step"], x["actor"]) == (y["step"], y["actor"])
        assert x["pos_rmse_m"] == pytest.approx(y["pos_rmse_m"], rel=1e-6)
    # policy.pt holds the actor as it was at the evaluated step, not as it was when the
    # round came back: the same weights as the run that evaluated in the trainer
    p, q = torch.load(background / "policy.pt"), torch.load(here / "policy.pt")
    assert p["extra"]["step"] == q["extra"]["step"]
    for k in p["state_dict"]:
        torch.testing.assert_close(p["state_dict"][k], q["state_dict"][k])


def test_a_run_is_not_evaluated_twice_at_its_last_step(tmp_path):
    rows = _evals(_train(tmp_path, "once", steps=1000, eval_every=500, extra="eval_online = true"))
    assert [(r["step"], r["actor"]) for r in rows] == [
        (500, "online"), (500, "target"), (1000, "online"), (1000, "target")]


@pytest.mark.parametrize("background", [False, True])
def test_without_eval_target_a_round_flies_the_online_actor_alone(tmp_path, background):
    run = _train(tmp_path, "online", steps=1000, eval_every=500,
                 extra="eval_online = true\neval_target = false\naverage_rounds = 0"
                 + ("" if background else "\neval_async = false"))
    assert [(r["step"], r["actor"]) for r in _evals(run)] == [(500, "online"), (1000, "online")]
    assert torch.load(run / "policy.pt", weights_only=False)["extra"]["actor"] == "online"


@pytest.mark.parametrize("background", [False, True])
def test_the_default_rounds_fly_the_target_actor_alone(tmp_path, background):
    """The embedded default evaluates the Polyak-averaged target only: its rows, policy.pt and
    policy_last.pt are the target's."""
    assert resolve_config(None).train.eval_online is False
    run = _train(tmp_path, "target", steps=1000, eval_every=500,
                 extra="" if background else "eval_async = false")
    assert [(r["step"], r["actor"]) for r in _evals(run)] == [(500, "target"), (1000, "target")]
    for name in ("policy.pt", "policy_last.pt"):
        assert torch.load(run / name, weights_only=False)["extra"]["actor"] == "target", name


def test_a_round_with_no_actor_to_fly_is_refused(tmp_path, capsys):
    cfg = tmp_path / "none.toml"
    cfg.write_text(RUN.format(steps=1000, workers=1, eval_every=500, logdir=tmp_path / "logs",
                              extra="eval_online = false\neval_target = false"))
    assert main(["train", "--config", str(cfg), "--no-progress"]) == 2
    assert "eval_online and eval_target cannot both be false" in capsys.readouterr().err
    assert not (tmp_path / "logs").exists()


def test_evaluation_by_time_adds_rounds_between_the_step_cadence(tmp_path):
    rows = _evals(_train(tmp_path, "timed", steps=2000, eval_every=100_000,
                         extra="eval_every_s = 0.2\neval_async = false"))
    steps = sorted({r["step"] for r in rows})
    assert len(steps) >= 3 and steps[-1] == 2000  # timed rounds, then the final evaluation
    assert all(0 < s < 2000 for s in steps[:-1])


def _scaled_after_first_round(monkeypatch, module) -> None:
    """The real evaluation, its RMSE scaled by 1/100 and no crash from the second round on
    (the first round's actors are too young to be at any bar)."""
    real, calls = module.evaluate_actor, []

    def scaled(actor, *args):
        ev = real(actor, *args)
        calls.append(1)
        if len(calls) > 2:
            ev = {**ev, "crash_rate": 0.0, "pos_rmse_m": ev["pos_rmse_m"] / 100}
        return ev

    monkeypatch.setattr(module, "evaluate_actor", scaled)


@pytest.mark.parametrize("background", [False, True])
def test_until_bar_stops_at_the_first_evaluation_at_the_bar(tmp_path, capsys, monkeypatch,
                                                            background):
    # The patched function flies the rounds in the trainer and, forked, in the evaluation process.
    _scaled_after_first_round(monkeypatch, evaluator)
    run = _train(tmp_path, "bar", steps=5000, workers=1 if background else 0, eval_every=500,
                 extra="eval_online = true" + ("" if background else "\neval_async = false"),
                 flags=("--until-bar",))
    steps = [r["step"] for r in _evals(run)]
    assert "at the bar (no crash, pos RMSE <= 0.1 m) at step 1000" in capsys.readouterr().err
    last = torch.load(run / "checkpoints" / "last.pt", weights_only=False)["step"]
    if background:  # the round of step 1000 comes back while the run goes on
        assert steps[:4] == [500, 500, 1000, 1000] and 1000 < last <= 1500
    else:
        assert steps == [500, 500, 1000, 1000] and last == 1000
    assert resolve_config(str(run / "config.toml")).train.stop_at_bar


def test_a_resumed_run_past_the_bar_trains_on_without_announcing_it_again(tmp_path, capsys,
                                                                          monkeypatch):
    _scaled_after_first_round(monkeypatch, evaluator)  # every round from step 1000 on is at the bar
    run = _train(tmp_path, "bar", steps=2000, workers=0, eval_every=500,
                 extra="eval_online = true\neval_async = false", flags=("--until-bar",))
    capsys.readouterr()
    bar = torch.load(run / "checkpoints" / "last.pt", weights_only=False)["bar"]
    assert bar[0] == 1000 and bar[1] > 0.0  # [step, s into training]
    # The resumed leg keeps the run's stop_at_bar, but the leg that reached the bar stopped for it.
    assert main(["train", "--resume", str(run), "--no-progress"]) == 0
    err = capsys.readouterr().err
    assert "at the bar since step 1000" in err and ": at the bar (no crash" not in err
    assert "at the bar (no crash, pos RMSE <= 0.1 m) at step 1000, before the resume" in err
    ckpt = torch.load(run / "checkpoints" / "last.pt", weights_only=False)
    assert ckpt["step"] == 2000 and ckpt["bar"] == bar
    assert [r["step"] for r in _evals(run)][-2:] == [2000, 2000]  # both actors at the last step


@pytest.mark.parametrize("stop", [True, False])
def test_the_bar_needs_no_crash_and_the_rmse(stop):
    lines = []
    bar = BarWatch(0.1, clock=lambda: 7.0, stop=stop, announce=lines.append)
    bar.on_eval(10, EvalResult({}, [{"crash_rate": 0.125, "pos_rmse_m": 0.05},
                                    {"crash_rate": 0.0, "pos_rmse_m": 0.11}]))
    assert not bar.should_stop() and bar.reached is None and lines == []
    bar.on_eval(20, EvalResult({}, [{"crash_rate": 0.0, "pos_rmse_m": 0.2},
                                    {"crash_rate": 0.0, "pos_rmse_m": 0.1}]))
    bar.on_eval(30, EvalResult({}, [{"crash_rate": 0.0, "pos_rmse_m": 0.01}]))  # the first counts
    assert bar.should_stop() == stop and bar.reached == (20, 7.0)
    assert lines == ["step 20: at the bar (no crash, pos RMSE 0.100 <= 0.1 m), 7.0 s into training"]
    resumed = BarWatch(0.1, clock=lambda: 1.0, stop=stop, announce=lines.append)
    resumed.restore(20, 7.0)  # at the bar before the checkpoint it resumed from
    resumed.on_eval(30, EvalResult({}, [{"crash_rate": 0.0, "pos_rmse_m": 0.01}]))
    assert not resumed.should_stop() and resumed.reached == (20, 7.0) and len(lines) == 1


def test_evaluate_actor_summarises_an_eval_round():
    ev = evaluate_actor(_actor(), "hover:duration=1", 2, "quadrotor", "calm", {},
                        {"pos": 0.05, "att": 1.0})
    assert ev["episodes"] == 2 and 0.0 <= ev["crash_rate"] <= 1.0
    assert ev["pos_rmse_worst_m"] >= ev["pos_rmse_m"] > 0.0


def _never_crashing(monkeypatch, module) -> None:
    """The real evaluation with its crashes removed: every round is at a bar of 100 m."""
    real = module.evaluate_actor
    monkeypatch.setattr(module, "evaluate_actor",
                        lambda actor, *args: {**real(actor, *args), "crash_rate": 0.0})


@pytest.mark.parametrize("background", [False, True])
def test_rounds_after_the_bar_fly_the_mean_of_the_target_rounds(tmp_path, capsys, monkeypatch,
                                                                background):
    _never_crashing(monkeypatch, evaluator)
    extra = ("average_rounds = 2\nbar_rmse = 100.0\nkeep_policies = true"
             + ("" if background else "\neval_async = false"))
    run = _train(tmp_path, "avg", steps=2000, workers=1 if background else 0, extra=extra)
    assert [(r["step"], r["actor"]) for r in _evals(run)] == [
        (500, "target"), (1000, "average"), (1500, "average"), (2000, "average")]
    err = capsys.readouterr().err  # a full run says when it reached the bar, then at the end
    assert "step 500: at the bar (no crash, pos RMSE" in err
    assert "at the bar (no crash, pos RMSE <= 100 m) at step 500" in err
    ckpt = torch.load(run / "checkpoints" / "last.pt", weights_only=False)
    window = ckpt["average_window"]
    assert len(window) == 2  # the rounds at 1500 and 2000
    for k, v in ckpt["agent"]["actor_target"].items():  # the window's newest weights are the target actor's now
        torch.testing.assert_close(window[-1][k], v)
    last = torch.load(run / "policy_last.pt", weights_only=False)
    assert last["extra"]["actor"] == "average"
    for k, v in last["state_dict"].items():
        torch.testing.assert_close(v, (window[0][k] + window[1][k]) / 2)
    # the first average is of the bar round's target and the next round's: it differs from both
    first = torch.load(run / "rounds" / "policy-1000-average.pt", weights_only=False)["state_dict"]
    bar_round = torch.load(run / "rounds" / "policy-500-target.pt", weights_only=False)["state_dict"]
    assert any(not torch.equal(first[k], bar_round[k]) for k in first)
    # a resumed run goes on averaging the same window
    capsys.readouterr()
    cfg = resolve_config(str(run / "config.toml"))
    assert main(["train", "--resume", str(run), "--steps", "3000", "--no-progress"]) == 0
    assert "the averaging window (2 rounds)" in capsys.readouterr().err
    assert cfg.train.average_rounds == 2
    assert [r["actor"] for r in _evals(run)][-2:] == ["average", "average"]


@pytest.mark.parametrize("extra, message", [
    ("average_rounds = 2\neval_target = false\neval_online = true",
     "average_rounds averages the target actor's rounds: it needs eval_target = true"),
    ("average_rounds = 257", "average_rounds must be in 0..256, got 257"),
])
def test_an_average_it_cannot_take_is_refused(tmp_path, capsys, extra, message):
    cfg = tmp_path / "refused.toml"
    cfg.write_text(RUN.format(steps=1000, workers=1, eval_every=500, logdir=tmp_path / "logs",
                              extra=extra))
    assert main(["train", "--config", str(cfg), "--no-progress"]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "logs").exists()
