"""The hand-written backward of flightrl.agents.networks against autograd, layer by layer and
through DDPG's critic and actor losses."""

from __future__ import annotations

import copy

import pytest
import torch

from flightrl.agents import losses
from flightrl.agents.ddpg import DDPG, preset
from flightrl.agents.networks import ACTIVATIONS, Critics, backward, forward_saving, make_actor
from flightrl.agents.replay import Batch

OBS, ACT, B = 7, 3, 32


def close(mine, ref) -> None:
    assert len(mine) == len(ref)
    for m, r in zip(mine, ref, strict=True):
        assert m.shape == r.shape
        torch.testing.assert_close(m, r, rtol=1e-5, atol=1e-6)


def autograd_grads(net, x, grad_out, forward):
    x = x.clone().requires_grad_(True)
    params = list(net.parameters())
    out = forward(x)
    return torch.autograd.grad(out, [*params, x], grad_out), out


@pytest.mark.parametrize("activation", sorted(ACTIVATIONS))
def test_actor_gradients_match_autograd(activation):
    torch.manual_seed(0)
    actor = make_actor(OBS, ACT, (16, 8), activation)
    x, grad_out = torch.randn(B, OBS), torch.randn(B, ACT)
    ref, out_ref = autograd_grads(actor, x, grad_out, actor)
    out, tape = forward_saving(actor, x)
    grads, grad_x = backward(actor, tape, grad_out, input_grad=True)
    torch.testing.assert_close(out, out_ref)
    close([*grads, grad_x], ref)
    grads_only, none = backward(actor, tape, grad_out)
    assert none is None
    close(grads_only, ref[:-1])


@pytest.mark.parametrize("activation", sorted(ACTIVATIONS))
@pytest.mark.parametrize("layer_norm, norm_layers", [(False, 0), (True, 0), (True, 1)])
@pytest.mark.parametrize("n", [1, 2, 3])
def test_critic_gradients_match_autograd(activation, layer_norm, norm_layers, n):
    torch.manual_seed(1)
    critics = Critics(OBS, ACT, n, (16, 8), activation, layer_norm, norm_layers)
    norms = [type(x).__name__ for x in critics.net].count("EnsembleLayerNorm")
    assert norms == (0 if not layer_norm else norm_layers or 2)
    with torch.no_grad():  # LayerNorm starts at gain 1, bias 0: move it, so its grads are general
        for p in critics.parameters():
            p.add_(0.1 * torch.randn(p.shape))
    x, grad_out = torch.randn(B, OBS + ACT), torch.randn(n, B, 1)
    ref, out_ref = autograd_grads(critics.net, x, grad_out, lambda x: critics(x[:, :OBS], x[:, OBS:]).unsqueeze(-1))
    out, tape = forward_saving(critics.net, x)
    grads, grad_x = backward(critics.net, tape, grad_out, input_grad=True)
    torch.testing.assert_close(out, out_ref)
    close([*grads, grad_x], ref)  # the shared input's gradient is the sum over members


def test_critic_member_slice_gives_input_gradients_only():
    torch.manual_seed(2)
    critics = Critics(OBS, ACT, 2, (16,), "relu", True)
    x, grad_out = torch.randn(B, OBS + ACT), torch.randn(1, B, 1)
    members = slice(0, 1)
    ref, _ = autograd_grads(
        critics.net, x, grad_out, lambda x: critics(x[:, :OBS], x[:, OBS:], members).unsqueeze(-1)
    )
    _, tape = forward_saving(critics.net, x, members)
    grads, grad_x = backward(critics.net, tape, grad_out, members, param_grads=False, input_grad=True)
    assert grads == []
    close([grad_x], [ref[-1]])  # (the weights' autograd gradients are for member 0 only)
    with pytest.raises(ValueError, match="members=None"):
        backward(critics.net, tape, grad_out, members)


