"""DDPG / TD3: config, target, Polyak, smoothing, updates, UTD, determinism, checkpoints, export."""

from __future__ import annotations

import dataclasses
import io
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
import torch
from torch import nn

from flightrl.agents.ddpg import DDPG, DDPGConfig, load_policy, polyak_, preset
from flightrl.agents.noise import OUNoise, sigma_at
from flightrl.agents.optim import FastAdam, clip_grad_norm_
from flightrl.agents.replay import Batch, ReplayBuffer

torch.set_num_threads(1)
OBS, ACT = 5, 2


def random_batch(n: int = 64, seed: int = 0) -> Batch:
    g = torch.Generator().manual_seed(seed)
    return Batch(
        obs=torch.randn(n, OBS, generator=g),
        action=torch.rand(n, ACT, generator=g) * 2 - 1,
        reward=torch.randn(n, generator=g),
        next_obs=torch.randn(n, OBS, generator=g),
        discount=torch.full((n,), 0.99),
        weights=None,
        indices=np.arange(n),
    )


def filled_buffer(agent: DDPG, n: int = 500, seed: int = 0) -> ReplayBuffer:
    rng = np.random.default_rng(seed)
    buf = agent.make_buffer(n)
    for _ in range(n):
        buf.add(
            rng.normal(size=OBS),
            rng.uniform(-1, 1, ACT),
            rng.normal(),
            rng.normal(size=OBS),
            rng.random() < 0.05,
            rng.random() < 0.05,
        )
    return buf


def set_constant_q(critic: torch.nn.Module, values) -> None:
    """Make critic i output the constant values[i] (last layer: zero weight, bias = value)."""
    last = critic.net[-1]
    with torch.no_grad():
        last.weight.zero_()
        last.bias.copy_(torch.tensor(values, dtype=torch.float32).view(-1, 1, 1))


def params(agent: DDPG) -> list[torch.Tensor]:
    mods = (agent.actor, agent.critic, agent.actor_target, agent.critic_target)
    return [p.detach().clone() for m in mods for p in m.parameters()]


# --- config --------------------------------------------------------------------------------------
def test_presets():
    d, t = preset("ddpg"), preset("td3")
    assert (d.n_critics, d.target_noise, d.policy_delay) == (1, 0.0, 1)
    assert (t.n_critics, t.target_noise, t.target_noise_clip, t.policy_delay) == (2, 0.2, 0.5, 2)
    assert preset("td3", hidden=[64, 64]).hidden == (64, 64)
    with pytest.raises(ValueError, match="unknown preset"):
        preset("sac")


@pytest.mark.parametrize(
    "field, value, match",
    [
        ("tau", 0.0, "tau"),
        ("tau", 1.5, "tau"),
        ("actor_tau", -0.1, "actor_tau"),
        ("gamma", 1.0, "gamma"),
        ("gamma", -0.1, "gamma"),
        ("activation", "gelu", "activation"),
        ("loss", "l1", "loss"),
        ("n_critics", 0, "n_critics"),
        ("gradient_steps", 0.0, "gradient_steps"),
        ("policy_delay", 0, "policy_delay"),
        ("sigma_schedule", "cosine", "sigma_schedule"),
        ("caps_temporal", -1.0, "caps"),
        ("caps_sigma", 0.0, "caps"),
        ("noise", "pink", "noise"),
        ("hidden", (), "hidden"),
        ("q_max", float("nan"), "q_max"),
        ("q_max", -float("inf"), "q_max"),
        ("critic_hidden", (64, 0), "critic_hidden"),
        ("critic_norm_layers", -1, "critic_norm_layers"),
    ],
)
def test_config_validation(field, value, match):
    with pytest.raises(ValueError, match=match):
        DDPGConfig(**{field: value})


def test_critic_hidden_sizes_the_critics_only():
    agent = DDPG(OBS, ACT, preset("td3", hidden=[16, 16], critic_hidden=[32, 24, 8]))
    crit = [tuple(p.shape) for n, p in agent.critic.named_parameters() if n.endswith("weight")]
    assert crit == [(2, OBS + ACT, 32), (2, 32, 24), (2, 24, 8), (2, 8, 1)]
    assert [m.out_features for m in agent.actor if isinstance(m, nn.Linear)] == [16, 16, ACT]
    same = DDPG(OBS, ACT, preset("td3", hidden=[16, 16]))
    assert [tuple(p.shape) for p in same.critic.parameters()][0] == (2, OBS + ACT, 16)
    agent.update(random_batch())  # the wider critics train with the narrow actor


