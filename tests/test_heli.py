"""Helicopters: the rc-heli model, its spec and governor, the classical baseline, envs."""

import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest

import flightrl  # noqa: F401  (registers the envs)
from flightrl.control.heli import HeliController
from flightrl.control.registry import make_controller
from flightrl.envs import FlightEnv
from flightrl.sim.aircraft import AIRCRAFT, RC_HELI, HelicopterSpec
from flightrl.sim.jsbsim import InitialState, Simulator

HOVER_20S = {"aircraft": "rc-heli", "manoeuvre": "hover:duration=20", "origin_agl": 10.0,
             "init": {"pos": 0.0, "att": 0.0, "vel": 0.0, "rates": 0.0}}


def _fly(env, controller, seed=0):
    """Fly one episode with `controller`; per-step position errors (m), rotor rpm, last info."""
    env.reset(seed=seed)
    controller.reset()
    errors, rpm = [], []
    while True:
        _, _, term, trunc, info = env.step(controller.act(env))
        errors.append(info["pos_error"])
        rpm.append(env.sim.get("propulsion/engine[0]/rotor-rpm"))
        if term or trunc:
            return np.array(errors), np.array(rpm), info


@pytest.fixture(scope="module")
def sim():
    return Simulator("rc-heli", sim_hz=1000.0, origin_agl=10.0)


def test_rc_heli_loads_with_nothing_printed():
    code = "import flightrl.sim.jsbsim; flightrl.sim.jsbsim.Simulator('rc-heli')"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout == "" and out.stderr == ""


def test_rc_heli_spec_is_registered_and_trims(sim):
    assert AIRCRAFT["rc-heli"] is RC_HELI and isinstance(RC_HELI, HelicopterSpec)
    m = RC_HELI.heli_model(sim)
    weight = m.mass * m.g
    assert m.mass == pytest.approx(5.0, rel=1e-3)
    assert abs(np.linalg.norm(m.force) - weight) < 0.01 * weight  # trimmed thrust carries it
    assert 0.1 < m.hover[0] < 0.4  # ~3 deg of collective
    assert np.all(np.abs(m.hover[1:3]) < 0.1) and 0.0 < m.hover[3] < 0.5  # tail balances torque
    # Control sense: + lateral rolls right (+x FLU), + longitudinal noses down (+y FLU),
    # + tail yaws nose right (-z FLU); the rotor damps the body rates.
    assert m.gains[1, 1] > 0 and m.gains[2, 2] > 0 and m.gains[3, 3] < 0
    assert np.all(np.diag(m.rate_damping) < 0)


def test_negative_collective_gives_downward_thrust(sim):
    m = RC_HELI.heli_model(sim)
    up = np.interp(1.0, m.collective, m.thrust)
    down = np.interp(-1.0, m.collective, m.thrust)
    assert up > 4 * m.mass * m.g  # plenty of thrust for aerobatics
    assert down < -4 * m.mass * m.g  # symmetric blades: inverted flight has the same authority
    assert down == pytest.approx(-up, rel=0.02)


def _collective_step(sim, collective: float, governor: bool) -> np.ndarray:
    """Hover, then a step to `collective` in free flight for 2 s; rotor rpm every step."""
    m = RC_HELI.heli_model(sim)
    controls = dict(zip(RC_HELI.control_props, m.hover.tolist(), strict=True))
    RC_HELI.reset(sim, InitialState(pos=np.array([0.0, 0.0, 20.0])), controls)
    if not governor:  # freeze the throttle at its hover value
        sim.set("fcs/throttle-cmd-norm[0]", sim.get("fcs/throttle-demand-norm"))
        sim.set("fcs/governor-active-norm", 0.0)
    sim.set("fcs/collective-cmd-norm", collective)
    rpm = []
    for _ in range(2000):
        sim.step()
        rpm.append(sim.get("propulsion/engine[0]/rotor-rpm"))
    return np.array(rpm)


@pytest.mark.parametrize("collective", [1.0, -1.0])
def test_governor_holds_rpm_within_5_percent_through_full_collective_step(sim, collective):
    rpm = _collective_step(sim, collective, governor=True)
    assert np.all(np.abs(rpm / RC_HELI.nominal_rpm - 1.0) < 0.05)
    assert abs(rpm[-1] / RC_HELI.nominal_rpm - 1.0) < 0.01
    # Without the governor the same step drags the rotor down well beyond 5 %.
    free = _collective_step(sim, collective, governor=False)
    assert free.min() < 0.95 * RC_HELI.nominal_rpm


def test_make_controller_picks_the_helicopter_baseline():
    env = FlightEnv(aircraft="rc-heli")
    env.reset(seed=0)
    assert isinstance(make_controller("pid", env), HeliController)


def test_pid_holds_hover_within_0p2_m_rms_for_20_s():
    env = FlightEnv(**HOVER_20S)
    errors, rpm, info = _fly(env, make_controller("pid", env))
    assert info["termination"] == "" and len(errors) == 1000
    rms = float(np.sqrt(np.mean(errors**2)))
    assert rms < 0.2, f"hover RMS {rms:.3f} m"
    assert np.all(np.abs(rpm / 1800.0 - 1.0) < 0.01)