def test_forward_saving_refuses_a_layer_it_cannot_differentiate():
    with pytest.raises(TypeError, match="Dropout"):
        forward_saving(torch.nn.Sequential(torch.nn.Dropout()), torch.randn(2, 2))


def random_batch(seed: int = 0, weighted: bool = False) -> Batch:
    g = torch.Generator().manual_seed(seed)
    return Batch(
        torch.randn(B, OBS, generator=g), torch.rand(B, ACT, generator=g) * 2 - 1,
        torch.randn(B, generator=g), torch.randn(B, OBS, generator=g),
        0.99 * (torch.rand(B, generator=g) > 0.1).float(),
        torch.rand(B, generator=g) + 0.1 if weighted else None, None,
    )


def capture(opt) -> list:
    seen: list = []
    opt.apply = lambda grads: seen.append(list(grads))  # shadows FastAdam.apply: no step
    return seen


@pytest.mark.parametrize("overrides, weighted", [
    (dict(), False),
    (dict(loss="huber", huber_delta=0.3), False),
    (dict(loss="huber", huber_delta=0.3), True),
    (dict(n_critics=3, critic_layer_norm=True, activation="tanh"), True),
    (dict(n_critics=1, q_max=0.1), False),
])
def test_ddpg_critic_gradients_are_the_losss_autograd_gradients(overrides, weighted):
    agent = DDPG(OBS, ACT, preset("td3", hidden=(16, 16), policy_delay=10, **overrides), seed=3)
    reference = copy.deepcopy(agent)  # same weights and generator: the same target noise
    batch = random_batch(4, weighted)
    seen = capture(agent.critic_opt)
    metrics = agent.update(batch)

    cfg = reference.cfg
    # The plain losses of flightrl.agents.losses, drawing the target noise (and an ensemble's
    # pair) from the agent's generator in the order DDPG.target does.
    with torch.no_grad():
        a_next = reference.actor_target(batch.next_obs)
    noise = (torch.randn(a_next.shape, generator=reference.gen) * cfg.target_noise).clamp(
        -cfg.target_noise_clip, cfg.target_noise_clip) if cfg.target_noise > 0 else None
    members = (torch.randperm(cfg.n_critics, generator=reference.gen)[:2]
               if cfg.n_critics > 2 and cfg.ensemble_target == "pair" else None)
    y = losses.td_target(reference.critic_target, reference.actor_target, batch.reward,
                         batch.next_obs, batch.discount, noise, cfg.q_max, members)
    loss = losses.critic_loss(reference.critic, batch.obs, batch.action, y, cfg.loss,
                              cfg.huber_delta, batch.weights if weighted else None)
    close(seen[0], torch.autograd.grad(loss, list(reference.critic.parameters())))
    torch.testing.assert_close(metrics["critic_loss"], loss.detach())


@pytest.mark.parametrize("overrides", [
    dict(),
    dict(n_critics=4, activation="silu"),
    dict(caps_temporal=0.5, caps_spatial=2.0, caps_sigma=0.2, activation="elu"),
])
def test_ddpg_actor_gradients_are_the_losss_autograd_gradients(overrides):
    agent = DDPG(OBS, ACT, preset("td3", hidden=(16, 16), **overrides), seed=5)
    reference = copy.deepcopy(agent)
    batch = random_batch(6)
    seen = capture(agent.actor_opt)
    actor_loss = agent._actor_step(batch.obs, batch.next_obs)

    cfg, actor = reference.cfg, reference.actor
    eps = (torch.randn(batch.obs.shape, generator=reference.gen) * cfg.caps_sigma
           if cfg.caps_spatial else None)
    loss, q_loss = losses.actor_loss(actor, reference.critic, batch.obs, batch.next_obs,
                                     cfg.n_critics, cfg.caps_temporal, cfg.caps_spatial, eps)
    close(seen[0], torch.autograd.grad(loss, list(actor.parameters())))
    torch.testing.assert_close(actor_loss, q_loss.detach())
    assert all(p.grad is None for p in reference.critic.parameters())
