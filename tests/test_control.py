"""The classical baseline flies the model: the proof that the quadrotor is flyable."""

import numpy as np
import pytest

from flightrl.control.pid import PIDController
from flightrl.control.registry import make_controller
from flightrl.envs import FlightEnv
from flightrl.envs.rollout import rollout
from flightrl.sim.jsbsim import InitialState


@pytest.mark.parametrize("offset", [[1.0, 0.0, 0.0], [0.0, -0.6, 0.8], [-0.577, 0.577, -0.577]])
def test_pid_holds_hover_within_5cm_rms_after_1m_offset(offset):
    env = FlightEnv(manoeuvre="hover:duration=15")
    ctl = PIDController(env)
    env.reset(seed=0, options={"initial_state": InitialState(pos=np.array(offset))})
    assert np.linalg.norm(env.state.pos) == pytest.approx(1.0, abs=0.01)
    ctl.reset()
    errors = []
    for _ in range(env.max_steps):
        _, _, term, trunc, info = env.step(ctl())
        errors.append(info["pos_error"])
        assert not term, info["termination"]
    last_10s = np.array(errors[-500:])
    assert np.sqrt(np.mean(last_10s**2)) <= 0.05


def test_pid_tracks_figure_eight_through_the_action_interface():
    env = FlightEnv(manoeuvre="figure-eight:amplitude=2,period=8")
    log = rollout(env, make_controller("pid", env), seed=1, controller="pid")
    assert log.truncated and not log.terminated
    err = np.linalg.norm(log.pos - log.ref_pos, axis=1)
    assert np.sqrt(np.mean(err**2)) < 0.25
    assert np.all(np.abs(log.action) <= 1.0)


def test_unknown_controller_lists_available():
    with pytest.raises(ValueError, match="available: pid"):
        make_controller("lqr", FlightEnv())