def test_pid_holds_hover_from_random_offsets():
    env = FlightEnv(aircraft="rc-heli", manoeuvre="hover:duration=10", origin_agl=10.0,
                    init={"pos": 0.5, "att": 10.0, "vel": 0.3, "rates": 0.3})
    ctl = make_controller("pid", env)
    for seed in range(3):
        errors, _, info = _fly(env, ctl, seed)
        assert info["termination"] == ""
        assert errors[-100:].max() < 0.1  # settled in the last 2 s


def test_pid_flies_inverted_hover():
    env = FlightEnv(aircraft="rc-heli", manoeuvre="inverted-hover:inverted_time=6", origin_agl=10.0,
                    init={"pos": 0.0, "att": 0.0, "vel": 0.0, "rates": 0.0})
    ctl = make_controller("pid", env)
    env.reset(seed=0)
    ctl.reset()
    up, errors = [], []
    while True:
        _, _, term, trunc, info = env.step(ctl.act(env))
        up.append(env.state.rot[2, 2])  # body z . world up
        errors.append(info["pos_error"])
        if term or trunc:
            break
    assert info["termination"] == ""
    up, errors = np.array(up), np.array(errors)
    inverted = up < -0.95
    assert inverted.sum() * env.dt > 5.0  # upside down for more than 5 s
    assert errors[inverted].max() < 1.5  # position held while inverted
    assert env.sim.get("fcs/collective-cmd-norm") > 0  # upright again at the end


@pytest.mark.parametrize("env_id", ["flightrl/HeliHover-v0", "flightrl/HeliTrack-v0"])
def test_heli_envs_observe_rotor_speed(env_id):
    env = gym.make(env_id).unwrapped
    obs, _ = env.reset(seed=0)
    names = [n for n, _, _ in env.obs_layout]
    assert names[-2:] == ["prev_action", "rotor_speed"] and env.n_act == 4
    i0, i1 = env.obs_layout[-1][1:]
    assert abs(obs[i0:i1][0]) < 0.01  # rotor at its nominal speed when the episode starts
    assert env.state.pos[2] == pytest.approx(env.initial_state.pos[2])


@pytest.mark.parametrize("bad", [
    np.array([np.nan, 0, 0, 0]), np.array([0, np.inf, 0, 0]), np.zeros(3), np.zeros((1, 4)),
    np.array(["a", "b", "c", "d"]), "hover", None,
])
def test_heli_bad_actions_raise_value_error(bad):
    env = gym.make("flightrl/HeliHover-v0").unwrapped
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.step(bad)


# ------------------------------------------------------------------------------------ AH-1S
@pytest.fixture(scope="module")
def ah1s_env():
    return FlightEnv(aircraft="ah1s", manoeuvre="hover:duration=30",
                     init={"pos": 0.0, "att": 0.0, "vel": 0.0, "rates": 0.0})


def test_ah1s_startup_trims_on_the_ground_lifts_off_and_snapshots_hover(ah1s_env):
    from flightrl.sim.aircraft import AH1S

    s = AH1S.startup
    assert s["ground_trim"] is True
    assert s["rotor_rpm_on_ground"] > 0.97 * AH1S.nominal_rpm  # spooled up by its governor
    assert s["hover_max_horizontal_error_m"] < 0.5 and s["hover_max_vertical_error_m"] < 0.5
    assert ah1s_env.sim.origin_agl >= AH1S.min_hover_agl  # hover point raised clear of the skids
    m = AH1S.heli_model(ah1s_env.sim)
    np.testing.assert_allclose(ah1s_env.hover, m.hover)
    assert 0.3 < m.hover[0] < 0.8


def test_ah1s_pid_hover_holds_3_ft_horizontal_2_ft_vertical_for_30_s(ah1s_env):
    env = ah1s_env
    ctl = make_controller("pid", env)
    assert isinstance(ctl, HeliController)
    env.reset(seed=0)
    ctl.reset()
    err = []
    while True:
        _, _, term, trunc, info = env.step(ctl.act(env))
        err.append(env.state.pos - env.reference_at(env.step_index)[0])
        if term or trunc:
            break
    err = np.array(err) / 0.3048  # ft
    assert info["termination"] == "" and len(err) * env.dt == pytest.approx(30.0)
    assert np.linalg.norm(err[:, :2], axis=1).max() <= 3.0
    assert np.abs(err[:, 2]).max() <= 2.0


def test_ah1s_env_is_deterministic_after_a_different_history(ah1s_env):
    env = ah1s_env
    acts = np.random.default_rng(1).uniform(-0.3, 0.3, (30, 4)).astype(np.float32)

    def run():
        obs, _ = env.reset(seed=7)
        out = [obs.tobytes()]
        for a in acts:
            obs, r, *_ = env.step(a)
            out.append((obs.tobytes(), r))
        return out

    first = run()
    env.reset(seed=3)
    for _ in range(20):
        env.step(env.action_space.sample())
    assert run() == first
