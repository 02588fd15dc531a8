"""`flightrl replay`: re-simulation, .rrd files of a directory, serve mode, buffer prefill,
render_mode="rerun", CLI errors. No viewer is ever spawned (save / serve on a free port only)."""

from __future__ import annotations

import dataclasses
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import flightrl  # noqa: F401 - registers the env ids
from flightrl import flightlog
from flightrl.agents.replay import ReplayBuffer
from flightrl.cli import main
from flightrl.envs import ENV_IDS, EnvConfig, FlightEnv, RewardWeights
from flightrl.evaluation.fly import fly
from flightrl.logs.replay import (
    TOLERANCE,
    initial_state_from_log,
    prefill_buffer,
    replay,
    resimulate,
)
from flightrl.viz.rerun import read_rrd_column, read_rrd_info, read_rrd_summary

SEEDS = (3, 4)
WIND = "dryden:w20=25,severity=3"  # random wind: the seed must reproduce it


@pytest.fixture(scope="module")
def flights(tmp_path_factory) -> Path:
    """Two short PID hover flights in gusty wind, in <dir>/flights/."""
    out = tmp_path_factory.mktemp("fly")
    for s in SEEDS:
        fly(manoeuvre="hover:duration=2", wind=WIND, seed=s, out=out, quiet=True)
    return out


def _files(flights: Path) -> list[Path]:
    files = sorted((flights / "flights").glob("*.npz"))
    assert len(files) == len(SEEDS)
    return files


def test_resimulate_is_exact(flights):
    for f in _files(flights):
        res = resimulate(flightlog.load(f))
        assert res["ok"] and res["first_step"] is None
        assert res["max_divergence"] <= TOLERANCE
        assert set(res["per_field"]) == {"pos", "vel", "quat", "rates", "reward"}


