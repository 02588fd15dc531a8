"""The agents' MLPs, and a hand-written backward pass for them.

For the small networks of flight control (64x64, batch 256) on a CPU, autograd's graph and engine
cost as much as the matmuls: an autograd TD3 update is ~1.15 ms, the same update through
:func:`forward_saving` / :func:`backward` ~0.8 ms (see bench/results/train_speed_notes.md). The
backward runs the same aten kernels autograd would (``threshold_backward``, ``tanh_backward``,
``native_layer_norm_backward``, ...), so gradients agree with autograd's to float rounding
(tests/test_networks.py checks every layer type). RLtools ("Learning to Fly in Seconds") takes
the same route in C++.

Shapes: the actor maps (B, in) -> (B, out) with ``nn.Linear`` layers, weight (out, in); the
critics map (B, in) or (N, B, in) -> (N, B, out) with :class:`EnsembleLinear`, weight (N, in, out).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn
from torch.ops import aten

from flightrl.agents.anchor import anchor_vectors

ACTIVATIONS: dict[str, type[nn.Module]] = {
    "relu": nn.ReLU,
    "tanh": nn.Tanh,
    "elu": nn.ELU,
    "silu": nn.SiLU,
}
LAYER_NORM_EPS = 1e-5  # F.layer_norm's default


def make_actor(
    obs_dim: int, act_dim: int, hidden: tuple[int, ...], activation: str,
    anchor: dict | None = None,
) -> nn.Sequential:
    """Deterministic MLP policy obs -> action in [-1, 1] (tanh output); with ``anchor`` (a
    `flightrl.agents.anchor.anchor_spec`), an :class:`AnchoredActor` of the same layers."""
    layers: list[nn.Module] = []
    sizes = (obs_dim, *hidden)
    for a, b in zip(sizes[:-1], sizes[1:], strict=True):
        layers += [nn.Linear(a, b), ACTIVATIONS[activation]()]
    layers += [nn.Linear(sizes[-1], act_dim), nn.Tanh()]
    return nn.Sequential(*layers) if anchor is None else AnchoredActor(anchor, obs_dim, *layers)


class AnchoredActor(nn.Sequential):
    """The actor's layers, anchored at trim: ``tanh(z(x) - z(x * mask + fill))``, z the layers
    before the output tanh (see `flightrl.agents.anchor`). The same parameters and state dict as
    the plain actor, so either loads the other's weights; ``anchor`` is the spec it was built from.
    """

    __jit_ignored_attributes__ = ["anchor"]

    def __init__(self, anchor: dict, obs_dim: int, *layers: nn.Module) -> None:
        super().__init__(*layers)
        self.n_body = len(layers) - 1
        self.anchor = {"zero": [list(r) for r in anchor["zero"]], "one": list(anchor["one"])}
        mask, fill = anchor_vectors(self.anchor, obs_dim)
        self.register_buffer("anchor_mask", torch.from_numpy(mask), persistent=False)
        self.register_buffer("anchor_fill", torch.from_numpy(fill), persistent=False)

    def stacked(self, x: torch.Tensor) -> torch.Tensor:
        """[x; anchor(x)]: (2B, D) from (B, D), the body's input."""
        return torch.cat([x, x * self.anchor_mask + self.anchor_fill], dim=0)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        n = x.shape[0]
        h = self.stacked(x)
        i = 0
        for layer in self:  # every layer but the output tanh, on both halves
            if i < self.n_body:
                h = layer(h)
            i += 1
        return torch.tanh(h[:n] - h[n:])


def mlp_forward(net: nn.Sequential, x: torch.Tensor) -> torch.Tensor:
    """``net(x)`` without ``Module.__call__``'s hook machinery (a few us a layer, hot path)."""
    if isinstance(net, AnchoredActor):
        return net.forward(x)
    for layer in net:
        x = layer.forward(x)
    return x


