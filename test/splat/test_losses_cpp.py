"""The C++ loss terms (losses_cpp) against their PyTorch oracles in losses.py."""

from __future__ import annotations

import math

import numpy as np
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


def _assert_same_warp(a, b) -> None:
    assert a.hw == b.hw and torch.equal(a.pix, b.pix) and torch.equal(a.uv_src, b.uv_src)
    torch.testing.assert_close(a.d_at, b.d_at, rtol=1e-12, atol=0.0)
    torch.testing.assert_close(a.ray_src, b.ray_src, rtol=1e-12, atol=1e-15)
    torch.testing.assert_close(a.origin_src, b.origin_src, rtol=0.0, atol=0.0)


@needs_kernel
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_forward_warp_matches_the_oracle(seed):
    """Rotated and translated views, occlusions (a near patch), depth holes, points leaving the image."""
    g = torch.Generator().manual_seed(seed)
    h, w = 36, 44
    K_src = torch.tensor([[34.0, 0, 21.5], [0, 33.0, 17.5], [0, 0, 1]])
    K_dst = torch.tensor([[28.0, 0, 20.0], [0, 29.0, 16.0], [0, 0, 1]])
    depth = 2 + 2 * torch.rand(h, w, generator=g)
    depth[10:18, 12:22] = 0.8  # a near patch: it hides the wall behind it in the destination
    depth[rand_mask(h, w, g)] = 0.0
    depth[0, :3] = float("nan")
    cam_src = torch.eye(4)
    cam_src[:3, 3] = torch.randn(3, generator=g) * 0.1
    angle = 0.2 * float(torch.randn(1, generator=g))
    cam_dst = torch.eye(4)
    cam_dst[:2, :2] = torch.tensor([[math.cos(angle), -math.sin(angle)], [math.sin(angle), math.cos(angle)]])
    cam_dst[:3, 3] = torch.tensor([0.4, -0.2, 0.1])
    ref = L.forward_splat(depth, K_src, cam_src, K_dst, cam_dst, (30, 40))
    got = P.forward_splat(depth, K_src, cam_src, K_dst, cam_dst, (30, 40))
    assert 300 < ref.pix.numel() < 30 * 40  # many landed, not everywhere (holes, occlusion, the border)
    _assert_same_warp(got, ref)


def rand_mask(h: int, w: int, g: torch.Generator) -> torch.Tensor:
    return torch.rand(h, w, generator=g) < 0.1


@needs_kernel
def test_forward_warp_keeps_the_first_of_equal_depths():
    """A fronto-parallel wall seen by a destination twice as coarse: 4 source points per pixel, equal z."""
    K = torch.tensor([[20.0, 0, 15.5], [0, 20.0, 11.5], [0, 0, 1]])
    Kd = torch.tensor([[10.0, 0, 7.5], [0, 10.0, 5.5], [0, 0, 1]])
    depth = torch.full((24, 32), 3.0, dtype=torch.float64)
    ref = L.forward_splat(depth, K, torch.eye(4), Kd, torch.eye(4), (12, 16))
    got = P.forward_splat(depth, K, torch.eye(4), Kd, torch.eye(4), (12, 16))
    assert ref.pix.numel() == 12 * 16
    _assert_same_warp(got, ref)


@needs_kernel
def test_forward_warp_of_no_depth_is_empty():
    K = torch.tensor([[20.0, 0, 15.5], [0, 20.0, 11.5], [0, 0, 1]])
    fs = P.forward_splat(torch.zeros(24, 32), K, torch.eye(4), K, torch.eye(4), (24, 32))
    assert fs.pix.numel() == 0 and fs.ray_src.shape == (0, 3) and fs.uv_src.shape == (0, 2)


# ------------------------------------------------------------ L_d and L_a
def _depth_maps(dtype, seed: int = 0, h: int = 23, w: int = 31):
    g = torch.Generator().manual_seed(seed)
    pred = (1 + 3 * torch.rand(h, w, generator=g)).to(dtype)
    target = pred + (torch.rand(h, w, generator=g).to(dtype) - 0.5) * 0.8  # residuals on both sides of tau_d
    target[:3] = 0.0  # no depth there
    target[3, :5] = float("nan")
    target[4, :4] = pred[4, :4]  # zero residual: no gradient (abs at 0)
    conf = torch.rand(h, w, generator=g).to(dtype)
    alpha = torch.rand(h, w, generator=g).to(dtype)
    valid = torch.rand(h, w, generator=g) > 0.2
    return pred, target, conf, alpha, valid


