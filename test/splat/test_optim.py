"""optim.Adam.step_if_finite: the C++ step (csrc/adam.cpp) against Adam.step (its oracle), and bad steps."""

from __future__ import annotations

import pytest
import torch

from panoimager_ros.splat import cpp_ext, rasterize_cpp
from panoimager_ros.splat.optim import Adam

needs_kernel = pytest.mark.skipif(not rasterize_cpp.available(),
                                  reason="C++ kernel not built (python -m panoimager_ros.splat.build_ext)")
SHAPES = ((300, 3), (300, 4), (300,), (7, 3))


def _pair(seed: int = 0, dtype: torch.dtype = torch.float32) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
    g = torch.Generator().manual_seed(seed)
    a = [torch.randn(*s, generator=g, dtype=dtype).requires_grad_(True) for s in SHAPES]
    return a, [t.detach().clone().requires_grad_(True) for t in a]


def _adam(params: list[torch.Tensor]) -> Adam:
    return Adam([{"params": [p], "lr": 0.01 * (i + 1), "name": f"g{i}"} for i, p in enumerate(params)])


def _grads(params: list[torch.Tensor], step: int, skip: int | None = None) -> None:
    g = torch.Generator().manual_seed(100 + step)
    for i, p in enumerate(params):
        p.grad = None if i == skip else torch.randn(p.shape, generator=g, dtype=p.dtype)


@needs_kernel
def test_the_kernel_follows_the_oracle_over_steps():
    fast_p, ref_p = _pair()
    fast, ref = _adam(fast_p), _adam(ref_p)
    for step in range(25):
        for params in (fast_p, ref_p):
            _grads(params, step, skip=2 if step % 5 == 3 else None)  # a group without a gradient is left alone
        assert fast.step_if_finite()
        ref.step()
    for a, b in zip(fast_p, ref_p):
        # float rounding only: torch's vector lanes fuse some multiply-adds, its scalar tail does not
        assert float((a - b).detach().abs().max()) <= 1e-6
        assert float((fast.state[a]["exp_avg"] - ref.state[b]["exp_avg"]).abs().max()) <= 1e-6
        assert torch.allclose(fast.state[a]["exp_avg_sq"], ref.state[b]["exp_avg_sq"], rtol=1e-5, atol=1e-9)
        assert fast.state[a]["step"] == ref.state[b]["step"]
    assert fast.state[fast_p[2]]["step"] == 20  # skipped 5 times
    assert not torch.equal(fast_p[0], _pair()[0][0])


@pytest.mark.parametrize("kernel", [True, False])
def test_a_step_that_would_overflow_changes_nothing(kernel, monkeypatch):
    if kernel and not rasterize_cpp.available():
        pytest.skip("C++ kernel not built")
    if not kernel:
        monkeypatch.setattr(cpp_ext, "load_extension", lambda: None)
    params, _ = _pair(seed=1)
    with torch.no_grad():
        params[3][0, 1] = 3.3e38  # near float32's largest value
    opt = _adam(params)
    _grads(params, 0)
    params[3].grad = -torch.ones_like(params[3])  # pushes it up
    assert opt.step_if_finite()
    before = [p.detach().clone() for p in params]
    _grads(params, 1)
    params[3].grad = -torch.ones_like(params[3])
    opt.param_groups[3]["lr"] = 5e37  # the update takes that element past it: inf
    assert not opt.step_if_finite()
    for p, b in zip(params, before):
        assert torch.equal(p.detach(), b)
    assert all(opt.state[p]["step"] == 2 for p in params)  # the moments may have moved: the fit clears them


def test_float64_parameters_take_the_oracles_path():
    a, b = _pair(seed=2, dtype=torch.float64)
    fast, ref = _adam(a), _adam(b)
    for step in range(3):
        _grads(a, step)
        _grads(b, step)
        assert fast.step_if_finite()
        ref.step()
    for x, y in zip(a, b):
        assert torch.equal(x, y)