def test_exponential_schedule_needs_positive_sigmas():
    with pytest.raises(ValueError, match="exponential"):
        DDPGConfig(sigma_schedule="exponential", sigma_final=0.0)


# --- target --------------------------------------------------------------------------------------
def test_target_bootstraps_through_truncation_not_termination():
    cfg = preset("td3", gamma=0.9, target_noise=0.0)
    agent = DDPG(OBS, ACT, cfg)
    set_constant_q(agent.critic_target, [5.0, 3.0])
    buf = agent.make_buffer(8)
    for r, term, trunc in [(1.0, False, False), (2.0, False, True), (3.0, True, False)]:
        buf.add(np.zeros(OBS), np.zeros(ACT), r, np.ones(OBS), term, trunc)
    b = buf.gather(np.arange(3))
    y = agent.target(b.reward, b.next_obs, b.discount)
    # min(5, 3) = 3; the truncated transition still bootstraps, the terminal one does not
    torch.testing.assert_close(y, torch.tensor([1 + 0.9 * 3, 2 + 0.9 * 3, 3.0]))


def test_q_max_caps_the_bootstrapped_value_only():
    b = random_batch(16)
    agent = DDPG(OBS, ACT, preset("td3", target_noise=0.0, q_max=2.5))
    set_constant_q(agent.critic_target, [5.0, 3.0])  # min 3 > q_max: capped at 2.5
    torch.testing.assert_close(agent.target(b.reward, b.next_obs, b.discount), b.reward + 0.99 * 2.5)
    set_constant_q(agent.critic_target, [5.0, -3.0])  # below the cap: untouched
    torch.testing.assert_close(agent.target(b.reward, b.next_obs, b.discount), b.reward - 0.99 * 3.0)
    off = DDPG(OBS, ACT, preset("td3", target_noise=0.0, q_max=float("inf")))  # inf: no cap
    set_constant_q(off.critic_target, [5e6, 3e6])
    torch.testing.assert_close(off.target(b.reward, b.next_obs, b.discount), b.reward + 0.99 * 3e6)


def test_single_critic_and_ensemble_targets():
    b = random_batch(16)
    one = DDPG(OBS, ACT, preset("ddpg"))
    set_constant_q(one.critic_target, [4.0])
    torch.testing.assert_close(one.target(b.reward, b.next_obs, b.discount), b.reward + 0.99 * 4.0)

    values = [4.0, -1.0, 2.0, 7.0]
    ens_all = DDPG(OBS, ACT, preset("td3", n_critics=4, ensemble_target="all"))
    set_constant_q(ens_all.critic_target, values)
    torch.testing.assert_close(
        ens_all.target(b.reward, b.next_obs, b.discount), b.reward + 0.99 * -1.0
    )

    ens_pair = DDPG(OBS, ACT, preset("td3", n_critics=4, ensemble_target="pair"))
    set_constant_q(ens_pair.critic_target, values)
    pair_mins = {min(a, c) for i, a in enumerate(values) for c in values[i + 1 :]}
    seen = set()
    for _ in range(60):
        q = ((ens_pair.target(b.reward, b.next_obs, b.discount) - b.reward) / 0.99)[0].item()
        seen.add(round(q, 4))
    assert seen <= pair_mins and len(seen) >= 3  # random pairs, min within the pair


