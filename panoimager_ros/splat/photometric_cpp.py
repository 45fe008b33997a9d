"""L_c's photometric term in one C++ pass (``csrc/photometric.cpp``): the fit's fast path on the CPU.

:func:`.losses.color_term` (PyTorch: an L1, the separable SSIM window as convolutions, and
autograd through some forty small operations) is the test oracle; this computes the same
``(1 - lambda_dssim) L1 + lambda_dssim (1 - SSIM)`` and its gradient in one kernel call, with the
target's SSIM statistics kept per view (:class:`PhotoTarget`). The two agree to float rounding
(the window's sums run in another order), not bitwise.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor

from panoimager_ros.core.errors import InputError
from panoimager_ros.splat import losses as L
from panoimager_ros.splat.rasterize_cpp import load_extension


@dataclass(frozen=True)
class PhotoTarget:
    """A view's image and its SSIM statistics, channels last, as the kernel reads them."""

    y: Tensor  # [H, W, C] the target image
    mu_y: Tensor  # [H, W, C] its windowed mean
    syy: Tensor  # [H, W, C] its windowed variance
    taps: Tensor  # [k] the 1-D Gaussian window


def available() -> bool:
    """True when the built C++ kernel has the photometric term."""
    ext = load_extension()
    return ext is not None and hasattr(ext, "photometric_forward")


def photo_target(gt: Tensor, ssim: L.SsimTarget | None = None) -> PhotoTarget:
    """The kernel's target for gt [H, W, C]; ``ssim``: gt's :func:`.losses.ssim_target` when already made."""
    tg = L.ssim_target(gt) if ssim is None else ssim

    def last(t: Tensor) -> Tensor:  # [1, C, H, W] -> [H, W, C]
        return t[0].permute(1, 2, 0).contiguous()

    return PhotoTarget(last(tg.y), last(tg.mu_y), last(tg.syy), tg.taps.contiguous())


class _Photometric(torch.autograd.Function):
    """pred [H, W, C] -> the photometric term []; the gradient comes from the forward's kernel call."""

    @staticmethod
    def forward(ctx: Any, pred: Tensor, target: PhotoTarget, weight: Tensor, lambda_dssim: float) -> Tensor:
        ext = load_extension()
        assert ext is not None  # checked by photometric_loss
        loss, grad = ext.photometric_forward(pred.detach().contiguous(), target.y, target.mu_y, target.syy,
                                             weight, target.taps, float(lambda_dssim), L.SSIM_C1, L.SSIM_C2,
                                             bool(pred.requires_grad))
        ctx.save_for_backward(grad)
        return loss

    @staticmethod
    def backward(ctx: Any, grad_out: Tensor) -> tuple[Tensor, None, None, None]:
        (grad,) = ctx.saved_tensors
        return grad_out * grad, None, None, None


def photometric_loss(pred: Tensor, target: PhotoTarget, lambda_dssim: float = 0.2,
                     weight_map: Tensor | None = None) -> Tensor:
    """:func:`.losses.photometric_loss` of pred [H, W, C] against the kept target (CPU, float32 / float64)."""
    if not available():
        raise InputError("splat backend", "the C++ kernel with the photometric term (python -m "
                                          "panoimager_ros.splat.build_ext)")
    L._check_same(pred, target.y, "target", "pred")
    if pred.device.type != "cpu" or pred.dtype != target.y.dtype:
        raise InputError("pred", f"a CPU tensor of {target.y.dtype}, got {pred.dtype} on {pred.device}")
    if not 0.0 <= lambda_dssim <= 1.0:
        raise InputError("lambda_dssim", f"a value in [0, 1], got {lambda_dssim}")
    w = pred.new_zeros(0) if weight_map is None else L._weight(weight_map, pred, "weight_map").contiguous()
    out: Tensor = _Photometric.apply(pred, target, w, lambda_dssim)
    return out


def color_term(pred: Tensor, target: PhotoTarget, synthetic: bool, omega: float, lambda_syn: float,
               lambda_dssim: float = 0.2, pixel_weight: Tensor | None = None) -> Tensor:
    """:func:`.losses.color_term` with the kernel's photometric term."""
    pho = photometric_loss(pred, target, lambda_dssim, pixel_weight)
    return lambda_syn * omega * pho if synthetic else pho
