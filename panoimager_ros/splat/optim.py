"""Adam for the fit: named groups of one tensor each, in torch.optim's layout, without torch.optim.

``torch.optim.Optimizer.__init__`` imports ``torch._dynamo`` the first time any optimizer is
built: about 1 s of a `fast` run on 2 cores, for a feature the fit does not use. This is the
same update as torch's per-tensor Adam (``foreach=False``, ``fused=False``: the test oracle),
on the same state layout (``param_groups[k]["params"][0]``, ``state[param]["exp_avg"]`` /
``["exp_avg_sq"]``), so :mod:`.densify`'s surgery on the moments works unchanged.

:meth:`Adam.step_if_finite` is the fit's step: the update is applied only when every new value
is finite. On CPU float32 tensors it is one C++ call over all groups (``csrc/adam.cpp``, no copy
of the parameters; :meth:`Adam.step` is its oracle, equal up to float rounding); elsewhere it keeps
a copy, steps and restores the copy after a bad step.
"""

from __future__ import annotations

import math
from typing import Any, Protocol

import torch
from torch import Tensor

from panoimager_ros.core.errors import InputError
from panoimager_ros.splat import cpp_ext


class OptimizerLike(Protocol):
    """What the fit and the densification use of an optimizer (torch.optim's or :class:`Adam`)."""

    param_groups: list[dict[str, Any]]
    state: Any  # param -> its moments

    def zero_grad(self, set_to_none: bool = True) -> None:
        """Clear the gradients."""

    def step(self) -> Any:
        """One update from the current gradients."""


class Adam:
    """Adam (Kingma & Ba 2015) with bias correction; each group holds one tensor and its own lr."""

    def __init__(self, groups: list[dict[str, Any]], betas: tuple[float, float] = (0.9, 0.999),
                 eps: float = 1e-15) -> None:
        for k, g in enumerate(groups):
            if len(g.get("params", [])) != 1 or not math.isfinite(float(g.get("lr", math.nan))):
                raise InputError(f"optimizer group {k}", "one tensor under 'params' and a finite 'lr'")
        self.param_groups: list[dict[str, Any]] = [dict(g) for g in groups]
        self.state: dict[Tensor, dict[str, Any]] = {}
        self.betas = betas
        self.eps = eps

    def zero_grad(self, set_to_none: bool = True) -> None:
        """Drop (or zero) every gradient."""
        for g in self.param_groups:
            p = g["params"][0]
            if set_to_none:
                p.grad = None
            elif p.grad is not None:
                p.grad.zero_()

    @torch.no_grad()
    def step(self) -> None:
        """One Adam update of every tensor that has a gradient, in torch's per-tensor order of operations."""
        b1, b2 = self.betas
        for g, p in self._stepping():
            st = self.state[p]
            m, v = st["exp_avg"], st["exp_avg_sq"]  # [N, ...] like p
            m.lerp_(p.grad, 1 - b1)
            v.mul_(b2).addcmul_(p.grad, p.grad, value=1 - b2)
            denom = (v.sqrt() / math.sqrt(1 - b2 ** st["step"])).add_(self.eps)
            p.addcdiv_(m, denom, value=-float(g["lr"]) / (1 - b1 ** st["step"]))

    def _stepping(self) -> list[tuple[dict[str, Any], Tensor]]:
        """(group, param) of the tensors with a gradient, their state made (zero moments) and its step counted."""
        out = []
        for g in self.param_groups:
            p = g["params"][0]
            if p.grad is None:
                continue
            st = self.state.get(p)
            if st is None:
                st = self.state[p] = {"step": 0, "exp_avg": torch.zeros_like(p), "exp_avg_sq": torch.zeros_like(p)}
            st["step"] += 1
            out.append((g, p))
        return out

    @torch.no_grad()
    def step_if_finite(self) -> bool:
        """One update, applied only when every new parameter value is finite. False when some would not
        be: the parameters are as they were, the moments may have moved (clear ``state`` then, as the fit does).
        """
        params = [g["params"][0] for g in self.param_groups if g["params"][0].grad is not None]
        ext = cpp_ext.load_extension()  # looked up at call time: tests switch the kernel off
        if ext is None or not all(_kernel_ok(p) for p in params):
            snap = [p.detach().clone() for p in params]
            self.step()
            if all(bool(torch.isfinite(p).all()) for p in params):
                return True
            for p, s in zip(params, snap):
                p.copy_(s)
            return False
        todo = self._stepping()
        st = [self.state[p] for _, p in todo]
        ok: bool = ext.adam_step([p for _, p in todo], [p.grad for _, p in todo], [s["exp_avg"] for s in st],
                                 [s["exp_avg_sq"] for s in st], [float(g["lr"]) for g, _ in todo],
                                 [int(s["step"]) for s in st], float(self.betas[0]), float(self.betas[1]),
                                 float(self.eps))
        return ok


def _kernel_ok(p: Tensor) -> bool:
    """Whether the C++ step takes this parameter (and its gradient): CPU float32, contiguous."""
    g = p.grad
    return (p.device.type == "cpu" and p.dtype == torch.float32 and p.is_contiguous() and g is not None
            and g.dtype == torch.float32 and g.is_contiguous())