def test_target_smoothing_noise_stays_within_clip():
    agent = DDPG(OBS, ACT, preset("td3", target_noise=5.0, target_noise_clip=0.3))
    with torch.no_grad():  # actor target outputs tanh(0) = 0
        agent.actor_target[-2].weight.zero_()
        agent.actor_target[-2].bias.zero_()
    a = agent.target_action(torch.randn(4000, OBS))
    assert a.abs().max().item() == pytest.approx(0.3)
    assert ((a.abs() - 0.3).abs() < 1e-6).float().mean() > 0.8  # huge std: mostly at the clip

    agent = DDPG(OBS, ACT, preset("td3"))  # noise 0.2 clip 0.5 around pi'(s), then clamp to [-1, 1]
    s = torch.randn(4000, OBS) * 10
    base = agent.actor_target(s).detach()
    a = agent.target_action(s)
    assert (a - base).abs().max() <= 0.5 + 1e-6 and a.abs().max() <= 1.0
    assert (a - base).std() > 0.1

    plain = DDPG(OBS, ACT, preset("ddpg"))
    torch.testing.assert_close(plain.target_action(s), plain.actor_target(s).detach())


# --- updates -------------------------------------------------------------------------------------
def td_loss(agent: DDPG, b: Batch) -> float:
    with torch.no_grad():
        y = agent.target(b.reward, b.next_obs, b.discount)
        return ((agent.critic(b.obs, b.action) - y) ** 2).sum(0).mean().item()


@pytest.mark.parametrize("loss", ["mse", "huber"])
def test_updates_reduce_td_loss_on_a_fixed_batch(loss):
    agent = DDPG(
        OBS, ACT, preset("td3", hidden=(64, 64), loss=loss, target_noise=0.0, critic_lr=1e-3)
    )
    b = random_batch(128)
    before = td_loss(agent, b)
    agent.update(b)  # n_updates = 1: no actor or target step with policy_delay 2
    assert td_loss(agent, b) < before
    for _ in range(150):
        m = agent.update(b)
    assert td_loss(agent, b) < 0.3 * before
    assert set(m) == {"critic_loss", "actor_loss", "q_mean", "td_abs"}
    assert all(
        isinstance(v, torch.Tensor) and v.dim() == 0 and not v.requires_grad for v in m.values()
    )


def test_polyak_tau_one_copies_exactly_and_general_tau_interpolates():
    agent = DDPG(OBS, ACT, preset("ddpg", tau=1.0))
    agent.update(random_batch())
    for tgt, src in ((agent.actor_target, agent.actor), (agent.critic_target, agent.critic)):
        for pt, ps in zip(tgt.parameters(), src.parameters(), strict=True):
            assert torch.equal(pt, ps)

    a, b = torch.nn.Linear(3, 3), torch.nn.Linear(3, 3)
    old = [p.detach().clone() for p in a.parameters()]
    polyak_(a, b, 0.25)
    for pa, po, pb in zip(a.parameters(), old, b.parameters(), strict=True):
        torch.testing.assert_close(pa, 0.75 * po + 0.25 * pb)


def test_the_actor_target_moves_at_actor_tau_and_the_critic_targets_at_tau():
    agent = DDPG(OBS, ACT, preset("ddpg", tau=1.0, actor_tau=0.25))
    actor_target0 = [p.detach().clone() for p in agent.actor_target.parameters()]
    agent.update(random_batch())
    for pt, ps in zip(agent.critic_target.parameters(), agent.critic.parameters(), strict=True):
        assert torch.equal(pt, ps)  # tau 1: a copy
    for pt, p0, ps in zip(agent.actor_target.parameters(), actor_target0, agent.actor.parameters(),
                          strict=True):
        torch.testing.assert_close(pt, 0.75 * p0 + 0.25 * ps)


def test_policy_delay_updates_actor_and_targets_every_other_step():
    agent = DDPG(OBS, ACT, preset("td3"))
    b = random_batch()
    actor0 = [p.clone() for p in agent.actor.parameters()]
    target0 = [p.clone() for p in agent.critic_target.parameters()]
    agent.update(b)
    assert all(torch.equal(p, q) for p, q in zip(agent.actor.parameters(), actor0, strict=True))
    assert all(
        torch.equal(p, q) for p, q in zip(agent.critic_target.parameters(), target0, strict=True)
    )
    agent.update(b)
    assert not all(torch.equal(p, q) for p, q in zip(agent.actor.parameters(), actor0, strict=True))
    assert not all(
        torch.equal(p, q) for p, q in zip(agent.critic_target.parameters(), target0, strict=True)
    )


