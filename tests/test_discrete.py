"""Discrete-control Q-learning: the two envs, tabular Q-learning, model-vi, DQN, the CLI."""

import itertools
import json
import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env

import flightrl  # noqa: F401  (registers the ids)
from flightrl.agents.discrete_policy import load_discrete_policy
from flightrl.agents.dqn import DQN, DQNConfig, load_dqn_policy
from flightrl.agents.model_vi import CountModel, value_iteration
from flightrl.agents.qtable import QTable, QTableConfig
from flightrl.cli import main
from flightrl.envs import DISCRETE_ENV_IDS
from flightrl.envs.discrete import DIRECTIONS, QuadAltitudeDiscreteEnv, QuadWaypointsDiscreteEnv
from flightrl.evaluation.discrete import evaluate_discrete
from flightrl.training.discrete import resolve_config

ALT, WPT = "flightrl/QuadAltitudeDiscrete-v0", "flightrl/QuadWaypointsDiscrete-v0"


@pytest.fixture(autouse=True)
def _one_torch_thread():
    """Tiny networks: a second thread only adds synchronisation on a busy 2-core machine."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)

# --- a hand-made 3-state MDP -------------------------------------------------------------------
# P[s, a] over next states; what is missing from 1 is the probability that the episode ends.
GAMMA = 0.9
P = np.array([
    [[0.0, 1.0, 0.0], [1.0, 0.0, 0.0]],  # s0: a0 -> s1; a1 -> stay
    [[0.3, 0.0, 0.7], [1.0, 0.0, 0.0]],  # s1: a0 -> s2 (0.7) or back to s0 (0.3); a1 -> s0
    [[0.0, 0.0, 0.0], [0.0, 0.0, 1.0]],  # s2: a0 ends the episode; a1 -> stay
])
R = np.array([[0.0, 0.2], [1.0, 0.0], [5.0, 0.3]])


def q_star_by_enumeration() -> np.ndarray:
    """Q* = the elementwise max over all 8 deterministic policies of Q^pi (exact linear solves)."""
    best = np.full((3, 2), -np.inf)
    for pi in itertools.product(range(2), repeat=3):
        p_pi = P[np.arange(3), pi]  # (3, 3)
        v = np.linalg.solve(np.eye(3) - GAMMA * p_pi, R[np.arange(3), pi])
        best = np.maximum(best, R + GAMMA * P @ v)
    return best


def sample_transition(rng, s, a):
    p = P[s, a]
    u = rng.random()
    c = np.cumsum(p)
    if u >= c[-1]:
        return R[s, a], 0, True  # ended (the next state is irrelevant)
    return R[s, a], int(np.searchsorted(c, u, side="right")), False


def test_tabular_q_learning_converges_to_q_star_on_a_3_state_mdp():
    q_star = q_star_by_enumeration()
    assert q_star[0, 0] > q_star[0, 1] and q_star[2, 0] > q_star[2, 1]  # the MDP is not trivial
    table = QTable(3, 2, QTableConfig(gamma=GAMMA, eta0=1.0, eta_power=0.7, eta_min=0.0), seed=0)
    rng = np.random.default_rng(1)
    s = 0
    for step in range(60_000):
        a = table.explore(s, step)  # the uniformly random exploratory controller
        r, s2, end = sample_transition(rng, s, a)
        table.update(s, a, r, s2, end)
        s = int(rng.integers(3)) if end else s2
    np.testing.assert_allclose(table.q, q_star, atol=0.05)
    assert [table.greedy(x) for x in range(3)] == list(np.argmax(q_star, axis=1))


def test_value_iteration_on_the_exact_model_equals_q_star():
    q, iters = value_iteration(P, R, GAMMA, tol=1e-12)
    np.testing.assert_allclose(q, q_star_by_enumeration(), atol=1e-9)
    assert iters > 10


def test_count_model_estimates_the_exact_model_and_solves_to_q_star():
    model = CountModel(3, 2)
    for s, a in itertools.product(range(3), range(2)):  # 10 transitions per pair, in proportion
        for s2 in range(3):
            for _ in range(int(round(10 * P[s, a, s2]))):
                model.add(s, a, R[s, a], s2, False)
        for _ in range(int(round(10 * (1 - P[s, a].sum())))):
            model.add(s, a, R[s, a], 0, True)
    p_hat, r_hat, known = model.estimate()
    np.testing.assert_allclose(p_hat, P)
    np.testing.assert_allclose(r_hat, R)
    assert known.all()
    np.testing.assert_allclose(model.solve(GAMMA, tol=1e-12)[0], q_star_by_enumeration(), atol=1e-9)


def test_value_iteration_keeps_unvisited_pairs_and_rejects_bad_models():
    model = CountModel(3, 2)
    model.add(0, 0, 1.0, 0, False)
    q, _ = model.solve(0.5, q_init=-7.0, tol=1e-12)
    assert q[0, 0] == pytest.approx(2.0) and np.all(q.flat[1:] == -7.0)
    with pytest.raises(ValueError, match="shape"):
        value_iteration(np.zeros((3, 2, 2)), R, 0.9)
    with pytest.raises(ValueError, match="gamma"):
        value_iteration(P, R, 1.0)
    with pytest.raises(ValueError, match="probabilities"):
        value_iteration(P * 2, R, 0.9)


def test_q_update_masks_terminal_but_bootstraps_otherwise():
    for terminal, want in ((True, 1.0), (False, 1.0 + 0.9 * 4.0)):
        t = QTable(2, 2, QTableConfig(gamma=0.9, eta0=1.0))
        t.q[1] = [4.0, -2.0]
        t.update(0, 1, 1.0, 1, terminal)
        assert t.q[0, 1] == pytest.approx(want)  # eta = 1 on the first visit: q = the target
    t = QTable(1, 1, QTableConfig(eta0=1.0, eta_power=1.0, eta_min=0.0))
    for r in (1.0, 2.0, 6.0):
        t.update(0, 0, r, 0, True)
    assert t.q[0, 0] == pytest.approx(3.0) and t.n[0, 0] == 3  # eta = 1/n: the running mean


def test_epsilon_decays_linearly_and_uniform_is_always_random():
    t = QTable(4, 3, QTableConfig(explore="epsilon", eps_init=1.0, eps_final=0.1, eps_steps=100))
    assert [t.epsilon(s) for s in (0, 50, 100, 1000)] == pytest.approx([1.0, 0.55, 0.1, 0.1])
    t.q[2] = [0.0, 5.0, 1.0]
    assert {t.explore(2, 10**6) for _ in range(200)} == {0, 1, 2}  # 10% random
    assert sum(t.explore(2, 10**6) == 1 for _ in range(1000)) > 850
    assert QTable(4, 3).epsilon(10**9) == 1.0


def test_qtable_save_load_round_trip(tmp_path):
    t = QTable(5, 3, QTableConfig(gamma=0.95, explore="epsilon"), seed=3)
    rng = np.random.default_rng(0)
    for _ in range(50):
        t.update(int(rng.integers(5)), int(rng.integers(3)), float(rng.normal()), int(rng.integers(5)), False)
    t.explore(0, 7)
    t.save(tmp_path / "q.npz", {"env_id": ALT, "step": 7}, {"extra_arr": np.arange(4)})
    back, extra, arrays = QTable.load(tmp_path / "q.npz")
    assert back.q.tobytes() == t.q.tobytes() and np.array_equal(back.n, t.n)
    assert back.cfg == t.cfg and extra == {"env_id": ALT, "step": 7} and back.env_step == 7
    assert np.array_equal(arrays["extra_arr"], np.arange(4))
    assert [back.explore(1, 9) for _ in range(20)] == [t.explore(1, 9) for _ in range(20)]  # same RNG
    assert not list(tmp_path.glob("*.tmp*"))
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="bad.npz"):
        QTable.load(tmp_path / "bad.npz")
    with pytest.raises(FileNotFoundError):
        QTable.load(tmp_path / "missing.npz")


def test_qtable_rejects_bad_states_and_config():
    t = QTable(3, 2)
    for bad in (3, -1, 1.5, True):
        with pytest.raises(ValueError, match="state must be an integer"):
            t.greedy(bad)
    with pytest.raises(ValueError, match="action"):
        t.update(0, 2, 0.0, 1, False)
    with pytest.raises(ValueError, match="gamma"):
        QTableConfig(gamma=1.0)
    with pytest.raises(ValueError, match="explore"):
        QTableConfig(explore="boltzmann")


# --- DQN ---------------------------------------------------------------------------------------
def _fixed_batch(obs_dim=4, n=64, seed=0):
    g = torch.Generator().manual_seed(seed)
    return (torch.randn(n, generator=g), torch.randn(n, obs_dim, generator=g),
            torch.full((n,), 0.9))


@pytest.mark.parametrize("n_qnets", [1, 3])
def test_double_dqn_target_uses_online_argmax_and_target_values(n_qnets):
    agent = DQN(4, 5, DQNConfig(n_qnets=n_qnets, double=True), seed=0)
    with torch.no_grad():  # make online and target disagree
        for p in agent.q_target.parameters():
            p.add_(torch.randn_like(p))
    reward, next_obs, discount = _fixed_batch()
    online, target = agent.q(next_obs).detach(), agent.q_target(next_obs)  # (N, B, A)
    a_star = online.sum(0).argmax(-1)
    want = reward + discount * target[:, torch.arange(64), a_star].amin(0)
    torch.testing.assert_close(agent.target(reward, next_obs, discount), want)
    # ... which is not what plain DQN computes (argmax of the target nets themselves)
    plain = DQN(4, 5, DQNConfig(n_qnets=n_qnets, double=False), seed=0)
    plain.q.load_state_dict(agent.q.state_dict())
    plain.q_target.load_state_dict(agent.q_target.state_dict())
    a_plain = target.sum(0).argmax(-1)
    assert (a_plain != a_star).any()
    torch.testing.assert_close(plain.target(reward, next_obs, discount),
                               reward + discount * target[:, torch.arange(64), a_plain].amin(0))


def test_dqn_target_bootstraps_through_truncation_not_termination():
    agent = DQN(3, 2, DQNConfig(gamma=0.9, batch_size=1, buffer_size=8), seed=0)
    with torch.no_grad():  # Q'(s', .) = [5, 3] everywhere: zero weights, constant bias
        for p in agent.q_target.parameters():
            p.zero_()
        agent.q_target.net[-1].bias[:] = torch.tensor([5.0, 3.0])
        agent.q.load_state_dict(agent.q_target.state_dict())
    buf = agent.make_buffer(8)
    for r, term, trunc in [(1.0, False, False), (2.0, False, True), (3.0, True, False)]:
        buf.add(np.zeros(3), np.float32(1), r, np.ones(3), term, trunc)
    b = buf.gather(np.arange(3))
    torch.testing.assert_close(agent.target(b.reward, b.next_obs, b.discount),
                               torch.tensor([1 + 0.9 * 5, 2 + 0.9 * 5, 3.0]))


def test_dqn_updates_fit_a_fixed_batch_and_target_update_modes():
    for mode in ("polyak", "copy"):
        agent = DQN(4, 3, DQNConfig(target_update=mode, target_every=10, tau=0.1, lr=3e-3), seed=1)
        buf = agent.make_buffer(256)
        rng = np.random.default_rng(0)
        for _ in range(64):
            buf.add(rng.normal(size=4), np.float32(rng.integers(3)), rng.normal(), rng.normal(size=4), True)
        b = buf.gather(np.arange(64))
        before = float(agent.update(b)["loss"])
        for _ in range(150):
            m = agent.update(b)
        assert float(m["loss"]) < 0.3 * before  # terminal targets = rewards: a regression fit
        diff = sum(float((p - t).detach().abs().sum()) for p, t in zip(agent.q.parameters(), agent.q_target.parameters(), strict=True))
        if mode == "copy":  # 151 updates, copied at 150: one update apart
            assert agent.n_updates == 151 and 0 < float(diff)
        else:
            assert float(diff) > 0


def test_dqn_prioritised_replay_and_state_round_trip(tmp_path):
    cfg = DQNConfig(prioritized=True, batch_size=16, learning_starts=20, buffer_size=200, n_qnets=2)
    agent = DQN(2, 3, cfg, seed=0)
    buf = agent.make_buffer()
    assert buf.prioritized
    rng = np.random.default_rng(0)
    for step in range(60):
        buf.add(rng.normal(size=2), np.float32(agent.explore(rng.normal(size=2), step)), 1.0,
                rng.normal(size=2), False)
        agent.train_step(buf, step + 1)
    assert agent.n_updates == 40 and buf.max_priority > 1.0
    state = agent.state_dict()
    torch.save(state, tmp_path / "s.pt")
    other = DQN(2, 3, cfg, seed=99)
    other.load_state_dict(torch.load(tmp_path / "s.pt", weights_only=True))
    obs = rng.normal(size=(8, 2)).astype(np.float32)
    assert np.array_equal(other.greedy(obs), agent.greedy(obs))
    assert [other.explore(obs[0], 100) for _ in range(10)] == [agent.explore(obs[0], 100) for _ in range(10)]
    agent.save_policy(tmp_path / "p.pt", {"env_id": ALT})
    pol = load_dqn_policy(tmp_path / "p.pt")
    assert [pol(o) for o in obs] == list(agent.greedy(obs)) and pol.extra["env_id"] == ALT
    with pytest.raises(ValueError, match="n_qnets"):
        DQN(2, 3, DQNConfig(n_qnets=1)).load_state_dict(state)
    with pytest.raises(ValueError, match="not a flightrl DQN policy"):
        torch.save({"x": 1}, tmp_path / "junk.pt")
        load_dqn_policy(tmp_path / "junk.pt")


def test_dqn_config_errors_name_the_field():
    for kw, match in [({"loss": "l1"}, "loss"), ({"target_update": "soft"}, "target_update"),
                      ({"n_qnets": 0}, "n_qnets"), ({"buffer_size": 8, "batch_size": 16}, "buffer_size")]:
        with pytest.raises(ValueError, match=match):
            DQNConfig(**kw)


# --- the envs ----------------------------------------------------------------------------------
@pytest.mark.parametrize("env_id", sorted(DISCRETE_ENV_IDS))
def test_index_observation_mode_passes_check_env(env_id):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env = gym.make(env_id, observation="index")
        check_env(env.unwrapped)
    assert isinstance(env.observation_space, gym.spaces.Discrete)
    assert env.observation_space.n == env.unwrapped.n_states


def test_continuous_collective_altitude_variant_passes_check_env():
    """The DDPG comparison task: the same altitude env with one continuous collective."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env = gym.make(ALT, actions="continuous")
        check_env(env.unwrapped)
    assert env.action_space.shape == (1,)


