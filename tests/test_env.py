"""FlightEnv: Gymnasium API compliance, determinism, robustness and bad input."""

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import flightrl
from flightrl import frames
from flightrl.envs import DISCRETE_ENV_IDS, ENV_IDS, FlightEnv
from flightrl.manoeuvres import make, save_csv


@pytest.mark.parametrize("env_id", sorted(ENV_IDS) + sorted(DISCRETE_ENV_IDS))
def test_check_env_passes_without_warnings(env_id):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env = gym.make(env_id)
        check_env(env.unwrapped)
    if env_id in ENV_IDS:  # the discrete-control envs (tests/test_discrete.py) have no obs_layout
        assert env.observation_space.shape == (sum(e - s for _, s, e in env.unwrapped.obs_layout),)


def _actions(n, seed):
    return np.random.default_rng(seed).uniform(-0.3, 0.3, (n, 4)).astype(np.float32)


@pytest.mark.parametrize("env_id", sorted(ENV_IDS))
def test_same_seed_same_actions_bitwise_identical(env_id):
    env_a, env_b = gym.make(env_id), gym.make(env_id)
    env_b.reset(seed=123)  # a different history (episodes, crashes, resets) must not matter
    env_b.action_space.seed(0)
    for _ in range(300):
        _, _, term, trunc, _ = env_b.step(env_b.action_space.sample())
        if term or trunc:
            env_b.reset()
    acts = _actions(60, 1)
    oa, _ = env_a.reset(seed=7)
    ob, _ = env_b.reset(seed=7)
    assert oa.tobytes() == ob.tobytes()
    for a in acts:
        ra = env_a.step(a)
        rb = env_b.step(a)
        assert ra[0].tobytes() == rb[0].tobytes() and ra[1:] == rb[1:]  # info too, exactly
        if ra[2] or ra[3]:
            break
    o1, _ = env_a.reset(seed=8)
    o2, _ = env_b.reset(seed=9)
    assert o1.tobytes() != o2.tobytes()


@pytest.mark.parametrize("env_id", ["flightrl/QuadHover-v0", "flightrl/HeliHover-v0"])
def test_a_seeded_reset_forgets_any_history(env_id):
    """JSBSim's initial condition carries a round-off wind that depends on every earlier reset;
    it once made the air-relative state, and 1 in 20 rewards' last bit, depend on history."""
    env = gym.make(env_id).unwrapped
    fdm = env.sim.fdm
    names = [line.split()[0] for line in fdm.query_property_catalog("").splitlines()
             if line.strip() and not line.startswith(("ic/", "simulation/frame", "atmosphere/psiw"))]

    def seeded_step():
        env.reset(seed=123)
        out = env.step(np.full(env.n_act, 0.1))
        return out, np.array([fdm[n] for n in names])

    first, first_props = seeded_step()
    rng = np.random.default_rng(0)
    for _ in range(8):  # different histories, each followed by the same seeded step
        env.reset(seed=int(rng.integers(1000)))
        for _ in range(int(rng.integers(1, 40))):
            _, _, term, trunc, _ = env.step(rng.uniform(-1, 1, env.n_act))
            if term or trunc:
                env.reset()
        again, props = seeded_step()
        assert again[0].tobytes() == first[0].tobytes() and again[1:] == first[1:]
        changed = [n for n, x, y in zip(names, first_props, props, strict=True)
                   if x.tobytes() != y.tobytes()]
        assert not changed, f"history leaks into {changed[:5]}"