def test_tampered_action_is_reported_with_its_step(flights, tmp_path, capsys):
    log = flightlog.load(_files(flights)[0])
    k = 37
    log.action[k, 0] = np.clip(log.action[k, 0] + 0.2, -1, 1)
    res = resimulate(log)
    assert not res["ok"] and res["first_step"] == k and res["max_divergence"] > TOLERANCE
    bad = flightlog.save(log, tmp_path / "tampered.npz")
    capsys.readouterr()
    assert main(["replay", str(bad), "--resimulate", "--rerun", "off"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and f"first at step {k}" in err and "tampered" in err


def test_replay_directory_writes_one_rrd_per_flight(flights, tmp_path, capsys):
    rows = replay(flights, out=tmp_path, resimulate=True)
    table = capsys.readouterr().out
    assert [r["name"] for r in rows] == [f.stem for f in _files(flights)]
    assert "divergence" in table and all(r["name"] in table for r in rows)
    rrds = sorted((tmp_path / "rerun").glob("*.rrd"))
    assert len(rrds) == 2
    for row, rrd, f in zip(rows, rrds, _files(flights), strict=True):
        log = flightlog.load(f)
        assert row["resim"]["ok"] and Path(row["rrd"]) == rrd
        summary = read_rrd_summary(rrd)
        for entity in ("/world/vehicle", "/world/reference", "/plots/pos_error", "/plots/action"):
            assert summary[entity] == log.n_steps, entity
        assert summary["/world/path/flown/head"] == log.n_steps  # a trail that grows with time
        assert summary["/world/termination"] == 1  # from the last step on
        info = read_rrd_info(rrd)
        assert info["has_blueprint"] and ("3D", "/world") in info["views"]
        pos = read_rrd_column(rrd, "/world/vehicle", "Transform3D:translation")
        np.testing.assert_allclose(pos, log.pos, rtol=1e-6, atol=1e-6)  # float32 storage


def test_default_out_is_the_run_directory(flights):
    rows = replay(_files(flights)[0], quiet=True)
    assert Path(rows[0]["rrd"]).parent == flights / "rerun"


def test_serve_mode_starts_and_stops_without_waiting(flights):
    rows = replay(_files(flights)[0], rerun="serve", port=0, speed=1000.0, wait=False, quiet=True)
    assert rows[0]["rrd"] is None and rows[0]["steps"] == 100
    m = fly(manoeuvre="hover:duration=1", rerun="serve", port=0, out=flights / "served",
            quiet=True, wait=False)
    assert "pos_rmse_m" in m


def test_prefill_uses_the_current_task(flights):
    files = _files(flights)
    # The current task differs from the logged one: other reward weights and look-ahead.
    cfg = EnvConfig(manoeuvre="hover:duration=2", wind=WIND, lookahead=3,
                    reward=RewardWeights(alive=0.5, pos=3.0, vel=0.2, smooth=0.0))
    probe = FlightEnv(config=cfg)
    obs_dim = probe.observation_space.shape[0]
    assert obs_dim != 43
    buf = ReplayBuffer(obs_dim=obs_dim, act_dim=4, capacity=1000, n_envs=2)
    n = prefill_buffer(buf, flights, cfg)
    logs = [flightlog.load(f) for f in files]
    assert n == sum(lg.n_steps for lg in logs) == buf.n_valid
    for lane, lg in enumerate(logs):  # flight i -> lane i (shortest lane first)
        obs, _ = probe.reset(seed=lg.seed, options={"initial_state": initial_state_from_log(lg)})
        rewards, observations = [], [obs]
        for a in lg.action:
            obs, r, term, trunc, _ = probe.step(a)
            rewards.append(r)
            observations.append(obs)
        steps = lg.n_steps
        np.testing.assert_allclose(buf.reward[:steps, lane], rewards, rtol=1e-6)
        np.testing.assert_array_equal(buf.obs[:steps, lane], np.array(observations[:-1]))
        np.testing.assert_array_equal(buf.next_obs[:steps, lane], np.array(observations[1:]))
        np.testing.assert_array_equal(buf.action[:steps, lane], lg.action.astype(np.float32))
        assert buf.done[steps - 1, lane] and not buf.terminated[steps - 1, lane]
        assert not buf.done[: steps - 1, lane].any()
        # the logged rewards were those of the other task
        assert not np.allclose(lg.reward, rewards)
    probe.close()


def test_prefill_replays_logs_from_their_start_even_with_random_starts(flights):
    """A training env with random_start still re-simulates each logged flight from t = 0."""
    files = _files(flights)
    cfg = EnvConfig(manoeuvre="circle:radius=1,speed=1,ramp=0.5,hold=0", wind=WIND,
                    random_start=0.5)
    buf = ReplayBuffer(obs_dim=43, act_dim=4, capacity=1000, n_envs=2)
    n = prefill_buffer(buf, flights, cfg)
    assert n == sum(flightlog.load(f).n_steps for f in files)
    lg = flightlog.load(files[0])
    ic = {"initial_state": initial_state_from_log(lg)}
    randomised = FlightEnv(config=cfg)
    randomised.reset(seed=lg.seed, options=ic)
    assert randomised.step_index > 0  # this seed would start part-way along the circle
    probe = FlightEnv(config=dataclasses.replace(cfg, random_start=0.0))
    obs, _ = probe.reset(seed=lg.seed, options=ic)
    np.testing.assert_array_equal(buf.obs[0, 0], obs)
    probe.close()


def test_prefill_checks_the_buffer_shape(flights):
    cfg = EnvConfig(manoeuvre="hover:duration=2", lookahead=3)  # obs 37
    buf = ReplayBuffer(obs_dim=43, act_dim=4, capacity=100)
    with pytest.raises(ValueError, match="obs 37"):
        prefill_buffer(buf, flights, cfg)


def test_render_mode_rerun_writes_one_rrd_per_episode(tmp_path):
    env = FlightEnv(manoeuvre="hover:duration=1", render_mode="rerun",
                    render_kwargs={"directory": tmp_path, "name": "r"})
    lengths = []
    for ep in range(2):
        env.reset(seed=ep)
        n, done = 0, False
        while not done:
            _, _, term, trunc, _ = env.step(np.zeros(4))
            n += 1
            done = term or trunc
            if n % 20 == 0:
                env.render()  # live chunk into the open recording
        lengths.append(n)
    env.reset(seed=9)
    for _ in range(7):  # an episode cut short by close()
        env.step(np.zeros(4))
    env.close()
    env.close()  # idempotent
    rrds = sorted(tmp_path.glob("*.rrd"))
    assert [p.name for p in rrds] == ["r_ep0000.rrd", "r_ep0001.rrd", "r_ep0002.rrd"]
    for rrd, n in zip(rrds, lengths + [7], strict=True):
        assert read_rrd_summary(rrd)["/world/vehicle"] == n


def test_rerun_recorder_wrapper_records_what_render_mode_records(tmp_path):
    """The wrapper (on an env made without render_mode) and render_mode="rerun" write the
    same steps; the wrapper's log matches a plain rollout's."""
    from flightrl.envs.recording import RerunRecorder

    env = RerunRecorder(gym.make("flightrl/QuadHover-v0", manoeuvre="hover:duration=0.5"),
                        directory=tmp_path / "w", name="w")
    direct = FlightEnv(config=env.unwrapped.config, render_mode="rerun",
                       render_kwargs={"directory": tmp_path / "d", "name": "d"})
    for e in (env, direct):
        e.reset(seed=4)
        while not any(e.step(np.full(4, 0.1))[2:4]):
            pass
        e.close()
    (w,) = (tmp_path / "w").glob("*.rrd")
    (d,) = (tmp_path / "d").glob("*.rrd")
    assert read_rrd_summary(w) == read_rrd_summary(d)
    np.testing.assert_array_equal(read_rrd_column(w, "/plots/pos_error", "Scalars:scalars"),
                                  read_rrd_column(d, "/plots/pos_error", "Scalars:scalars"))


def test_render_mode_rerun_passes_check_env(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    env_id = sorted(ENV_IDS)[0]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env = gym.make(env_id, render_mode="rerun")
        check_env(env.unwrapped)
        env.close()
    assert all(p.suffix == ".rrd" for p in (tmp_path / "logs" / "render").glob("*"))
    with pytest.raises(ValueError, match="render_kwargs"):
        FlightEnv(render_mode="rerun", render_kwargs={"directry": "x"})


def test_cli_errors_are_one_line_exit_2(tmp_path, flights, capsys):
    not_rrd = tmp_path / "notes.rrd"
    not_rrd.write_text("not a recording\n")
    corrupt = tmp_path / "corrupt.npz"
    corrupt.write_bytes(_files(flights)[0].read_bytes()[:400])
    capsys.readouterr()
    for path, what in ((not_rrd, "not a valid Rerun .rrd"), (corrupt, "not a flightrl flight log")):
        assert main(["replay", str(path)]) == 2
        err = capsys.readouterr().err
        assert err.startswith("flightrl: error: ") and err.count("\n") == 1 and what in err
    assert main(["replay", str(tmp_path / "missing.npz")]) == 2
    assert "no such" in capsys.readouterr().err
