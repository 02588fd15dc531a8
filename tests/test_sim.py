"""The JSBSim wrapper and our quadrotor model: silent loading, frames, physics facts."""

import subprocess
import sys

import numpy as np
import pytest

from flightrl import frames
from flightrl.sim.aircraft import QUADROTOR, get_aircraft
from flightrl.sim.jsbsim import InitialState, Simulator

HOVER = {p: 0.5 for p in QUADROTOR.control_props}


@pytest.fixture(scope="module")
def sim():
    return Simulator("quadrotor", sim_hz=1000)


def test_loading_prints_nothing():
    code = (
        "from flightrl.sim.jsbsim import InitialState, Simulator\n"
        "s = Simulator('quadrotor', 1000)\n"
        "s.reset(InitialState(), {'fcs/motor-cmd-norm[0]': 0.5}, 0.1)\n"
        "s.step(100)\n"
    )
    r = subprocess.run([sys.executable, "-W", "error", "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert r.stdout == "" and r.stderr == ""


def test_loading_prints_nothing_where_sys_stdout_is_replaced(capsys):
    """jsbsim's Python module writes its banner through sys.stdout: Jupyter and pytest replace it."""
    Simulator("quadrotor", 1000)
    out, err = capsys.readouterr()
    assert out == "" and err == ""


def test_unknown_model_lists_available():
    with pytest.raises(ValueError, match="quadrotor.*ah1s"):
        Simulator("no-such-plane")
    with pytest.raises(ValueError, match="available: quadrotor"):
        get_aircraft("no-such-plane")


def test_bundled_model_loads_by_name():
    s = Simulator("ah1s", sim_hz=200, origin_agl=10.0)
    st = s.reset(InitialState())
    assert abs(st.agl - 10.0) < 0.05


def test_initial_conditions_round_trip(sim):
    q = frames.quat_from_euler(0.2, -0.3, 1.0)
    ic = InitialState(pos=np.array([1.0, -2.0, 0.5]), vel=np.array([0.3, -0.2, 0.1]), quat=q,
                      rates=np.array([0.1, -0.2, 0.3]))
    st = sim.reset(ic, HOVER, 0.3)
    np.testing.assert_allclose(st.pos, ic.pos, atol=1e-5)
    np.testing.assert_allclose(st.vel, ic.vel, atol=1e-9)
    np.testing.assert_allclose(st.quat, q, atol=1e-9)
    np.testing.assert_allclose(st.rates, ic.rates, atol=1e-9)
    np.testing.assert_allclose(st.rot, frames.quat_to_rotmat(q), atol=1e-9)
    assert sim.get("motors/speed-norm[0]") == pytest.approx(0.5, abs=1e-3)  # spinning at start


def test_enu_flu_conventions(sim):
    """Nose east, rolled 30 deg right-side-down: body y (left) points up-ish north."""
    st = sim.reset(InitialState(quat=frames.quat_from_euler(0.0, 0.0, np.pi / 2)), HOVER, 0.3)
    np.testing.assert_allclose(st.rot[:, 0], [0, 1, 0], atol=1e-9)  # yaw 90 deg: nose north
    sim.reset(InitialState(vel=np.array([1.0, 0, 0])), HOVER, 0.3)
    sim.step(100)
    assert sim.state().pos[0] > 0.09  # moving east increases x
    st = sim.reset(InitialState(), HOVER, 0.3)
    assert st.specific_force[2] == pytest.approx(9.78, abs=0.05)  # thrust holds the weight, up


def test_quadrotor_physical_facts(sim):
    phys = QUADROTOR.physics(sim)
    assert phys["mass"] == pytest.approx(1.4, rel=1e-3)
    np.testing.assert_allclose(phys["inertia"], [0.019, 0.019, 0.025], rtol=1e-3)
    tw = 4 * phys["max_thrust"] / (phys["mass"] * phys["g"])
    assert 3.5 <= tw <= 4.5


def test_motor_spin_up_lag_is_tens_of_ms(sim):
    sim.reset(InitialState(pos=np.array([0, 0, 20.0])), HOVER, 0.3)
    for p in QUADROTOR.control_props:
        sim.set(p, 1.0)
    speeds = []
    for _ in range(200):
        sim.step(1)
        speeds.append(sim.get("motors/speed-norm[0]"))
    t63 = (np.argmax(np.array(speeds) > 0.5 + 0.632 * 0.5) + 1) * 1e-3
    assert 0.02 <= t63 <= 0.06


def test_yaw_from_rotor_drag_and_bounded_rates(sim):
    sim.reset(InitialState(pos=np.array([0, 0, 50.0])), HOVER, 0.3)
    # Speed up the CCW pair (front-right, rear-left): the body yaws clockwise (negative r).
    for i, v in enumerate([0.6, 0.6, 0.4, 0.4]):
        sim.set(f"fcs/motor-cmd-norm[{i}]", v)
    sim.step(500)
    assert sim.state().rates[2] < -0.5
    # A large unbalanced roll command saturates at a finite rate thanks to rotor damping.
    sim.reset(InitialState(pos=np.array([0, 0, 200.0])), HOVER, 0.3)
    for i, v in enumerate([0.2, 0.8, 0.8, 0.2]):
        sim.set(f"fcs/motor-cmd-norm[{i}]", v)
    peak = 0.0
    for _ in range(300):
        sim.step(10)
        peak = max(peak, abs(sim.state().rates[0]))
    assert 5.0 < peak < 60.0


def test_health_detects_ground_contact(sim):
    sim.reset(InitialState(pos=np.array([0, 0, -1.5])), {p: 0.0 for p in QUADROTOR.control_props})
    for _ in range(300):
        sim.step(10)
        if sim.state().fault:
            break
    assert sim.state().fault == "ground contact"