class EnsembleLinear(nn.Module):
    """N independent linear layers in one batched matmul: (B, in) or (N, B, in) -> (N, B, out).

    Initialised like nn.Linear: U(-1/sqrt(in), 1/sqrt(in)) for weight and bias.
    """

    def __init__(self, n: int, in_features: int, out_features: int) -> None:
        super().__init__()
        bound = 1.0 / math.sqrt(in_features)
        self.weight = nn.Parameter(
            torch.empty(n, in_features, out_features).uniform_(-bound, bound)
        )
        self.bias = nn.Parameter(torch.empty(n, 1, out_features).uniform_(-bound, bound))

    def forward(self, x: torch.Tensor, members: slice | None = None) -> torch.Tensor:
        weight, bias = self.weight, self.bias
        if members is not None:
            weight, bias = weight[members], bias[members]
        if x.dim() == 2:  # same input for every member
            x = x.expand(weight.shape[0], *x.shape)
        return torch.baddbmm(bias, x, weight)


class EnsembleLayerNorm(nn.Module):
    """LayerNorm over features with a separate gain and bias per member: (N, B, h)."""

    def __init__(self, n: int, features: int) -> None:
        super().__init__()
        self.weight = nn.Parameter(torch.ones(n, 1, features))
        self.bias = nn.Parameter(torch.zeros(n, 1, features))

    def forward(self, x: torch.Tensor, members: slice | None = None) -> torch.Tensor:
        weight, bias = self.weight, self.bias
        if members is not None:
            weight, bias = weight[members], bias[members]
        return F.layer_norm(x, x.shape[-1:], eps=LAYER_NORM_EPS) * weight + bias


class Critics(nn.Module):
    """N critics Q_i(obs, action), evaluated together: returns (N, B)."""

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        n: int,
        hidden: tuple[int, ...],
        activation: str,
        layer_norm: bool = False,
        norm_layers: int = 0,
    ) -> None:
        """``layer_norm``: LayerNorm after the hidden layers, the first ``norm_layers`` of them
        (0 = all)."""
        super().__init__()
        sizes = (obs_dim + act_dim, *hidden)
        layers: list[nn.Module] = []
        for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:], strict=True)):
            layers.append(EnsembleLinear(n, a, b))
            if layer_norm and (norm_layers == 0 or i < norm_layers):
                layers.append(EnsembleLayerNorm(n, b))
            layers.append(ACTIVATIONS[activation]())
        layers.append(EnsembleLinear(n, sizes[-1], 1))
        self.net = nn.Sequential(*layers)
        self._per_member = tuple(isinstance(x, (EnsembleLinear, EnsembleLayerNorm)) for x in layers)

    def forward(
        self, obs: torch.Tensor, action: torch.Tensor, members: slice | None = None
    ) -> torch.Tensor:
        """Q values (N, B) of critics ``members`` (default all; ``slice(0, 1)`` = Q_1 only)."""
        x = torch.cat([obs, action], dim=-1)
        # layer.forward, not layer(): Module.__call__'s hook machinery cost ~40% of this forward
        for layer, per_member in zip(self.net, self._per_member, strict=True):
            x = layer.forward(x, members) if per_member else layer.forward(x)
        return x.squeeze(-1)


# --- the hand-written backward -----------------------------------------------------------------
Tape = list  # what forward_saving keeps per layer for backward


@torch.no_grad()
def forward_saving(
    layers: nn.Sequential, x: torch.Tensor, members: slice | None = None
) -> tuple[torch.Tensor, Tape]:
    """``layers(x)`` (actor or ``Critics.net``), keeping what :func:`backward` needs.

    ``members`` selects critics as in :meth:`Critics.forward`. No autograd graph is built.
    """
    if isinstance(layers, AnchoredActor):  # the body on [x; anchor(x)], then the difference
        n = x.shape[0]
        h, tape = _forward_saving(list(layers)[:-1], layers.stacked(x), None)
        out = torch.tanh(h[:n] - h[n:])
        return out, [*tape, out]
    return _forward_saving(layers, x, members)


