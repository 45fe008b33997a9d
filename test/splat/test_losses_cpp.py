"""The C++ loss terms (losses_cpp) against their PyTorch oracles in losses.py."""

from __future__ import annotations

import pytest
import torch

from panoimager_ros.core.errors import InputError
from panoimager_ros.splat import losses as L
from panoimager_ros.splat import losses_cpp as P

needs_kernel = pytest.mark.skipif(not P.available(),
                                  reason="C++ kernel not built (python -m panoimager_ros.splat.build_ext)")


def _images(h: int, w: int, dtype: torch.dtype, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    gt = torch.rand(h, w, 3, generator=g, dtype=dtype)
    pred = (gt + 0.2 * torch.randn(h, w, 3, generator=g, dtype=dtype)).clamp(0, 1)
    return pred, gt, torch.rand(h, w, generator=g, dtype=dtype)


def _both(pred: torch.Tensor, gt: torch.Tensor, lam: float, weight: torch.Tensor | None):
    x_ref = pred.clone().requires_grad_(True)
    ref = L.photometric_loss(x_ref, gt, lam, weight)
    (g_ref,) = torch.autograd.grad(ref, x_ref)
    x = pred.clone().requires_grad_(True)
    out = P.photometric_loss(x, P.photo_target(gt), lam, weight)
    (g,) = torch.autograd.grad(out, x)
    return ref.detach(), g_ref, out.detach(), g


@needs_kernel
@pytest.mark.parametrize("hw", [(13, 29), (5, 7), (40, 33), (1, 12)])  # 5x7 and 1x12: smaller than the 11-tap window
@pytest.mark.parametrize("lam", [0.0, 0.2, 1.0])
@pytest.mark.parametrize("weighted", [False, True])
def test_matches_the_oracle_in_float64(hw, lam, weighted):
    pred, gt, w = _images(*hw, torch.float64)
    ref, g_ref, out, g = _both(pred, gt, lam, w if weighted else None)
    assert abs(float(out - ref)) <= 1e-12 * max(1.0, abs(float(ref)))
    assert float((g - g_ref).abs().max()) <= 1e-12 * float(g_ref.abs().max())


@needs_kernel
@pytest.mark.parametrize("hw", [(96, 96), (160, 120)])
def test_matches_the_oracle_in_float32_at_the_fits_sizes(hw):
    pred, gt, w = _images(*hw, torch.float32, seed=3)
    ref, g_ref, out, g = _both(pred, gt, 0.2, w)
    assert abs(float(out - ref)) <= 1e-5 * abs(float(ref))
    assert float((g - g_ref).abs().max()) <= 1e-5 * float(g_ref.abs().max())


@needs_kernel
def test_gradient_matches_finite_differences():
    pred, gt, w = _images(9, 14, torch.float64, seed=5)
    target = P.photo_target(gt)
    x = pred.clone().requires_grad_(True)
    (g,) = torch.autograd.grad(P.photometric_loss(x, target, 0.6, w), x)
    for (i, j, c) in [(0, 0, 0), (4, 7, 1), (8, 13, 2), (2, 10, 0)]:
        e = torch.zeros_like(pred)
        e[i, j, c] = 1e-6
        num = (P.photometric_loss(pred + e, target, 0.6, w) - P.photometric_loss(pred - e, target, 0.6, w)) / 2e-6
        assert float(num) == pytest.approx(float(g[i, j, c]), rel=1e-5, abs=1e-9)


@needs_kernel
def test_same_result_on_any_thread_count():
    pred, gt, w = _images(96, 96, torch.float32, seed=2)
    target = P.photo_target(gt)
    got = []
    for n in (1, 2, 3):
        torch.set_num_threads(n)
        x = pred.clone().requires_grad_(True)
        out = P.photometric_loss(x, target, 0.2, w)
        (g,) = torch.autograd.grad(out, x)
        got.append((out.detach(), g))
    for out, g in got[1:]:
        assert torch.equal(out, got[0][0]) and torch.equal(g, got[0][1])


@needs_kernel
@pytest.mark.parametrize("synthetic", [False, True])
def test_color_term_scales_like_the_oracle(synthetic):
    pred, gt, w = _images(20, 24, torch.float64, seed=4)
    ref = L.color_term(pred, gt, synthetic, 0.3, 0.5, 0.2, w)
    out = P.color_term(pred, P.photo_target(gt), synthetic, 0.3, 0.5, 0.2, w)
    assert float(out) == pytest.approx(float(ref), rel=1e-12)
    assert (float(out) < float(P.color_term(pred, P.photo_target(gt), False, 0.3, 0.5, 0.2, w))) is synthetic


@needs_kernel
def test_bad_input_is_named():
    pred, gt, _ = _images(8, 8, torch.float32)
    target = P.photo_target(gt)
    with pytest.raises(InputError, match="pred"):
        P.photometric_loss(pred[:4], target)
    with pytest.raises(InputError, match="pred"):
        P.photometric_loss(pred.double(), target)
    with pytest.raises(InputError, match="weight_map"):
        P.photometric_loss(pred, target, 0.2, torch.ones(3, 3))
    with pytest.raises(InputError, match="lambda_dssim"):
        P.photometric_loss(pred, target, 1.5)


# ------------------------------------------------------------ L_g
def _warp(h: int = 30, w: int = 40, shift: float = 0.1, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    K = torch.tensor([[30.0, 0, (w - 1) / 2], [0, 30.0, (h - 1) / 2], [0, 0, 1]])
    src_depth = 2 + torch.rand(h, w, generator=g)
    src_depth[:4] = 0  # no depth: nothing lands from there
    cam_dst = torch.eye(4)
    cam_dst[0, 3], cam_dst[1, 3] = shift, -0.5 * shift
    return L.forward_splat(src_depth, K, torch.eye(4), K, cam_dst, (h, w)), K, g


def _lg_both(fs, K, depth, tau=1.0, delta=0.2):
    d_ref = depth.clone().requires_grad_(True)
    ref = L.warp_consistency_loss(fs, K, d_ref, tau, delta)
    (g_ref,) = torch.autograd.grad(ref, d_ref)
    d = depth.clone().requires_grad_(True)
    out = P.warp_consistency_loss(fs, K, d, tau, delta)
    (g,) = torch.autograd.grad(out, d)
    return ref.detach(), g_ref, out.detach(), g


@needs_kernel
@pytest.mark.parametrize("dtype,tol", [(torch.float64, 1e-12), (torch.float32, 1e-5)])
@pytest.mark.parametrize("spread", [0.05, 1.5])  # residuals inside, and mostly beyond, the Huber delta
def test_warp_loss_matches_the_oracle(dtype, tol, spread):
    fs, K, g = _warp()
    depth = (fs.d_proj().reshape(fs.hw) + spread * torch.randn(*fs.hw, generator=g, dtype=torch.float64)).to(dtype)
    depth[5:8] = -1.0  # no rendered depth there: phi = inf, weight 0
    ref, g_ref, out, grad = _lg_both(fs, K, depth)
    assert float(ref) > 0
    assert abs(float(out - ref)) <= tol * abs(float(ref))
    assert float((grad - g_ref).abs().max()) <= tol * float(g_ref.abs().max())
    moved = torch.zeros(fs.hw, dtype=torch.bool).reshape(-1).index_fill_(0, fs.pix, True).reshape(fs.hw)
    assert bool((grad[~moved] == 0).all()) and bool((grad[moved] != 0).any())  # only where a point landed


@needs_kernel
def test_warp_loss_drops_pixels_beyond_tau():
    fs, K, g = _warp(shift=0.3)
    scale = 1.0 + 0.5 * torch.sign(torch.randn(*fs.hw, generator=g, dtype=torch.float64))  # 0.5 or 1.5:
    depth = fs.d_proj().reshape(fs.hw) * scale  # far off both ways: Huber's linear branch, and at a small tau
    for tau in (0.5, 3.0, 50.0):  # the backward check fails on most pixels
        ref, g_ref, out, grad = _lg_both(fs, K, depth, tau=tau)
        assert float(out) == pytest.approx(float(ref), rel=1e-12)
        assert float((grad - g_ref).abs().max()) <= 1e-12 * max(float(g_ref.abs().max()), 1e-30)


@needs_kernel
def test_warp_loss_ignores_pixels_without_projected_depth():
    fs, K, g = _warp()
    d_at = fs.d_at.clone()
    d_at[::3] = 0.0  # D_proj = 0: weight 0 in the oracle
    holed = L.ForwardSplat(fs.pix, d_at, fs.ray_src, fs.origin_src, fs.uv_src, fs.hw)
    depth = fs.d_proj().reshape(fs.hw) + 0.05 * torch.randn(*fs.hw, generator=g, dtype=torch.float64)
    ref, g_ref, out, grad = _lg_both(holed, K, depth)
    assert float(out) == pytest.approx(float(ref), rel=1e-12)
    assert float((grad - g_ref).abs().max()) <= 1e-12 * float(g_ref.abs().max())
    assert bool((grad.reshape(-1)[fs.pix[::3]] == 0).all())


@needs_kernel
def test_warp_loss_of_an_empty_warp_is_zero():
    fs, K, _ = _warp()
    empty = L.ForwardSplat(fs.pix[:0], fs.d_at[:0], fs.ray_src[:0], fs.origin_src, fs.uv_src[:0], fs.hw)
    d = torch.ones(fs.hw, requires_grad=True)
    out = P.warp_consistency_loss(empty, K, d, 1.0, 0.2)
    (grad,) = torch.autograd.grad(out, d)
    assert float(out.detach()) == 0.0 and bool((grad == 0).all())


@needs_kernel
def test_warp_loss_bad_input_is_named():
    fs, K, _ = _warp()
    with pytest.raises(InputError, match="rendered_depth"):
        P.warp_consistency_loss(fs, K, torch.ones(3, 3), 1.0, 0.2)
