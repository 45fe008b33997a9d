"""The C++ photometric term against losses.photometric_loss / color_term (the PyTorch oracle)."""

from __future__ import annotations

import pytest
import torch

from panoimager_ros.core.errors import InputError
from panoimager_ros.splat import losses as L
from panoimager_ros.splat import photometric_cpp as P
from panoimager_ros.splat.config import SplatConfig
from panoimager_ros.splat.rasterize import RasterBackend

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


@needs_kernel
def test_the_fit_uses_the_kernel_on_the_cpp_backend_only():
    from panoimager_ros.splat import train

    img = torch.rand(16, 20, 3)
    view = train.TrainView(image=img.numpy(), cam_from_world=torch.eye(4).numpy(),
                           K=torch.tensor([[20.0, 0, 9.5], [0, 20.0, 7.5], [0, 0, 1]]).numpy())
    dev = torch.device("cpu")
    fused = train._prepare(view, SplatConfig(backend=RasterBackend.CPP), dev)
    ref = train._prepare(view, SplatConfig(backend=RasterBackend.REFERENCE), dev)
    assert fused.photo is not None and ref.photo is None
    assert torch.equal(fused.photo.mu_y, fused.ssim.mu_y[0].permute(1, 2, 0))