def _grads(fn, *maps):
    leaves = [m.clone().requires_grad_(True) for m in maps]
    out = fn(*leaves)
    return out.detach(), torch.autograd.grad(out, leaves)


@needs_kernel
@pytest.mark.parametrize("dtype,tol", [(torch.float64, 1e-12), (torch.float32, 1e-5)])
@pytest.mark.parametrize("with_conf", [False, True])
@pytest.mark.parametrize("synthetic", [False, True])
def test_depth_term_matches_the_oracle(dtype, tol, with_conf, synthetic):
    pred, target, conf, _, _ = _depth_maps(dtype)
    c = conf if with_conf else None
    ref, (g_ref,) = _grads(lambda p: L.depth_term(p, target, synthetic, 0.7, 0.5, c), pred)
    out, (g,) = _grads(lambda p: P.depth_term(p, target, synthetic, 0.7, 0.5, c), pred)
    assert float(ref) > 0 and float(g_ref.abs().max()) > 0
    torch.testing.assert_close(out, ref, rtol=tol, atol=tol)
    torch.testing.assert_close(g, g_ref, rtol=tol, atol=tol * float(g_ref.abs().max()))


@needs_kernel
def test_depth_term_without_any_target_depth_is_zero():
    pred, target, conf, _, _ = _depth_maps(torch.float64)
    out, (g,) = _grads(lambda p: P.depth_term(p, torch.zeros_like(target), False, 1.0, 0.5, conf), pred)
    assert float(out) == 0.0 and float(g.abs().max()) == 0.0


@needs_kernel
@pytest.mark.parametrize("dtype,tol", [(torch.float64, 1e-12), (torch.float32, 1e-5)])
@pytest.mark.parametrize("with_valid", [False, True])
def test_anti_floater_matches_the_oracle(dtype, tol, with_valid):
    depth, prior, _, alpha, valid = _depth_maps(dtype, seed=1)
    prior = torch.nan_to_num(prior)
    v = valid if with_valid else None
    args = (0.2, 0.5, 0.2, 1.0, v)
    ref, g_ref = _grads(lambda d, a: L.anti_floater_loss(d, a, prior, *args), depth, alpha)
    out, g = _grads(lambda d, a: P.anti_floater_loss(d, a, prior, *args), depth, alpha)
    mask = L.suspicious_mask(depth, alpha, prior, 0.2, 0.5, v)
    assert 20 < int(mask.sum()) < mask.numel() - 20  # some pixels suspicious, most not
    torch.testing.assert_close(out, ref, rtol=tol, atol=tol)
    for a, b in zip(g, g_ref):
        torch.testing.assert_close(a, b, rtol=tol, atol=tol * float(b.abs().max()))


@needs_kernel
def test_depth_kernels_take_only_cpu_maps_and_fall_back_otherwise():
    pred, target, conf, alpha, _ = _depth_maps(torch.float32)
    batch = pred[None]  # not an [H, W] map: the oracle runs (and names the bad shape)
    with pytest.raises(InputError, match="^prior_depth:"):
        P.anti_floater_loss(batch, alpha, target, 0.2, 0.5, 0.2, 1.0)
    torch.testing.assert_close(P.depth_term(pred, None, False, 1.0, 0.5), pred.sum() * 0.0)


@needs_kernel
def test_dssim_matches_the_textbook_formula(ssim_textbook, ssim_pair):
    # The kernel's 1 - SSIM against SSIM from Wang et al. 2004 with its own constants (the oracle in
    # test/splat/conftest.py), not the constants losses.py hands the kernel: lambda_dssim = 1 and a
    # weight of 1 on the interior only, where the zero padding does not reach.
    pred, gt = ssim_pair(26, 30, 12)
    want = ssim_textbook(pred, gt)
    w = torch.zeros(26, 30, dtype=torch.float64)
    w[5:-5, 5:-5] = 1.0
    out = P.photometric_loss(torch.from_numpy(pred), P.photo_target(torch.from_numpy(gt)), 1.0, w)
    assert float(out) == pytest.approx(float(np.sum(1.0 - want)) / (26 * 30), rel=1e-10)