def test_actor_step_leaves_the_critic_update_untouched():
    b = random_batch()
    agent = DDPG(OBS, ACT, preset("ddpg"))  # policy_delay 1: an actor step follows every critic step
    twin = DDPG(OBS, ACT, preset("ddpg"))
    agent.update(b)
    y = twin.target(b.reward, b.next_obs, b.discount)
    ((twin.critic(b.obs, b.action) - y) ** 2).sum(0).mean().backward()  # the critic loss alone
    reference = torch.optim.Adam(twin.critic.parameters(), lr=twin.cfg.critic_lr, fused=True)
    reference.step()
    for p, q in zip(agent.critic.parameters(), twin.critic.parameters(), strict=True):
        assert p.requires_grad and p.grad is None  # gradients go straight to the optimiser
        assert torch.equal(p, q)
    assert not all(torch.equal(p, q) for p, q in zip(agent.actor.parameters(), twin.actor.parameters(), strict=True))


@pytest.mark.parametrize("term", ["caps_temporal", "caps_spatial"])
def test_caps_terms_make_the_actor_smoother(term):
    """With a flat critic (constant Q) only the CAPS term moves the actor: its output difference
    between s and s' (temporal) or s and s + noise (spatial) must shrink; without it, nothing moves."""
    b = random_batch(seed=3)

    def spread(agent: DDPG) -> float:
        with torch.no_grad():
            other = b.next_obs if term == "caps_temporal" else b.obs + 0.3 * torch.randn(b.obs.shape)
            return float((agent.actor(b.obs) - agent.actor(other)).square().sum(-1).mean())

    plain = DDPG(OBS, ACT, preset("ddpg"))
    smooth = DDPG(OBS, ACT, preset("ddpg", **{term: 1.0, "caps_sigma": 0.3}))
    for agent in (plain, smooth):
        set_constant_q(agent.critic, [0.0])
        set_constant_q(agent.critic_target, [0.0])
    torch.manual_seed(0)
    before = spread(smooth)
    actor0 = [p.clone() for p in plain.actor.parameters()]
    for _ in range(200):
        plain._actor_step(b.obs, b.next_obs)
        smooth._actor_step(b.obs, b.next_obs)
    assert all(torch.equal(p, q) for p, q in zip(plain.actor.parameters(), actor0, strict=True))
    torch.manual_seed(0)
    assert spread(smooth) < 0.2 * before


def test_caps_leaves_the_reported_actor_loss_as_minus_q():
    agent = DDPG(OBS, ACT, preset("ddpg", caps_temporal=5.0, caps_spatial=5.0))
    set_constant_q(agent.critic, [2.5])
    assert float(agent._actor_step(random_batch().obs, random_batch(seed=1).obs)) == pytest.approx(-2.5)


def test_fast_adam_matches_torch_adam_bit_for_bit_through_a_checkpoint():
    torch.manual_seed(0)
    nets = [nn.Sequential(nn.Linear(5, 8), nn.ReLU(), nn.Linear(8, 2)) for _ in range(2)]
    nets[1].load_state_dict(nets[0].state_dict())
    fast = FastAdam(nets[0].parameters(), lr=1e-2)
    ref = torch.optim.Adam(nets[1].parameters(), lr=1e-2, fused=True)
    x = torch.randn(64, 5)
    for i in range(6):
        loss0, loss1 = (net(x * (i + 1)).square().mean() for net in nets)
        fast.apply(torch.autograd.grad(loss0, list(nets[0].parameters())))
        ref.zero_grad()
        loss1.backward()
        ref.step()
        if i == 2:  # a checkpoint round trip in the middle
            state = fast.state_dict()
            fast = FastAdam(nets[0].parameters(), lr=1e-2)
            fast.load_state_dict(state)
    for p, q in zip(nets[0].parameters(), nets[1].parameters(), strict=True):
        assert torch.equal(p, q)
    assert fast.steps == 6
    # the layouts are one: torch's Adam resumes from FastAdam's state and the other way round
    mine, theirs = fast.state_dict(), ref.state_dict()
    assert sorted(mine["param_groups"][0]) == sorted(theirs["param_groups"][0])
    for i, st in theirs["state"].items():
        assert set(mine["state"][i]) == set(st)
        assert all(torch.equal(mine["state"][i][k], st[k]) for k in st)
    ref.load_state_dict(mine)
    back = FastAdam(nets[0].parameters(), lr=1e-2)
    back.load_state_dict(theirs)
    x = torch.randn(64, 5)
    back.apply(torch.autograd.grad(nets[0](x).square().mean(), list(nets[0].parameters())))
    ref.zero_grad()
    nets[1](x).square().mean().backward()
    ref.step()
    for p, q in zip(nets[0].parameters(), nets[1].parameters(), strict=True):
        assert torch.equal(p, q)