@pytest.mark.parametrize("env_id,kwargs,total,block,min_crashes", [
    ("flightrl/QuadTrack-v0", {"manoeuvre": "power-loop"}, 10_000, 500, 10),
    ("flightrl/HeliTrack-v0", {}, 3000, 300, 5),
])
def test_random_and_extreme_actions_never_produce_nan(env_id, kwargs, total, block, min_crashes):
    env = gym.make(env_id, **kwargs)
    rng = np.random.default_rng(0)
    modes = ["random", "bang", "max", "min", "flip-sign"]
    steps = crashes = 0
    reasons = set()
    obs, _ = env.reset(seed=0)
    while steps < total:
        mode = modes[(steps // block) % len(modes)]
        a = {"random": rng.uniform(-1, 1, 4), "bang": rng.choice([-1.0, 1.0], 4),
             "max": np.ones(4), "min": -np.ones(4),
             "flip-sign": np.array([1.0, -1.0, 1.0, -1.0]) * (-1) ** steps}[mode] * 1.5
        obs, r, term, trunc, info = env.step(a)
        steps += 1
        assert np.all(np.isfinite(obs)) and np.isfinite(r)
        assert env.observation_space.contains(obs)
        assert not (term and trunc)
        if term:
            assert info["termination"], "a crash must say why"
            reasons.add(info["termination"])
            crashes += 1
        if term or trunc:
            obs, _ = env.reset()
            assert np.all(np.isfinite(obs)) and env.unwrapped.state.fault == ""
    assert crashes > min_crashes
    assert reasons <= {"ground contact", "extreme body rate", "extreme speed", "nan",
                       "position error beyond bound"}


def test_hover_truncates_at_time_limit_not_terminates():
    env = FlightEnv(manoeuvre="hover:duration=1", init={"pos": 0, "att": 0, "vel": 0, "rates": 0})
    env.reset(seed=0)
    for i in range(50):
        _, _, term, trunc, info = env.step(np.zeros(4))
        assert not term
        assert trunc == (i == 49)
    assert info["termination"] == ""
    assert set(info["reward_terms"]) == {"pos", "vel", "att", "rate", "action", "smooth"}


@pytest.mark.parametrize("bad", [
    np.array([np.nan, 0, 0, 0]), np.array([0, np.inf, 0, 0]), np.zeros(3), np.zeros((1, 4)),
    np.array(["a", "b", "c", "d"]), "hover", None,
])
def test_bad_actions_raise_value_error(bad):
    env = FlightEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.step(bad)


def test_list_and_out_of_range_actions_are_coerced_and_clipped():
    env = FlightEnv()
    env.reset(seed=0)
    env.step([5.0, -5.0, 0, 0])  # a list is accepted, values clipped to [-1, 1]
    np.testing.assert_array_equal(env.prev_action, [1.0, -1.0, 0.0, 0.0])
    env.step(np.zeros(4, dtype=np.int64))


def test_random_start_begins_episodes_along_the_reference_in_its_state():
    """Reference state initialisation: the start time is drawn from the first fraction of the
    episode, the vehicle starts in the reference's state there, and the episode still ends at
    the time limit."""
    zero = {"pos": 0, "att": 0, "vel": 0, "rates": 0}
    env = FlightEnv(aircraft="rc-heli", manoeuvre="inverted-hover:inverted_time=4,roll_time=1",
                    random_start=0.5, init=zero)
    starts, inverted = [], 0
    for seed in range(12):
        obs, info = env.reset(seed=seed)
        k = env.step_index
        assert info["t"] == pytest.approx(k * env.dt) and 0 <= k <= env.max_steps // 2
        ref_pos, ref_vel, _, _ = env.reference_at(k)
        np.testing.assert_allclose(env.state.pos, ref_pos, atol=1e-6)
        np.testing.assert_allclose(env.state.vel, ref_vel, atol=1e-6)
        np.testing.assert_allclose(obs[:6], 0.0, atol=1e-5)  # no position or velocity error
        inverted += env.state.rot[2, 2] < -0.9
        starts.append(k)
    assert len(set(starts)) >= 8 and inverted >= 2
    env.reset(seed=3)
    k = env.step_index
    steps = 0
    while True:
        _, _, term, trunc, _ = env.step(np.zeros(env.n_act))
        steps += 1
        if term or trunc:
            break
    assert term or steps == env.max_steps - k
    with pytest.raises(ValueError, match="random_start"):
        FlightEnv(random_start=1.0)


def test_bad_config_errors_name_the_problem():
    with pytest.raises(ValueError, match="whole multiple"):
        FlightEnv(agent_hz=30, sim_hz=1000)
    with pytest.raises(ValueError, match="unknown FlightEnv option 'wnd'"):
        FlightEnv(wnd="calm")
    with pytest.raises(ValueError, match="unknown aircraft.*available: quadrotor"):
        FlightEnv(aircraft="f16")


def test_csv_reference_is_tracked(tmp_path):
    path = tmp_path / "line.csv"
    save_csv(make("step:dx=1,smooth=2,hold=1"), path)
    env = FlightEnv(manoeuvre=str(path))
    obs, _ = env.reset(seed=0)
    assert env.max_steps == int(round(env.reference.duration * 50))
    # The look-ahead block shows the target moving ahead along +x once the move starts.
    look = env.obs_layout[2]
    assert look[0] == "lookahead"
    for _ in range(75):
        obs, *_ = env.step(np.zeros(4))
    assert env.reference_at(env.step_index)[0][0] > 0.0


def test_stable_baselines3_td3_runs_unchanged():
    from stable_baselines3 import TD3

    env = gym.make("flightrl/QuadHover-v0")
    model = TD3("MlpPolicy", env, learning_starts=100, policy_kwargs={"net_arch": [32, 32]},
                seed=0, verbose=0)
    model.learn(total_timesteps=500)
    assert model.num_timesteps == 500
    assert flightrl.__version__


def test_observation_blocks_match_their_definitions():
    """Every block, recomputed from the state and the reference in the plainest way."""
    from flightrl import frames

    env = FlightEnv(manoeuvre="circle:radius=2,speed=2", lead_in_s=0.5, fine_scale=0.05,
                    att_fine_scale=0.03)
    env.reset(seed=3)
    rng = np.random.default_rng(0)
    for _ in range(40):
        obs, *_ = env.step(rng.uniform(-0.2, 0.2, 4))
    st, i, k, h = env.state, env.step_index, env.config.lookahead, env.stride
    ref = env.reference.sample((i + np.arange(k + 1) * h) * env.dt - env.config.lead_in_s)
    r = st.rot
    blocks = {name: obs[a:b] for name, a, b in env.obs_layout}
    np.testing.assert_allclose(blocks["pos_error"], r.T @ (st.pos - ref.pos[0]), atol=1e-5)
    np.testing.assert_allclose(blocks["vel_error"], r.T @ (st.vel - ref.vel[0]), atol=1e-5)
    look = np.array([r.T @ (p - st.pos) for p in ref.pos[1:]]).ravel()
    np.testing.assert_allclose(blocks["lookahead"], look, atol=1e-5)
    np.testing.assert_allclose(blocks["attitude"], r.ravel(), atol=1e-6)
    err = frames.quat_to_rotmat(ref.quat[0]).T @ r
    np.testing.assert_allclose(blocks["att_error_6d"], np.concatenate([err[:, 0], err[:, 1]]), atol=1e-6)
    np.testing.assert_allclose(blocks["rate_error"], st.rates - ref.rates[0], atol=1e-5)
    np.testing.assert_allclose(blocks["prev_action"], env.prev_action, atol=1e-7)
    np.testing.assert_allclose(blocks["pos_fine"], np.tanh(blocks["pos_error"] / 0.05), atol=1e-6)
    sine = 0.5 * np.array([err[2, 1] - err[1, 2], err[0, 2] - err[2, 0], err[1, 0] - err[0, 1]])
    np.testing.assert_allclose(blocks["att_fine"], np.tanh(sine / 0.03), atol=1e-5)
    assert np.all(np.abs(blocks["att_fine"]) > 1e-3)  # the random actions tilted it on every axis


def test_action_history_holds_the_actions_before_the_previous_one():
    """`action_history = 3`: the three actions before the previous one, newest first, zeros
    before the episode's first steps, cleared by a reset; the observation is the step's."""
    env = FlightEnv(action_history=3)
    n = env.n_act
    names = [name for name, *_ in env.obs_layout]
    assert names[names.index("prev_action") + 1] == "action_history"
    assert env.observation_space.shape[0] == FlightEnv().observation_space.shape[0] + 3 * n
    layout = {name: (a, b) for name, a, b in env.obs_layout}
    a, b = layout["action_history"]
    rng = np.random.default_rng(0)
    for episode in range(2):
        obs, _ = env.reset(seed=episode)
        assert np.all(obs[a:b] == 0)
        actions = []
        for _ in range(6):
            actions.append(rng.uniform(-0.3, 0.3, n).astype(np.float32))
            obs, *_ = env.step(actions[-1])
            before = actions[-2::-1][:3]  # the actions before the previous one, newest first
            want = np.concatenate(before + [np.zeros(n)] * (3 - len(before)))
            np.testing.assert_allclose(obs[a:b], want, atol=1e-7)
            assert np.array_equal(obs, env.observation())
    with pytest.raises(ValueError, match=r"action_history must be in \[0, 32\]"):
        FlightEnv(action_history=33)


def test_every_setting_that_shapes_the_observation_is_stored_in_policy_files():
    """A policy file stores the env settings of its interface (`ENV_KEYS`), so that an
    evaluation builds the observation the actor was trained on: any EnvConfig setting that
    changes the observation layout must be one of them."""
    import dataclasses

    from flightrl.agents.policy_file import ENV_KEYS
    from flightrl.envs.flight_env import EnvConfig

    base = FlightEnv().obs_layout
    shaping = []
    for f in dataclasses.fields(EnvConfig):
        default = getattr(EnvConfig(), f.name)
        if isinstance(default, bool):
            value = not default
        elif isinstance(default, int):
            value = default + 1
        elif isinstance(default, float):
            value = default * 0.5 if default else 0.05
        elif f.name == "residual":
            value = "pid"
        else:
            continue
        try:
            env = FlightEnv(config=EnvConfig(**{f.name: value}))
        except ValueError:
            continue
        if env.obs_layout != base:
            shaping.append(f.name)
        env.close()
    assert {"lookahead", "fine_scale", "action_history", "residual"} <= set(shaping)
    assert set(shaping) - {"privileged"} <= set(ENV_KEYS), set(shaping) - set(ENV_KEYS)


def test_attitude_lookahead_shows_the_reference_attitude_ahead():
    """`lookahead_att`: R_ref(t + k h)^T R at each look-ahead point, recomputed plainly; just
    before a flip the current attitude error is ~0 while the points ahead already show it."""
    from flightrl import frames

    env = FlightEnv(manoeuvre="flip:n=1,flip_time=1", lead_in_s=0.5, lookahead_att=True)
    assert env.obs_layout[-1][0] == "att_lookahead"
    assert env.observation_space.shape[0] == FlightEnv().observation_space.shape[0] + 6 * 5
    env.reset(seed=1)
    hold = float(env.reference.hold)
    n_before = int(round((env.config.lead_in_s + hold) / env.dt)) - 2  # 2 steps before the flip
    for _ in range(n_before):
        obs, *_ = env.step(np.zeros(4))
    st, i, k, h = env.state, env.step_index, env.config.lookahead, env.stride
    ref = env.reference.sample((i + np.arange(1, k + 1) * h) * env.dt - env.config.lead_in_s)
    blocks = {name: obs[a:b] for name, a, b in env.obs_layout}
    want = []
    for q in ref.quat:
        m = frames.quat_to_rotmat(q).T @ st.rot
        want += [*m[:, 0], *m[:, 1]]
    np.testing.assert_allclose(blocks["att_lookahead"], want, atol=1e-5)
    identity_6d = np.array([1, 0, 0, 0, 1, 0], float)
    assert np.abs(blocks["att_error_6d"] - identity_6d).max() < 0.1
    assert np.abs(blocks["att_lookahead"][-6:] - identity_6d).max() > 0.5  # the flip, 0.5 s ahead
    check_env(env, skip_render_check=True)


@pytest.mark.parametrize("env_id", sorted(ENV_IDS) + sorted(DISCRETE_ENV_IDS))
def test_raw_step_before_reset_says_to_reset_first(env_id):
    """Without gymnasium's order-enforcing wrapper every id used to raise AttributeError."""
    env = gym.make(env_id).unwrapped
    action = env.action_space.sample()
    with pytest.raises(gym.error.ResetNeeded, match=r"step\(\) before reset\(\): call reset\(\) first"):
        env.step(action)
    env.reset(seed=0)
    env.step(action)  # fine once reset
    env.close()


@pytest.mark.parametrize("env_id", sorted(ENV_IDS) + sorted(DISCRETE_ENV_IDS))
@pytest.mark.parametrize("seed", [-1, 1.5, "3", True])
def test_reset_refuses_a_bad_seed_with_value_error(env_id, seed):
    env = gym.make(env_id).unwrapped
    with pytest.raises(ValueError, match=r"reset\(seed=\.\.\.\) takes None or an integer >= 0"):
        env.reset(seed=seed)
    env.reset(seed=np.int64(3))  # a numpy integer is a fine seed
    env.close()


def test_public_seams_match_the_observation():
    """What rollout, recorders and controllers read: the reference, its look-ahead points, the
    action span and the current observation."""
    env = FlightEnv(manoeuvre="circle:radius=2,speed=1,laps=0.2", lookahead=4, lookahead_s=0.4)
    obs0, _ = env.reset(seed=1)
    np.testing.assert_array_equal(env.observation(), obs0)
    for _ in range(7):
        obs, *_ = env.step(np.zeros(4))
    np.testing.assert_array_equal(env.observation(), obs)
    i = env.step_index
    ref_pos, ref_vel, _, _ = env.reference_at(i)
    look = env.lookahead_at(i)
    assert look.shape == (4, 3)
    np.testing.assert_allclose(look[-1], env.reference_at(i + 20)[0])  # 0.4 s = 20 steps ahead
    # The look-ahead block of the observation is R^T (p_ref(t + k h) - p), k = 1..K.
    rot = env.state.rot
    i0, i1 = next((s, e) for n, s, e in env.obs_layout if n == "lookahead")
    np.testing.assert_allclose(obs[i0:i1], ((look - env.state.pos) @ rot).ravel(), atol=1e-5)
    assert env.reference_path.shape == (env.max_steps + 1, 3)
    hover, up, down = env.action_span
    assert hover.shape == up.shape == down.shape == (4,) and np.all(up > 0) and np.all(down > 0)
    np.testing.assert_allclose(hover, env.hover)
    assert env.rotor_rpm() is None or env.rotor_rpm().shape == (len(env.spec_aircraft.rpm_props),)


def test_the_privileged_block_holds_the_wind_the_true_errors_the_draws_and_the_rotors():
    still = {"pos": 0.0, "att": 0.0, "vel": 0.0, "rates": 0.0}
    env = FlightEnv(manoeuvre="hover:duration=2", init=still, wind="steady:speed=3",
                    privileged=True, randomize={"mass_scale": [1.1, 1.1],
                                                "thrust_scale": [[0.9, 0.9], [1, 1], [1, 1], [1, 1]],
                                                "latency_steps": [1, 1], "pos_noise": 0.05})
    obs, _ = env.reset(seed=0)
    name, i0, i1 = env.obs_layout[-1]
    assert (name, i1 - i0) == ("privileged", 12 + 2 * 4 + 4) and env.observation_space.shape == (i1,)
    for _ in range(5):
        obs, *_ = env.step(np.zeros(4))
    p = obs[i0:i1]
    # The steady wind, seen in the body frame (level flight: its speed and no vertical part).
    assert np.linalg.norm(p[0:3]) == pytest.approx(3.0, rel=1e-3) and abs(p[2]) < 0.05
    # The true position error, where the observed one carries the sensor noise.
    st, ref = env.state, env.reference_at(env.step_index)[0]
    true_err = frames.quat_to_rotmat(st.quat).T @ (np.asarray(st.pos) - ref)
    assert np.allclose(p[3:6], true_err, atol=1e-5)
    assert not np.allclose(obs[0:3], true_err, atol=1e-3)
    # The draws: mass +10 %, inertia 1, motor 0 at 90 % thrust, time constants 1, latency 1.
    assert np.allclose(p[9:20], [0.1, 0, -0.1, 0, 0, 0, 0, 0, 0, 0, 1], atol=1e-6)
    assert np.allclose(p[20:24], env.rotor_rpm() / 4488.0 - 1.0, atol=1e-6)
    # Without the flag the observation ends before it, and is otherwise the same layout.
    plain = FlightEnv(manoeuvre="hover:duration=2", init=still)
    assert plain.obs_layout == env.obs_layout[:-1]


@pytest.mark.parametrize("aircraft,manoeuvre", [("quadrotor", "figure-eight:amplitude=2,period=8"),
                                                ("rc-heli", "nose-in-funnel")])
def test_a_residual_env_with_zero_actions_flies_the_classical_controller(aircraft, manoeuvre):
    from flightrl.control.registry import make_controller

    env = FlightEnv(aircraft=aircraft, manoeuvre=manoeuvre, residual="pid", residual_scale=0.3)
    plain = FlightEnv(aircraft=aircraft, manoeuvre=manoeuvre)
    obs, _ = env.reset(seed=3)
    plain.reset(seed=3)
    pid = make_controller("pid", plain)
    name, i0, i1 = env.obs_layout[-1]
    assert (name, i1 - i0) == ("residual_base", env.n_act)
    for _ in range(150):
        base = obs[i0:i1]
        assert np.allclose(base, np.clip(pid.act(plain), -1, 1), atol=1e-5)  # what it will add to
        obs, _, term, trunc, _ = env.step(np.zeros(env.n_act))
        plain.step(np.clip(base, -1, 1))
        assert not (term or trunc)
    assert np.allclose(env.state.pos, plain.state.pos, atol=1e-4)
    # the agent's action moves the controls by residual_scale x its value, about the controller's
    base = obs[i0:i1]
    env.step(np.full(env.n_act, 0.5))
    applied = np.clip(base + 0.3 * 0.5, -1, 1)
    hover, up, down = env.action_span
    controls = [node.get_double_value() for node in env._control_nodes]
    assert np.allclose(controls, hover + applied * np.where(applied >= 0, up, down), atol=1e-6)
    assert np.allclose(env.prev_action, 0.5)  # the agent's own action, as the reward sees it
