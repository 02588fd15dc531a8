"""Domain randomisation (`EnvConfig.randomize`, flightrl.envs.randomize) on the real JSBSim models:
the changes reach the physics, latency shifts actions by whole steps, seeds repeat the draws,
everything off is the nominal env bit for bit, replays rebuild randomised episodes, and the
robustness suite flies its perturbations."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from flightrl import flightlog
from flightrl.agents.policy_file import ENV_KEYS
from flightrl.control.registry import make_controller
from flightrl.envs.flight_env import EnvConfig, FlightEnv
from flightrl.envs.randomize import Randomization
from flightrl.envs.rollout import rollout
from flightrl.logs.replay import resimulate
from flightrl.training.config import from_dict, load_toml, merge, to_toml, tomllib

STILL = {"pos": 0.0, "att": 0.0, "vel": 0.0, "rates": 0.0}
# Every knob on but at its nominal value: must fly exactly as randomisation off.
IDENTITY = {"mass_scale": [1.0, 1.0], "inertia_scale": [1.0, 1.0], "thrust_scale": [1.0, 1.0],
            "motor_tau_scale": [1.0, 1.0], "latency_steps": [0, 0]}
ALL_ON = {"mass_scale": [0.8, 1.2], "inertia_scale": [0.9, 1.1], "thrust_scale": [0.9, 1.0],
          "motor_tau_scale": [0.8, 1.25], "latency_steps": [0, 2], "pos_noise": 0.02,
          "vel_noise": 0.05, "att_noise": 0.01, "rate_noise": 0.02, "gyro_bias": 0.01}


def _fly(env: FlightEnv, actions: np.ndarray, seed: int = 0):
    """Observations, rewards and true states of `actions` flown from reset(seed)."""
    obs, info = env.reset(seed=seed)
    out_obs, out_rew, out_state = [obs], [], [np.array(env.state.values)]
    for a in actions:
        obs, r, term, trunc, _ = env.step(a)
        out_obs.append(obs)
        out_rew.append(r)
        out_state.append(np.array(env.state.values))
        if term or trunc:
            break
    return np.array(out_obs), np.array(out_rew), np.array(out_state), info


def _pid_hover(aircraft: str, randomize: dict, seconds: float = 8.0) -> tuple[np.ndarray, FlightEnv]:
    """Mean control values (physical units) of the PID over the last 2 s of a still hover."""
    env = FlightEnv(aircraft=aircraft, manoeuvre=f"hover:duration={seconds}", init=STILL,
                    randomize=randomize)
    pid = make_controller("pid", env)
    log = rollout(env, pid, seed=1)
    assert not log.terminated, log.reason
    hover, up, down = env.action_span
    a = log.action[-int(2 * env.config.agent_hz):]
    u = np.where(a >= 0, hover + a * up, hover + a * down)
    return u.mean(axis=0), env


# ------------------------------------------------------------------------------ off by default
def test_everything_is_off_by_default():
    r = EnvConfig().randomize
    assert not r.enabled and not r.physical and not r.noisy
    env = FlightEnv(manoeuvre="hover:duration=1")
    _, info = env.reset(seed=0)
    assert env.randomization is None and "randomization" not in info
    assert env.measured_state is env.state
    env.close()


@pytest.mark.parametrize("aircraft", ["quadrotor", "rc-heli"])
def test_identity_randomisation_flies_bit_for_bit_as_off(aircraft):
    """The model's knobs at nominal (and the draws they cost) change nothing: observations,
    rewards and states equal the default env's, and so does the random stream's use."""
    rng = np.random.default_rng(3)
    kw = {"aircraft": aircraft, "manoeuvre": "figure-eight", "episode_s": 1.0,
          "wind": "dryden:w20=25,severity=3"}
    off = FlightEnv(**kw)
    on = FlightEnv(**kw, randomize=IDENTITY)
    actions = np.clip(rng.normal(0.0, 0.2, (int(off.max_steps), off.n_act)), -1, 1)
    for seed in (0, 5):
        a, b = _fly(off, actions, seed), _fly(on, actions, seed)
        for x, y in zip(a[:3], b[:3], strict=True):
            assert np.array_equal(x, y)
        assert a[3]["initial_state"] == b[3]["initial_state"]
    assert b[3]["randomization"]["mass_scale"] == 1.0
    off.close()
    on.close()


# -------------------------------------------------------------------- the changes reach physics
def test_heavier_quadrotor_hovers_on_a_higher_motor_command():
    """Thrust ~ command^2 and the PID's integral finds the trim: sqrt(1.2) x the nominal hover
    command for a 20 % heavier vehicle, sqrt(0.8) x for a 20 % lighter one."""
    nominal, env0 = _pid_hover("quadrotor", {})
    heavy, env = _pid_hover("quadrotor", {"mass_scale": [1.2, 1.2]})
    light, _ = _pid_hover("quadrotor", {"mass_scale": [0.8, 0.8]})
    assert np.allclose(heavy / nominal, np.sqrt(1.2), rtol=2e-3)
    assert np.allclose(light / nominal, np.sqrt(0.8), rtol=2e-3)
    assert env.sim.get("inertia/mass-slugs") == pytest.approx(1.2 * env0.sim.get("inertia/mass-slugs"))
    assert np.array_equal(env.hover, env0.hover)  # the env's hover command stays nominal


def test_heavier_helicopter_hovers_on_more_collective():
    nominal, _ = _pid_hover("rc-heli", {})
    heavy, _ = _pid_hover("rc-heli", {"mass_scale": [1.2, 1.2]})
    light, _ = _pid_hover("rc-heli", {"mass_scale": [0.8, 0.8]})
    assert heavy[0] > 1.1 * nominal[0] and light[0] < 0.9 * nominal[0]


def test_inertia_thrust_and_time_constant_reach_the_quadrotor_model():
    env = FlightEnv(manoeuvre="hover:duration=2", init=STILL, randomize={
        "inertia_scale": [1.3, 1.3], "thrust_scale": [[0.85, 0.85], [1, 1], [1, 1], [1, 1]],
        "motor_tau_scale": [[1, 1], [2, 2], [1, 1], [1, 1]]})
    nominal = env._perturb.nominal
    env.reset(seed=0)
    sim = env.sim
    inertia = [sim.get(f"inertia/i{a}-slugs_ft2") * 1.3558179 for a in ("xx", "yy", "zz")]
    assert np.allclose(inertia, 1.3 * np.array(nominal["inertia"]), rtol=1e-9)
    assert sim.get("inertia/mass-slugs") * 14.5939029 == pytest.approx(nominal["mass"], rel=1e-12)
    assert [sim.get("inertia/cg-x-in"), sim.get("inertia/cg-y-in"), sim.get("inertia/cg-z-in")] == [0, 0, 0]
    # Motors 0 and 1 spin alike after the spin-up; motor 0 makes 85 % of motor 2's thrust.
    t = [sim.get(f"motors/thrust-n[{i}]") for i in range(4)]
    assert t[0] / t[2] == pytest.approx(0.85, rel=1e-6)
    # A step of the command: motor 1 (time constant x2) covers less of it in one agent step,
    # 1 - exp(-20 / 70) vs 1 - exp(-20 / 35) of the way.
    s0 = [sim.get(f"motors/speed-norm[{i}]") for i in range(4)]
    env.step(np.full(4, 0.5))
    s1 = [sim.get(f"motors/speed-norm[{i}]") for i in range(4)]
    target = env.hover[0] + 0.5 * env.action_span[1][0]
    frac = [(b - a) / (target - a) for a, b in zip(s0, s1, strict=True)]
    assert frac[2] == pytest.approx(1 - np.exp(-20 / 35), abs=0.01)
    assert frac[1] == pytest.approx(1 - np.exp(-20 / 70), abs=0.01)
    env.close()


def test_rotor_pitch_and_servo_knobs_reach_the_helicopter_model():
    env = FlightEnv(aircraft="rc-heli", manoeuvre="hover:duration=2", init=STILL, randomize={
        "thrust_scale": [[0.85, 0.85], [1, 1]], "motor_tau_scale": [[2, 2], [1, 1]],
        "mass_scale": [1.1, 1.1], "inertia_scale": [0.8, 0.8]})
    nominal = env._perturb.nominal
    env.reset(seed=0)
    sim = env.sim
    assert sim.get("fcs/collective-pitch-rad") == pytest.approx(0.85 * sim.get("fcs/collective-pitch-cmd-rad"), rel=1e-6)
    assert sim.get("fcs/tail-pitch-rad") == pytest.approx(sim.get("fcs/tail-pitch-cmd-rad"), rel=1e-6)
    assert sim.get("fcs/collective-servo-c1") == 20.0 and sim.get("fcs/tail-servo-c1") == 66.7
    assert sim.get("inertia/mass-slugs") * 14.5939029 == pytest.approx(1.1 * nominal["mass"], rel=1e-9)
    inertia = [sim.get(f"inertia/i{a}-slugs_ft2") * 1.3558179 for a in ("xx", "yy", "zz")]
    assert np.allclose(inertia, 0.8 * np.array(nominal["inertia"]), rtol=1e-9)
    env.close()


def test_given_draws_do_not_outlive_their_episode():
    env = FlightEnv(manoeuvre="hover:duration=1", init=STILL)
    nominal_mass = env.sim.get("inertia/mass-slugs")
    _, info = FlightEnv(manoeuvre="hover:duration=1", randomize={"mass_scale": [1.2, 1.2]}).reset(seed=0)
    env.reset(seed=0, options={"randomization": info["randomization"]})
    assert env.sim.get("inertia/mass-slugs") == pytest.approx(1.2 * nominal_mass)
    env.reset(seed=0)
    assert env.sim.get("inertia/mass-slugs") == nominal_mass and env.randomization is None
    env.close()


# --------------------------------------------------------------------------------- latency
@pytest.mark.parametrize("lag", [1, 2])
def test_latency_delays_every_action_by_exactly_the_configured_steps(lag):
    """With a lag of L steps, actions a_0, a_1, ... fly exactly as 0 (hover) x L, a_0, a_1, ...
    without one; a shift of L - 1 or L + 1 does not."""
    rng = np.random.default_rng(0)
    on = FlightEnv(manoeuvre="hover:duration=1", randomize={"latency_steps": [lag, lag]})
    off = FlightEnv(manoeuvre="hover:duration=1")
    n = on.max_steps
    actions = np.clip(rng.normal(0.0, 0.3, (n, 4)), -1, 1)
    _, _, states, info = _fly(on, actions)
    assert info["randomization"]["latency_steps"] == lag

    def shifted(k):
        return np.concatenate([np.zeros((k, 4)), actions[:n - k]])

    assert np.array_equal(states, _fly(off, shifted(lag))[2])
    for k in (lag - 1, lag + 1):
        assert not np.array_equal(states, _fly(off, shifted(k))[2])
    # The observation's previous action is the one the agent gave, not the delayed one.
    on.reset(seed=0)
    on.step(actions[0])
    assert np.allclose(on.prev_action, actions[0])
    on.close()
    off.close()


# ------------------------------------------------------------------------------------ seeds
def test_same_seed_same_draws_and_the_nominal_start():
    env = FlightEnv(manoeuvre="hover:duration=1", randomize=ALL_ON)
    nominal = FlightEnv(manoeuvre="hover:duration=1")
    obs_a, a = env.reset(seed=7)
    obs_b, b = env.reset(seed=7)
    _, c = env.reset(seed=8)
    assert a["randomization"] == b["randomization"] != c["randomization"]
    assert np.array_equal(obs_a, obs_b)
    assert a["initial_state"] == nominal.reset(seed=7)[1]["initial_state"]
    d = a["randomization"]
    assert 0.8 <= d["mass_scale"] <= 1.2 and len(set(d["thrust_scale"])) == 4
    assert 0 <= d["latency_steps"] <= 2 and len(d["gyro_bias"]) == 3
    env.close()
    nominal.close()


# -------------------------------------------------------------------------------- sensor noise
def test_sensor_noise_changes_what_is_observed_not_what_is_flown():
    """The same actions give the same true states and rewards with and without noise; the
    observation and `measured_state` carry the noise (std as configured) and the gyro bias."""
    noise = {"pos_noise": 0.05, "vel_noise": 0.1, "att_noise": 0.02, "rate_noise": 0.03,
             "gyro_bias": 0.05}
    on = FlightEnv(manoeuvre="hover:duration=4", randomize=noise)
    off = FlightEnv(manoeuvre="hover:duration=4")
    actions = np.zeros((on.max_steps, 4))
    obs_on, rew_on, st_on, info = _fly(on, actions)
    obs_off, rew_off, st_off, _ = _fly(off, actions)
    assert np.array_equal(st_on, st_off) and np.array_equal(rew_on, rew_off)
    assert not np.allclose(obs_on, obs_off)
    on.reset(seed=0)
    dp, dw = [], []
    for a in actions:
        on.step(a)
        dp.append(on.measured_state.pos - on.state.pos)
        dw.append(on.measured_state.rates - on.state.rates)
        assert np.allclose(on.observation(), on.observation())  # observing again draws nothing
    dp, dw = np.array(dp), np.array(dw)
    assert np.allclose(dp.std(axis=0), 0.05, rtol=0.2)
    assert np.allclose(dw.mean(axis=0), info["randomization"]["gyro_bias"], atol=0.01)
    assert np.allclose(dw.std(axis=0), 0.03, rtol=0.2)
    on.close()
    off.close()


# ------------------------------------------------------------------------------ replay, logs
def test_replay_resimulates_a_randomised_episode_bit_for_bit(tmp_path):
    env = FlightEnv(manoeuvre="figure-eight:amplitude=2,period=8", randomize=ALL_ON)
    log = rollout(env, make_controller("pid", env), seed=3, controller="pid")
    env.close()
    assert log.ic["randomization"]["thrust_scale"] != [1.0] * 4
    log = flightlog.load(flightlog.save(log, tmp_path / "x.npz"))
    res = resimulate(log)
    assert res["ok"] and res["max_divergence"] == 0.0
    log.seed = None  # the stored draws (noise seed included) rebuild it without the seed
    assert resimulate(log)["max_divergence"] == 0.0


# ----------------------------------------------------------------------------- configuration
def test_toml_table_env_randomize_through_the_config_machinery(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text("[env.randomize]\nmass_scale = [0.8, 1.2]\n"
                    "thrust_scale = [[0.85, 0.85], [1, 1], [1, 1], [1, 1]]\n"
                    "latency_steps = [0, 1]\npos_noise = 0.02\n")
    cfg = merge(EnvConfig(), load_toml(path)["env"], "env")
    assert cfg.randomize.mass_scale == (0.8, 1.2) and cfg.randomize.latency_steps == (0, 1)
    assert cfg.randomize.thrust_scale[0] == (0.85, 0.85)
    again = from_dict(EnvConfig, {"randomize": load_toml(path)["env"]["randomize"]})
    assert again.randomize == cfg.randomize
    assert "[randomize]" in to_toml(cfg)
    assert merge(EnvConfig(), tomllib.loads(to_toml(cfg))).randomize == cfg.randomize


def test_the_robust_hover_experiment_config_parses():
    from pathlib import Path

    data = load_toml(Path(__file__).resolve().parent.parent / "configs/experiments/hover-robust.toml")
    cfg = merge(EnvConfig(), data["env"], "env")
    assert cfg.randomize.physical and cfg.randomize.noisy and cfg.randomize.latency_steps


@pytest.mark.parametrize("bad, match", [
    ({"mass_scale": [1.2]}, "mass_scale must be a range"),
    ({"mass_scale": [1.2, 0.8]}, "lo <= hi"),
    ({"thrust_scale": [0.5, 3.0]}, "thrust_scale"),
    ({"latency_steps": [0, 1000]}, "latency_steps"),
    ({"pos_noise": -1.0}, "pos_noise"),
    ({"thrust_scale": [[1, 1], [1, 1]]}, "2 ranges, aircraft 'quadrotor' has 4 motors"),
])
def test_bad_randomisation_is_refused_naming_the_field(bad, match):
    with pytest.raises(ValueError, match=match):
        FlightEnv(manoeuvre="hover:duration=1", randomize=bad)


def test_randomisation_is_a_training_setting_not_the_policy_interface():
    assert "randomize" not in ENV_KEYS
    from flightrl.training.offpolicy import policy_env_settings

    cfg = dataclasses.replace(EnvConfig(), randomize=Randomization(mass_scale=(0.8, 1.2)))
    assert "randomize" not in policy_env_settings(cfg)


# ------------------------------------------------------------------------- robustness suite
def test_robustness_suite_entries_fly_their_perturbations(tmp_path):
    from flightrl.evaluation.runner import run_suite
    from flightrl.evaluation.suites import SUITES

    entries = SUITES["robustness"]
    assert {e.id[:2] for e in entries} == {"RH", "RF", "RX"}
    assert all(isinstance(e.env.get("randomize", {}), dict) for e in entries)
    res = run_suite("pid", "robustness", episodes=1, only=["RH1"], out_dir=tmp_path)
    rec = res["manoeuvres"]["RH1"]
    assert rec["env"] == {"randomize": {"mass_scale": [1.2, 1.2]}}
    log = flightlog.load(tmp_path / rec["episodes"][0]["flight_log"])
    assert log.ic["randomization"]["mass_scale"] == 1.2
    assert rec["aggregate"]["success_count"] == 1
