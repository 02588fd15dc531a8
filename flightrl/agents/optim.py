"""Adam without torch.optim's per-step Python machinery.

For the small networks of flight control (64x64), ``Optimizer.step()`` costs about 0.2 ms a call
on CPU in hooks, profiler records and state bookkeeping, as much as the fused kernel and half the
matmuls of the whole update. :class:`FastAdam` is a ``torch.optim.Adam`` (fused where the device
has the kernel) whose :meth:`FastAdam.apply` runs the same update from a list of gradients
straight into that kernel: results are bit for bit those of ``step()``, and ``state_dict()`` /
``load_state_dict()`` are Adam's, so checkpoints do not change.
"""

from __future__ import annotations

import torch


class FastAdam(torch.optim.Adam):
    """Adam on one parameter group; :meth:`apply` takes the gradients (e.g. from
    ``torch.autograd.grad``) in parameter order."""

    def __init__(self, params, lr: float) -> None:
        params = list(params)
        try:
            super().__init__(params, lr=lr, fused=True)
        except (RuntimeError, TypeError, ValueError):  # no fused kernel for this device
            super().__init__(params, lr=lr, foreach=True)
        self._lists: tuple[list, list, list, list] | None = None
        self._state_lists()  # now: state first made inside inference_mode could not change outside

    def load_state_dict(self, state_dict: dict) -> None:
        super().load_state_dict(state_dict)
        self._lists = None  # the state tensors were replaced

    def _state_lists(self) -> tuple[list, list, list, list]:
        """(params, exp_avg, exp_avg_sq, step), initialised as Adam._init_group does, except
        that every parameter's "step" is one shared tensor (each step updates them all)."""
        if self._lists is None:
            params = self.param_groups[0]["params"]
            for p in params:
                if not self.state[p]:
                    self.state[p] = {
                        "step": torch.zeros((), dtype=torch.float32, device=p.device),
                        "exp_avg": torch.zeros_like(p, memory_format=torch.preserve_format),
                        "exp_avg_sq": torch.zeros_like(p, memory_format=torch.preserve_format),
                    }
            st = [self.state[p] for p in params]
            self._step = max((s["step"] for s in st), key=float)
            for s in st:
                s["step"] = self._step
            self._lists = (params, [s["exp_avg"] for s in st], [s["exp_avg_sq"] for s in st],
                           [self._step] * len(st))
        return self._lists

    @torch.no_grad()
    def apply(self, grads: list[torch.Tensor] | tuple[torch.Tensor, ...]) -> None:
        """One Adam step with these gradients."""
        group = self.param_groups[0]
        if not group["fused"]:
            for p, g in zip(group["params"], grads, strict=True):
                p.grad = g
            self.step()
            self.zero_grad(set_to_none=True)
            return
        params, exp_avg, exp_avg_sq, steps = self._state_lists()
        self._step.add_(1)
        beta1, beta2 = group["betas"]
        torch._fused_adam_(
            params, list(grads), exp_avg, exp_avg_sq, [], steps, amsgrad=False, lr=group["lr"],
            beta1=beta1, beta2=beta2, weight_decay=group["weight_decay"], eps=group["eps"],
            maximize=False,
        )


def clip_grad_norm_(grads: list[torch.Tensor] | tuple[torch.Tensor, ...], max_norm: float) -> torch.Tensor:
    """Scale ``grads`` in place so their global L2 norm is at most ``max_norm`` (as
    ``torch.nn.utils.clip_grad_norm_`` does to ``.grad``); returns the norm before clipping."""
    total = torch.linalg.vector_norm(torch.stack(torch._foreach_norm(list(grads), 2.0)), 2.0)
    torch._foreach_mul_(list(grads), torch.clamp(max_norm / (total + 1e-6), max=1.0))
    return total