@pytest.mark.parametrize("env_id", sorted(DISCRETE_ENV_IDS))
def test_discrete_envs_are_bitwise_deterministic_whatever_came_before(env_id):
    env_a, env_b = gym.make(env_id).unwrapped, gym.make(env_id).unwrapped
    env_b.reset(seed=5)
    for _ in range(15):  # another history on b
        if any(env_b.step(int(env_b.np_random.integers(7)))[2:4]):
            env_b.reset()
    acts = np.random.default_rng(0).integers(0, 7, 25)
    oa, ia = env_a.reset(seed=11)
    ob, ib = env_b.reset(seed=11)
    assert oa.tobytes() == ob.tobytes()
    for a in acts:
        ra, rb = env_a.step(int(a)), env_b.step(int(a))
        assert ra[0].tobytes() == rb[0].tobytes() and ra[1:] == rb[1:]
        if ra[2] or ra[3]:
            break
    assert env_a.reset(seed=12)[0].tobytes() != env_b.reset(seed=13)[0].tobytes()


def test_altitude_env_crash_terminates_and_timeout_truncates():
    env = QuadAltitudeDiscreteEnv(init_z=0.0, init_vz=0.0)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (2,) and abs(obs[0]) < 1e-6
    steps = 0
    while True:  # the lowest thrust level all the way down
        obs, r, term, trunc, info = env.step(0)
        steps += 1
        if term or trunc:
            break
    assert term and not trunc and info["termination"] and r < -5.0  # crash_penalty
    assert steps < env.max_steps
    env.reset(seed=1)
    for i in range(env.max_steps):
        obs, r, term, trunc, info = env.step(3)  # level 0: hover
        assert not term
        assert trunc == (i == env.max_steps - 1)
    assert 0.9 < r <= 1.0 and info["t"] == pytest.approx(10.0)
    assert env.state_index(obs) == QuadAltitudeDiscreteEnv(observation="index").state_index(obs)


