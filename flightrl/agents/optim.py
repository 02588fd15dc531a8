"""Adam without torch.optim's machinery.

For the small networks of flight control (64x64), ``Optimizer.step()`` costs about 0.2 ms a call
on CPU in hooks, profiler records and state bookkeeping, as much as the fused kernel and half the
matmuls of the whole update; and building the first ``torch.optim.Optimizer`` imports
``torch._dynamo`` (1.3-1.8 s of a training run's start-up). :class:`FastAdam` runs torch's own
Adam kernel (``torch._fused_adam_``, or the same arithmetic in foreach kernels where a device
lacks it) on a list of gradients: results are bit for bit those of ``torch.optim.Adam(...,
fused=True).step()``, and ``state_dict()`` / ``load_state_dict()`` use ``torch.optim.Adam``'s
layout, so checkpoints written by either load into the other.
"""

from __future__ import annotations

import math

import torch


class FastAdam:
    """Adam on one list of parameters; :meth:`apply` takes the gradients in parameter order.

    ``param_groups`` is one group as in ``torch.optim.Adam`` (set ``param_groups[0]["lr"]`` to
    change the learning rate)."""

    def __init__(self, params, lr: float, betas: tuple[float, float] = (0.9, 0.999),
                 eps: float = 1e-8) -> None:
        params = list(params)
        if not params:
            raise ValueError("FastAdam got an empty parameter list")
        self.param_groups = [{"lr": lr, "betas": betas, "eps": eps, "weight_decay": 0.0,
                              "amsgrad": False, "maximize": False, "foreach": None,
                              "capturable": False, "differentiable": False, "fused": True,
                              "decoupled_weight_decay": False, "params": params}]
        self._step = torch.zeros((), dtype=torch.float32, device=params[0].device)
        self._exp_avg = [torch.zeros_like(p, memory_format=torch.preserve_format) for p in params]
        self._exp_avg_sq = [torch.zeros_like(p, memory_format=torch.preserve_format) for p in params]
        self._fused = True  # until the device says it has no fused kernel

    @property
    def params(self) -> list[torch.Tensor]:
        return self.param_groups[0]["params"]

    @property
    def steps(self) -> int:
        """Adam steps taken so far."""
        return int(self._step)

    def state_dict(self) -> dict:
        """``torch.optim.Adam.state_dict()``'s layout: per-parameter step, exp_avg, exp_avg_sq."""
        group = {k: v for k, v in self.param_groups[0].items() if k != "params"}
        group["params"] = list(range(len(self.params)))
        state = {i: {"step": self._step.clone(), "exp_avg": m.clone(), "exp_avg_sq": v.clone()}
                 for i, (m, v) in enumerate(zip(self._exp_avg, self._exp_avg_sq, strict=True))}
        return {"state": state, "param_groups": [group]}

    def load_state_dict(self, state_dict: dict) -> None:
        """Load a state from :meth:`state_dict` or from a one-group ``torch.optim.Adam``
        (hyperparameters come with it, as in torch; parameters without state start fresh)."""
        (group,) = state_dict["param_groups"]
        if len(group["params"]) != len(self.params):
            raise ValueError(f"optimiser state has {len(group['params'])} parameters, this one "
                             f"{len(self.params)}")
        for key in ("lr", "betas", "eps"):
            self.param_groups[0][key] = group[key]
        saved = state_dict["state"]
        steps = [float(saved[i]["step"]) for i in group["params"] if i in saved]
        self._step = torch.tensor(max(steps, default=0.0), dtype=torch.float32,
                                  device=self._step.device)
        for moments, key in ((self._exp_avg, "exp_avg"), (self._exp_avg_sq, "exp_avg_sq")):
            moments[:] = [torch.zeros_like(p) if i not in saved
                          else saved[i][key].to(p.device, p.dtype).clone()
                          for i, p in zip(group["params"], self.params, strict=True)]

    @torch.no_grad()
    def apply(self, grads: list[torch.Tensor] | tuple[torch.Tensor, ...]) -> None:
        """One Adam step with these gradients."""
        group, grads = self.param_groups[0], list(grads)
        beta1, beta2 = group["betas"]
        self._step.add_(1)
        if self._fused:
            try:
                torch._fused_adam_(
                    self.params, grads, self._exp_avg, self._exp_avg_sq, [],
                    [self._step] * len(grads), amsgrad=False, lr=group["lr"], beta1=beta1,
                    beta2=beta2, weight_decay=0.0, eps=group["eps"], maximize=False,
                )
                return
            except (RuntimeError, NotImplementedError):  # no fused kernel on this device
                self._fused = False
        step = float(self._step)
        torch._foreach_lerp_(self._exp_avg, grads, 1.0 - beta1)
        torch._foreach_mul_(self._exp_avg_sq, beta2)
        torch._foreach_addcmul_(self._exp_avg_sq, grads, grads, 1.0 - beta2)
        denom = torch._foreach_sqrt(self._exp_avg_sq)
        torch._foreach_div_(denom, math.sqrt(1.0 - beta2**step))
        torch._foreach_add_(denom, group["eps"])
        torch._foreach_addcdiv_(self.params, self._exp_avg, denom, -group["lr"] / (1.0 - beta1**step))


def clip_grad_norm_(grads: list[torch.Tensor] | tuple[torch.Tensor, ...], max_norm: float) -> torch.Tensor:
    """Scale ``grads`` in place so their global L2 norm is at most ``max_norm`` (as
    ``torch.nn.utils.clip_grad_norm_`` does to ``.grad``); returns the norm before clipping."""
    total = torch.linalg.vector_norm(torch.stack(torch._foreach_norm(list(grads), 2.0)), 2.0)
    torch._foreach_mul_(list(grads), torch.clamp(max_norm / (total + 1e-6), max=1.0))
    return total