def _forward_saving(layers: Sequence[nn.Module], x: torch.Tensor, members: slice | None
                    ) -> tuple[torch.Tensor, Tape]:
    tape: Tape = []
    for layer in layers:
        if isinstance(layer, nn.Linear):
            tape.append(x)
            x = torch.addmm(layer.bias, x, layer.weight.t())
        elif isinstance(layer, EnsembleLinear):
            tape.append(x)
            x = layer.forward(x, members)
        elif isinstance(layer, EnsembleLayerNorm):
            xhat, mean, rstd = aten.native_layer_norm(x, x.shape[-1:], None, None, LAYER_NORM_EPS)
            tape.append((x, xhat, mean, rstd))
            weight, bias = layer.weight, layer.bias
            if members is not None:
                weight, bias = weight[members], bias[members]
            x = torch.addcmul(bias, xhat, weight)
        elif isinstance(layer, (nn.ReLU, nn.Tanh)):
            x = layer.forward(x)
            tape.append(x)  # their derivatives are functions of the output
        elif isinstance(layer, (nn.ELU, nn.SiLU)):
            tape.append(x)  # theirs, of the input
            x = layer.forward(x)
        else:
            raise TypeError(f"forward_saving: no backward for {type(layer).__name__}")
    return x, tape


def _sum_to_bias(g: torch.Tensor) -> torch.Tensor:
    return g.sum(0) if g.dim() == 2 else g.sum(1, keepdim=True)


@torch.no_grad()
def backward(
    layers: nn.Sequential,
    tape: Tape,
    grad: torch.Tensor,
    members: slice | None = None,
    param_grads: bool = True,
    input_grad: bool = False,
) -> tuple[list[torch.Tensor], torch.Tensor | None]:
    """Backpropagate ``grad`` = dL/d(output) through a :func:`forward_saving` pass.

    Returns (gradients in ``layers.parameters()`` order, or [] if ``param_grads`` is False;
    dL/d(input) if ``input_grad``, else None). A critic input given as (B, in) gets the sum over
    members, (B, in). Parameter gradients need all members (``members=None``).
    """
    if param_grads and members is not None:
        raise ValueError("backward: parameter gradients need members=None")
    if isinstance(layers, AnchoredActor):  # d/dz of tanh(z - z_anchor): +g for x, -g for anchor(x)
        g = aten.tanh_backward(grad, tape[-1])
        grads, g = _backward(list(layers)[:-1], tape[:-1], torch.cat([g, -g]), None, param_grads,
                             input_grad)
        if g is not None:
            n = grad.shape[0]
            g = g[:n] + g[n:] * layers.anchor_mask
        return grads, g
    return _backward(layers, tape, grad, members, param_grads, input_grad)


def _backward(layers: Sequence[nn.Module], tape: Tape, grad: torch.Tensor, members: slice | None,
              param_grads: bool, input_grad: bool) -> tuple[list[torch.Tensor], torch.Tensor | None]:
    grads: list[torch.Tensor] = []
    g = grad
    for i in range(len(layers) - 1, -1, -1):
        layer, saved = layers[i], tape[i]
        if isinstance(layer, nn.Linear):
            if param_grads:
                grads += [g.sum(0), torch.mm(g.t(), saved)]
            if i > 0 or input_grad:
                g = torch.mm(g, layer.weight)
        elif isinstance(layer, EnsembleLinear):
            weight = layer.weight if members is None else layer.weight[members]
            if param_grads:
                inp = saved if saved.dim() == 3 else saved.expand(weight.shape[0], *saved.shape)
                grads += [_sum_to_bias(g), torch.bmm(inp.transpose(1, 2), g)]
            if i > 0 or input_grad:
                g = torch.bmm(g, weight.transpose(1, 2))
                if saved.dim() == 2:  # the members shared one input
                    g = g.sum(0)
        elif isinstance(layer, EnsembleLayerNorm):
            x, xhat, mean, rstd = saved
            weight = layer.weight if members is None else layer.weight[members]
            if param_grads:
                grads += [_sum_to_bias(g), _sum_to_bias(g * xhat)]
            g = aten.native_layer_norm_backward(
                g * weight, x, x.shape[-1:], mean, rstd, None, None, [True, False, False]
            )[0]
        elif isinstance(layer, nn.ReLU):
            g = aten.threshold_backward(g, saved, 0)
        elif isinstance(layer, nn.Tanh):
            g = aten.tanh_backward(g, saved)
        elif isinstance(layer, nn.ELU):
            g = aten.elu_backward(g, layer.alpha, 1.0, 1.0, False, saved)
        elif isinstance(layer, nn.SiLU):
            g = aten.silu_backward(g, saved)
    grads.reverse()  # they were collected last layer first, bias before weight
    return grads, (g if input_grad else None)