def test_building_an_agent_does_not_import_torch_dynamo():
    """torch.optim's first optimiser imports torch._dynamo (over a second of start-up)."""
    code = ("import sys\nimport torch\nfrom flightrl.agents.ddpg import DDPG\n"
            "agent = DDPG(10, 2)\n"
            "agent.actor_opt.apply([torch.ones_like(p) for p in agent.actor.parameters()])\n"
            "print('torch._dynamo' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_clip_grad_norm_matches_torch():
    torch.manual_seed(0)
    params = [torch.randn(3, 4, requires_grad=True), torch.randn(7, requires_grad=True)]
    grads = [torch.randn(3, 4) * 10, torch.randn(7) * 10]
    for p, g in zip(params, grads, strict=True):
        p.grad = g.clone()
    want = torch.nn.utils.clip_grad_norm_(params, 1.5, foreach=True)
    got = clip_grad_norm_(grads, 1.5)
    assert torch.equal(got, want) and all(torch.equal(p.grad, g) for p, g in zip(params, grads, strict=True))
    assert float(torch.linalg.vector_norm(torch.cat([g.flatten() for g in grads]))) == pytest.approx(1.5, rel=1e-5)


def test_train_step_follows_the_utd_ratio():
    for utd, want in [(1.0, 30), (0.5, 15), (3.0, 90), (0.25, 7)]:
        agent = DDPG(
            OBS, ACT, preset("td3", learning_starts=100, batch_size=32, gradient_steps=utd)
        )
        buf = filled_buffer(agent, 200)
        for step in range(131):
            agent.train_step(buf, step)
        assert agent.n_updates == want, utd
    # a trainer that calls every 10 steps gets the same number of updates, in bursts
    agent = DDPG(OBS, ACT, preset("td3", learning_starts=100, batch_size=32, gradient_steps=0.5))
    buf = filled_buffer(agent, 200)
    for step in range(0, 131, 10):
        agent.train_step(buf, step)
    assert agent.n_updates == 15
    assert agent.train_step(buf, 130) is None  # nothing more owed


def test_train_step_draws_the_late_batch_size_from_its_step_on():
    agent = DDPG(OBS, ACT, preset("td3", learning_starts=0, batch_size=32, gradient_steps=1.0,
                                  late_batch_size=96, late_batch_from=10))
    buf = filled_buffer(agent, 200)
    drawn, sample = [], buf.sample
    buf.sample = lambda n, rng: drawn.append(n) or sample(n, rng)
    for step in range(1, 13):
        agent.train_step(buf, step)
    assert drawn == [32] * 9 + [96] * 3  # one update a step; from env step 10 on, 96 samples
    assert agent.n_updates == 12


def test_train_step_updates_priorities():
    agent = DDPG(OBS, ACT, preset("td3", learning_starts=0, batch_size=32, prioritized=True))
    buf = filled_buffer(agent, 100)
    assert buf.prioritized and np.allclose(buf.tree.leaves, 1.0)
    m = agent.train_step(buf, 20)
    assert agent.n_updates == 20 and m is not None
    assert not np.allclose(buf.tree.leaves, 1.0)


def test_make_buffer_uses_config():
    agent = DDPG(OBS, ACT, preset("td3", n_step=3, gamma=0.95, prioritized=True, per_alpha=0.7))
    buf = agent.make_buffer(64, n_envs=4)
    assert (buf.n_step, buf.gamma, buf.prioritized, buf.alpha, buf.n_envs) == (
        3,
        0.95,
        True,
        0.7,
        4,
    )


# --- acting and noise ----------------------------------------------------------------------------
def test_act_shapes_range_and_warmup():
    agent = DDPG(OBS, ACT, preset("td3", learning_starts=10, sigma_init=0.5))
    obs = np.random.default_rng(0).normal(size=(7, OBS)).astype(np.float32) * 100
    det = agent.act(obs, deterministic=True)
    assert det.shape == (7, ACT) and det.dtype == np.float32 and np.abs(det).max() <= 1
    assert agent.act(obs[0], deterministic=True).shape == (ACT,)
    warm = agent.explore(obs, step=3)  # before learning_starts: uniform, unrelated to the actor
    assert np.abs(warm).max() <= 1 and not np.allclose(warm, det, atol=0.3)
    noisy = agent.explore(obs, step=10)
    assert np.abs(noisy).max() <= 1 and 0 < np.abs(noisy - det).mean() < 1.0
    np.testing.assert_array_equal(agent.act(obs, deterministic=True), det)  # eval: no noise


def test_sigma_schedules():
    assert sigma_at(500, 0.4, 0.1, 1000, "constant") == 0.4
    assert sigma_at(500, 0.4, 0.1, 1000, "linear") == pytest.approx(0.25)
    assert sigma_at(500, 0.4, 0.1, 1000, "exponential") == pytest.approx(0.2)
    assert sigma_at(5000, 0.4, 0.1, 1000, "linear") == pytest.approx(0.1)
    agent = DDPG(
        OBS,
        ACT,
        preset("td3", sigma_init=0.3, sigma_final=0.05, sigma_schedule="linear", sigma_steps=100),
    )
    assert agent.sigma(0) == pytest.approx(0.3) and agent.sigma(100) == pytest.approx(0.05)


def test_ou_noise_is_correlated_and_resets():
    ou = OUNoise(ACT, theta=0.15, dt=1.0)
    rng = np.random.default_rng(0)
    xs = np.stack([ou.sample(0.2, rng, 3) for _ in range(3000)])  # (T, 3, ACT)
    lag1 = np.corrcoef(xs[:-1, 0, 0], xs[1:, 0, 0])[0, 1]
    assert lag1 == pytest.approx(0.85, abs=0.05)  # 1 - theta dt
    assert xs[500:, :, :].std() == pytest.approx(0.2 / np.sqrt(1 - 0.85**2), rel=0.15)
    ou.reset(np.array([True, False, False]))
    assert np.all(ou.x[0] == 0) and np.all(ou.x[1] != 0)
    agent = DDPG(OBS, ACT, preset("td3", noise="ou", learning_starts=0))
    agent.explore(np.zeros((2, OBS)), 0)
    agent.reset_noise(np.array([False, True]))
    assert np.all(agent.noise.x[1] == 0) and np.any(agent.noise.x[0] != 0)


# --- determinism and checkpoints -----------------------------------------------------------------
def short_run(seed: int, steps: int = 120, agent: DDPG | None = None, start: int = 0, buf=None):
    cfg = preset("td3", hidden=(32, 32), learning_starts=40, batch_size=16, noise="ou")
    agent = agent or DDPG(OBS, ACT, cfg, seed=seed)
    buf = buf or agent.make_buffer(1000, n_envs=2)
    env_rng = np.random.default_rng(123)
    obs = env_rng.normal(size=(2, OBS))
    for step in range(start, start + steps, 2):
        a = agent.explore(obs, step)
        nxt = (
            0.9 * obs
            + 0.1 * np.pad(a, ((0, 0), (0, OBS - ACT)))
            + 0.01 * env_rng.normal(size=(2, OBS))
        )
        buf.add(obs, a, -np.square(nxt).sum(1), nxt, np.zeros(2), np.zeros(2))
        obs = nxt
        agent.train_step(buf, step + 2)
    return agent, buf


def test_same_seed_reproduces_bit_for_bit_and_ignores_global_rng():
    torch.manual_seed(1)
    a, _ = short_run(seed=7)
    torch.manual_seed(999)
    np.random.seed(5)
    b, _ = short_run(seed=7)
    c, _ = short_run(seed=8)
    assert a.n_updates == b.n_updates == 80
    assert all(torch.equal(x, y) for x, y in zip(params(a), params(b), strict=True))
    assert not all(torch.equal(x, y) for x, y in zip(params(a), params(c), strict=True))


def test_state_dict_round_trip_resumes_identically():
    a, buf = short_run(seed=3)
    f = io.BytesIO()
    torch.save(a.state_dict(), f)
    f.seek(0)
    state = torch.load(f, weights_only=True)  # only tensors and plain python types
    b = DDPG(OBS, ACT, a.cfg, seed=12345)  # a different seed: everything must come from the state
    b.load_state_dict(state)
    assert (b.n_updates, b.env_step) == (a.n_updates, a.env_step)
    buf_b = agent_buffer_copy(buf)
    short_run(seed=3, steps=40, agent=a, start=120, buf=buf)
    short_run(seed=3, steps=40, agent=b, start=120, buf=buf_b)
    assert all(torch.equal(x, y) for x, y in zip(params(a), params(b), strict=True))
    for oa, ob in ((a.actor_opt, b.actor_opt), (a.critic_opt, b.critic_opt)):
        sa, sb = oa.state_dict()["state"], ob.state_dict()["state"]
        assert sa.keys() == sb.keys()
        assert all(torch.equal(sa[i][k], sb[i][k]) for i in sa for k in sa[i])


def agent_buffer_copy(buf: ReplayBuffer) -> ReplayBuffer:
    other = ReplayBuffer(buf.obs_dim, buf.act_dim, buf.capacity, n_envs=buf.n_envs)
    for name in ("obs", "action", "reward", "next_obs", "terminated", "done", "valid"):
        getattr(other, name)[:] = getattr(buf, name)
    other.pos, other.full, other.n_valid = buf.pos, buf.full, buf.n_valid
    return other


def test_load_state_dict_rejects_other_architecture():
    a = DDPG(OBS, ACT, preset("td3", hidden=(32, 32)))
    b = DDPG(OBS, ACT, preset("td3", hidden=(64, 64)))
    with pytest.raises(ValueError, match="hidden"):
        b.load_state_dict(a.state_dict())


def test_policy_export_and_load(tmp_path):
    agent = DDPG(OBS, ACT, preset("td3", hidden=(32, 16), activation="elu"))
    agent.update(random_batch())
    agent.update(random_batch())
    path = tmp_path / "policy.pt"
    agent.save_policy(path, extra={"obs_mean": torch.zeros(OBS), "note": "hover"})
    raw = torch.load(path, weights_only=True)
    assert raw["spec"] == {"obs_dim": OBS, "act_dim": ACT, "hidden": [32, 16], "activation": "elu"}
    assert raw["spec"] == agent.actor_spec()
    assert set(raw["state_dict"]) == set(agent.actor.state_dict())  # actor only, no critics
    policy = load_policy(path)
    obs = np.random.default_rng(0).normal(size=(9, OBS)).astype(np.float32)
    np.testing.assert_array_equal(policy(obs), agent.act(obs, deterministic=True))
    assert policy(obs[0]).shape == (ACT,) and policy.extra["note"] == "hover"
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"garbage")
    with pytest.raises(ValueError, match="bad.pt"):
        load_policy(bad)