def test_waypoint_env_greedy_course_completes_and_holding_times_out():
    env = QuadWaypointsDiscreteEnv(observation="index")
    nb, bm = env.n_bins, env.config.bin_max

    def greedy(s):  # fly along the axis of the largest binned error
        i = np.array([s // (nb * nb), (s // nb) % nb, s % nb]) - bm
        if not i.any():
            return 6
        ax = int(np.argmax(np.abs(i)))
        return 2 * ax + (0 if i[ax] > 0 else 1)

    obs, info = env.reset(seed=3)
    wps = info["waypoints"]
    assert wps.shape == (3, 3) and np.all(np.abs(wps) <= 2.0)
    assert np.all(np.linalg.norm(np.diff(np.vstack([np.zeros(3), wps]), axis=0), axis=1) > 0)
    total = 0.0
    while True:
        obs, r, term, trunc, info = env.step(greedy(obs))
        total += r
        if term or trunc:
            break
    assert term and not trunc and info["success"] and info["termination"] == "course complete"
    assert info["waypoints_reached"] == 3 and total > 3.0
    env.reset(seed=3)
    for i in range(env.max_steps):
        _, r, term, trunc, info = env.step(6)  # hold: never gets anywhere
        assert not term and trunc == (i == env.max_steps - 1)
    assert not info["success"] and info["waypoints_reached"] == 0
    assert DIRECTIONS.shape == (7, 3)


def test_discrete_envs_reject_bad_actions_and_options():
    alt = QuadAltitudeDiscreteEnv()
    alt.reset(seed=0)
    wpt = QuadWaypointsDiscreteEnv()
    wpt.reset(seed=0)
    for env in (alt, wpt):
        for bad in (7, -1, 1.0, True, "2", np.array([1])):
            with pytest.raises(ValueError, match="action must be an integer"):
                env.step(bad)
    cont = QuadAltitudeDiscreteEnv(actions="continuous")
    assert isinstance(cont.action_space, gym.spaces.Box)
    cont.reset(seed=0)
    assert cont.level_of(np.array([1.0])) == pytest.approx(0.3)
    assert cont.level_of([-1.0]) == pytest.approx(-0.3)
    with pytest.raises(ValueError, match="finite"):
        cont.step(np.array([np.nan]))
    for cls, kw, match in [
        (QuadAltitudeDiscreteEnv, {"bogus": 1}, "unknown AltitudeConfig option 'bogus'"),
        (QuadAltitudeDiscreteEnv, {"z_bins": (0.1, -0.1)}, "z_bins"),
        (QuadAltitudeDiscreteEnv, {"decision_hz": 7.0}, "whole multiple"),
        (QuadAltitudeDiscreteEnv, {"observation": "pixels"}, "observation"),
        (QuadAltitudeDiscreteEnv, {"levels": (0.0,)}, "levels"),
        (QuadWaypointsDiscreteEnv, {"origin_agl": 2.0}, "ground"),
        (QuadWaypointsDiscreteEnv, {"n_waypoints": 0}, "n_waypoints"),
        (QuadWaypointsDiscreteEnv, {"speed": float("nan")}, "finite"),
    ]:
        with pytest.raises(ValueError, match=match):
            cls(**kw)


# --- training and the CLI ------------------------------------------------------------------------
def test_resolve_config_errors_name_the_key():
    with pytest.raises(ValueError, match="agent.bogus"):
        resolve_config(overrides={"train": {"algo": "q-table"}, "agent": {"bogus": 1}})
    with pytest.raises(ValueError, match="env.manoeuvre"):  # the waypoint env has no reference
        resolve_config(overrides={"train": {"algo": "dqn", "env_id": WPT}, "env": {"manoeuvre": "hover"}})
    with pytest.raises(ValueError, match="train.env_id must be one of"):
        resolve_config(overrides={"train": {"env_id": "flightrl/QuadHover-v0"}})
    cfg = resolve_config(overrides={"train": {"algo": "dqn"}, "agent": {"double": False}})
    assert cfg.env.observation == "continuous" and cfg.agent.double is False
    assert resolve_config(overrides={"train": {"algo": "model-vi"}}).env.observation == "index"


def test_cli_q_table_trains_saves_resumes_and_evaluates(tmp_path, capsys):
    logdir = tmp_path / "logs"
    cfg = tmp_path / "q.toml"
    cfg.write_text(f'[train]\nalgo = "q-table"\nlogdir = "{logdir.as_posix()}"\neval_every = 300\n'
                   f'eval_episodes = 2\nlog_every = 100\ncheckpoint_every = 200\n[env]\ninit_z = 0.5\n'
                   f'[agent]\nexplore = "epsilon"\neps_steps = 400\n')
    assert main(["train", "--config", str(cfg), "--steps", "300", "--run", "q", "--no-progress"]) == 0
    run = logdir / "q"
    assert (run / "config.toml").is_file() and (run / "policy.npz").is_file()
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert {"train", "eval", "checkpoint"} <= {r["kind"] for r in rows}
    assert any(r["kind"] == "train" and r["sps"] > 0 and r["visited"] > 10 for r in rows)
    table, extra, _ = QTable.load(run / "checkpoints" / "last.npz")
    assert table.n.sum() == 300 and extra["step"] == 300
    assert main(["train", "--resume", str(run), "--steps", "500", "--no-progress"]) == 0
    table2, extra2, _ = QTable.load(run / "checkpoints" / "last.npz")
    assert table2.n.sum() == 500 and extra2["step"] == 500
    assert np.all(table2.n >= table.n)
    capsys.readouterr()
    saved = (run / "checkpoints" / "last.npz").read_bytes()
    assert main(["train", "--config", str(cfg), "--steps", "300", "--run", "q", "--no-progress"]) == 2
    assert f"run directory {run} already has a checkpoint" in capsys.readouterr().err
    assert (run / "checkpoints" / "last.npz").read_bytes() == saved
    out = tmp_path / "ev"
    assert main(["eval", "--policy", str(run / "policy.npz"), "--episodes", "2", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "hold_rmse_m" in text and "QuadAltitudeDiscrete" in text
    doc = json.loads((out / "eval.json").read_text())
    assert doc["env_id"] == ALT and len(doc["episodes"]) == 2 and doc["env"]["init_z"] == 0.5
    assert main(["eval", "--policy", str(run / "policy.npz"), "--manoeuvre", "hover"]) == 2
    assert "discrete-control policy" in capsys.readouterr().err
    # the same controller through the Python API gives the same numbers
    pol = load_discrete_policy(run / "policy.npz")
    ev = evaluate_discrete(pol, ALT, resolve_config(str(run / "config.toml")).env, 2, 0)
    assert ev["mean_return"] == pytest.approx(doc["mean_return"])


def test_cli_dqn_trains_a_few_hundred_steps_on_waypoints(tmp_path):
    logdir = tmp_path / "logs"
    cfg = tmp_path / "d.toml"
    cfg.write_text(f'[train]\nalgo = "dqn"\nenv_id = "{WPT}"\nlogdir = "{logdir.as_posix()}"\n'
                   f'eval_every = 200\neval_episodes = 1\nlog_every = 50\n'
                   f'[agent]\nlearning_starts = 50\nbatch_size = 32\nhidden = [32, 32]\n'
                   f'n_qnets = 2\nprioritized = true\ntarget_update = "copy"\ntarget_every = 20\n')
    assert main(["train", "--config", str(cfg), "--steps", "200", "--no-progress"]) == 0
    run = logdir / "quad-waypoints-dqn"
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    last = [r for r in rows if r["kind"] == "train"][-1]
    assert last["updates"] == 150 and np.isfinite(last["loss"]) and last["epsilon"] < 1.0
    assert (run / "policy.pt").is_file() and (run / "checkpoints" / "buffer.npz").is_file()
    assert load_discrete_policy(run / "policy.pt").extra["env_id"] == WPT
    # resume: networks, optimiser, RNGs and the replay buffer come back; the updates continue
    assert main(["train", "--resume", str(run), "--steps", "260", "--no-progress"]) == 0
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert any(r["kind"] == "resume" and r["step"] == 200 for r in rows)
    last = [r for r in rows if r["kind"] == "train"][-1]
    assert last["step"] == 250 and last["updates"] == 200  # 250 - learning_starts: no restart at 0


def test_model_vi_learns_altitude_hold_from_exploratory_data(tmp_path):
    """The two-stage view: 4,000 uniformly random decisions, a count model, value iteration;
    its greedy controller already holds altitude within the 0.1 m bar."""
    assert main(["train", "--algo", "model-vi", "--steps", "4000", "--run", "mvi", "--no-progress",
                 "--config", _toml(tmp_path, logdir=tmp_path, eval_every=4000, eval_episodes=3)]) == 0
    rows = [json.loads(line) for line in (tmp_path / "mvi" / "metrics.jsonl").read_text().splitlines()]
    ev = [r for r in rows if r["kind"] == "eval"][-1]
    assert ev["crash_rate"] == 0 and ev["hold_rmse_worst_m"] <= 0.1
    assert 0 < ev["q_gap_mean"] and ev["visited_pairs"] > 100


def _toml(tmp_path, **train) -> str:
    path = tmp_path / "c.toml"
    lines = ["[train]"] + [f"{k} = {json.dumps(v.as_posix() if hasattr(v, 'as_posix') else v)}"
                           for k, v in train.items()]
    path.write_text("\n".join(lines) + "\n")
    return str(path)


@pytest.mark.parametrize("argv, match", [
    (["--algo", "q-table", "--envs", "2"], "--envs is not used"),
    (["--algo", "dqn", "--aircraft", "rc-heli"], "--aircraft is not used"),
    (["--algo", "q-table", "--env", "flightrl/Nope-v0"], "train.env_id must be one of"),
    (["--algo", "td3", "--env", ALT], "--env is for"),
])
def test_cli_bad_discrete_flags_are_one_line_errors(argv, match, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["train", *argv, "--steps", "10", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert match in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