# --- learning ------------------------------------------------------------------------------------
def evaluate(policy, episodes: int = 5) -> float:
    env = gym.make("Pendulum-v1")
    returns = []
    for ep in range(episodes):
        obs, _ = env.reset(seed=1000 + ep)
        total, done = 0.0, False
        while not done:
            obs, r, term, trunc, _ = env.step(2.0 * policy(obs))
            total += r
            done = term or trunc
        returns.append(total)
    return float(np.mean(returns))


def train_pendulum(cfg: DDPGConfig, steps: int, seed: int = 0) -> DDPG:
    env = gym.make("Pendulum-v1")  # torque in [-2, 2]: actions are scaled by 2
    agent = DDPG(3, 1, cfg, seed=seed)
    buf = agent.make_buffer(steps)
    obs, _ = env.reset(seed=seed)
    for step in range(steps):
        action = agent.explore(obs[None], step)[0]
        next_obs, reward, term, trunc, _ = env.step(2.0 * action)
        buf.add(obs, action, reward, next_obs, term, trunc)  # next_obs is real, also at a time-out
        obs = next_obs
        if term or trunc:
            obs, _ = env.reset()
        agent.train_step(buf, step + 1)
    return agent


def test_td3_learns_pendulum():
    """~10 s: 6000 steps of TD3 64x64 take Pendulum from about -1200 (random) to about -250."""
    cfg = preset(
        "td3", hidden=(64, 64), learning_starts=1000, batch_size=128, actor_lr=1e-3, critic_lr=1e-3
    )
    rng = np.random.default_rng(0)
    random_return = evaluate(lambda obs: rng.uniform(-1, 1, 1))
    agent = train_pendulum(cfg, steps=6000)
    trained = evaluate(lambda obs: agent.act(obs, deterministic=True))
    assert random_return < -900
    assert trained > -600 and trained > random_return + 500, (random_return, trained)


@pytest.mark.slow
@pytest.mark.parametrize(
    "overrides",
    [
        dict(),
        dict(n_step=3),
        dict(prioritized=True, per_alpha=0.4, per_beta_steps=5000),
        dict(n_critics=5),
        dict(
            noise="ou",
            sigma_init=0.3,
            sigma_final=0.05,
            sigma_schedule="exponential",
            sigma_steps=6000,
        ),
        dict(loss="huber", critic_layer_norm=True),
    ],
)
def test_variants_learn_pendulum(overrides):
    base = dict(
        hidden=(64, 64), learning_starts=1000, batch_size=128, actor_lr=1e-3, critic_lr=1e-3
    )
    for name in ("td3", "ddpg"):
        agent = train_pendulum(preset(name, **{**base, **overrides}), steps=8000)
        trained = evaluate(lambda obs, agent=agent: agent.act(obs, deterministic=True))
        assert trained > -600, (name, overrides, trained)


def test_learning_rates_decay_linearly_over_their_window_and_the_updates_use_them():
    cfg = preset("td3", hidden=(32, 32), learning_starts=40, batch_size=16, actor_lr=1e-3,
                 critic_lr=2e-3, lr_final_scale=0.1, lr_decay_start=60, lr_decay_steps=40)
    agent, buf = short_run(seed=0, agent=DDPG(OBS, ACT, cfg, seed=0))  # to env step 120
    assert [agent.lr_scale(s) for s in (0, 60, 80, 100, 500)] == pytest.approx([1, 1, 0.55, 0.1, 0.1])
    assert agent.actor_opt.param_groups[0]["lr"] == pytest.approx(1e-4)
    assert agent.critic_opt.param_groups[0]["lr"] == pytest.approx(2e-4)
    # the same run without the decay ends elsewhere: the rates reached the updates
    plain, _ = short_run(seed=0, agent=DDPG(OBS, ACT, dataclasses.replace(cfg, lr_final_scale=1.0), seed=0))
    assert not all(torch.equal(p, q) for p, q in zip(params(agent), params(plain), strict=True))
    with pytest.raises(ValueError, match="lr_final_scale"):
        preset("td3", lr_final_scale=0.0)


def test_an_asymmetric_actor_sees_only_the_first_inputs_and_the_critics_all():
    agent = DDPG(OBS, ACT, preset("td3", hidden=(32, 32)), actor_obs_dim=OBS - 3)
    assert agent.actor[0].in_features == OBS - 3 and agent.actor_spec()["obs_dim"] == OBS - 3
    obs = np.random.default_rng(0).normal(size=(5, OBS)).astype(np.float32)
    other = obs.copy()
    other[:, -3:] += 1.0  # only the privileged part differs
    assert np.array_equal(agent.act(obs, deterministic=True), agent.act(other, deterministic=True))
    with torch.no_grad():
        a = torch.zeros(5, ACT)
        assert not torch.equal(agent.critic(torch.from_numpy(obs), a), agent.critic(torch.from_numpy(other), a))
    before = [p.clone() for p in agent.actor.parameters()]
    for _ in range(2):  # a critic step, then a critic and an actor step
        agent.update(random_batch())
    assert not all(torch.equal(p, q) for p, q in zip(agent.actor.parameters(), before, strict=True))
    with pytest.raises(ValueError, match="actor_obs_dim"):
        DDPG(OBS, ACT, actor_obs_dim=OBS + 1)
