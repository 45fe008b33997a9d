"""L_c's photometric term and L_g's per-source term in C++: the fit's fast path on the CPU.

Each term and its gradient come from one kernel call, in place of some forty small PyTorch
operations and their autograd; the PyTorch functions of :mod:`.losses` are the test oracles:

* :func:`color_term` (``csrc/photometric.cpp``) = :func:`.losses.color_term`: ``(1 - lambda_dssim) L1
  + lambda_dssim (1 - SSIM)``, with the target's SSIM statistics kept per view (:class:`PhotoTarget`);
* :func:`warp_consistency_loss` (``csrc/warp_loss.cpp``) = :func:`.losses.warp_consistency_loss`, on
  the landed pixels of a kept forward warp;
* :func:`forward_splat` (``csrc/warp_loss.cpp``) = :func:`.losses.forward_splat`, the z-buffered warp
  itself (for CPU tensors; other devices take the oracle);
* :func:`depth_term` and :func:`anti_floater_loss` (``csrc/depth_terms.cpp``) = :func:`.losses.depth_term`
  and :func:`.losses.anti_floater_loss`, L_d and L_a.

They agree with the oracles to float rounding (sums in another order), not bitwise.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor

from panoimager_ros.core.errors import InputError
from panoimager_ros.splat import losses as L
from panoimager_ros.splat.cpp_ext import load_extension
from panoimager_ros.splat.losses import ForwardSplat

_NOT_BUILT = "the C++ kernel with the loss terms (python -m panoimager_ros.splat.build_ext)"


@dataclass(frozen=True)
class PhotoTarget:
    """A view's image and its SSIM statistics, channels last, as the kernel reads them."""

    y: Tensor  # [H, W, C] the target image
    mu_y: Tensor  # [H, W, C] its windowed mean
    syy: Tensor  # [H, W, C] its windowed variance
    taps: Tensor  # [k] the 1-D Gaussian window


def available() -> bool:
    """True when the built C++ kernel has the loss terms."""
    ext = load_extension()
    return ext is not None and hasattr(ext, "photometric_forward") and hasattr(ext, "warp_loss_forward")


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
        raise InputError("splat backend", _NOT_BUILT)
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


class _WarpLoss(torch.autograd.Function):
    """rendered depth [h, w] -> one source's L_g []; the gradient comes from the forward's kernel call."""

    @staticmethod
    def forward(ctx: Any, depth: Tensor, fs: ForwardSplat, k_src: Tensor, tau: float, delta: float, near: float,
                eps: float) -> Tensor:
        ext = load_extension()
        assert ext is not None  # checked by warp_consistency_loss
        flat = depth.detach().contiguous().reshape(-1)
        loss, grad = ext.warp_loss_forward(flat, fs.pix, fs.d_at, fs.ray_src, fs.origin_src, fs.uv_src, k_src,
                                           float(tau), float(delta), float(near), float(eps),
                                           bool(depth.requires_grad))
        ctx.save_for_backward(grad, fs.pix)
        ctx.shape = depth.shape
        return loss

    @staticmethod
    def backward(ctx: Any, grad_out: Tensor) -> tuple[Tensor | None, ...]:
        grad, pix = ctx.saved_tensors
        h, w = ctx.shape
        full = grad.new_zeros(h * w).index_put_((pix,), grad_out * grad)  # pix: distinct (one winner per pixel)
        return full.reshape(h, w), None, None, None, None, None, None


def warp_consistency_loss(fs: ForwardSplat, K_src: Tensor, rendered_depth: Tensor, tau: float, delta: float,
                          near: float = 1e-3, eps: float = 1e-6) -> Tensor:
    """:func:`.losses.warp_consistency_loss` in one kernel call. rendered_depth: [h, w] (CPU) with grad."""
    if not available():
        raise InputError("splat backend", _NOT_BUILT)
    if tuple(rendered_depth.shape) != tuple(fs.hw) or rendered_depth.device.type != "cpu":
        raise InputError("rendered_depth", f"a CPU depth map of the warp's shape {tuple(fs.hw)}, "
                                           f"got {tuple(rendered_depth.shape)} on {rendered_depth.device}")
    k = torch.as_tensor(K_src, dtype=torch.float64).contiguous()
    out: Tensor = _WarpLoss.apply(rendered_depth, fs, k, tau, delta, near, eps)
    return out


def forward_splat(src_depth: Tensor, K_src: Tensor, cam_from_world_src: Tensor, K_dst: Tensor,
                  cam_from_world_dst: Tensor, dst_hw: tuple[int, int], near: float = 1e-3) -> ForwardSplat:
    """:func:`.losses.forward_splat` with the z-buffer in one kernel pass (CPU; elsewhere the oracle itself)."""
    ext = load_extension()
    if ext is None or src_depth.device.type != "cpu":
        return L.forward_splat(src_depth, K_src, cam_from_world_src, K_dst, cam_from_world_dst, dst_hw, near)
    with torch.no_grad():
        src = torch.as_tensor(src_depth, dtype=torch.float64).contiguous()
        ks, kd, ts, td = (torch.as_tensor(m, dtype=torch.float64).contiguous()
                          for m in (K_src, K_dst, cam_from_world_src, cam_from_world_dst))
        h, w = dst_hw
        pix, d_at, q, uv = ext.forward_warp(src, ks, torch.linalg.inv(ts).contiguous(), kd, td, int(h), int(w),
                                            float(near))
        return L.splat_from_winners(pix, d_at, q, uv, kd, ts, td, (h, w))


class _DepthL1(torch.autograd.Function):
    """pred depth [H, W] -> depth_l1 []; the gradient comes from the forward's kernel call."""

    @staticmethod
    def forward(ctx: Any, pred: Tensor, target: Tensor, conf: Tensor) -> Tensor:
        ext = load_extension()
        assert ext is not None  # checked by depth_term
        loss, grad = ext.depth_l1_forward(pred.detach().contiguous(), target, conf, bool(pred.requires_grad))
        ctx.save_for_backward(grad)
        return loss

    @staticmethod
    def backward(ctx: Any, grad_out: Tensor) -> tuple[Tensor, None, None]:
        (grad,) = ctx.saved_tensors
        return grad_out * grad, None, None


def depth_term(pred_depth: Tensor, target_depth: Tensor | None, synthetic: bool, omega: float,
               lambda_d_syn: float, conf: Tensor | None = None) -> Tensor:
    """:func:`.losses.depth_term` with depth_l1 in one kernel call (CPU; pred_depth [H, W])."""
    if target_depth is None or not _kernel_takes(pred_depth):
        return L.depth_term(pred_depth, target_depth, synthetic, omega, lambda_d_syn, conf)
    L._check_same(pred_depth, target_depth, "pred_depth", "target_depth")
    c = pred_depth.new_zeros(0) if conf is None else L._weight(conf, pred_depth[..., None], "conf").contiguous()
    d: Tensor = _DepthL1.apply(pred_depth, target_depth.to(pred_depth).contiguous(), c)
    return lambda_d_syn * omega * d if synthetic else d


class _AntiFloater(torch.autograd.Function):
    """(rendered depth, alpha) [H, W] -> L_a []; the gradients come from the forward's kernel call."""

    @staticmethod
    def forward(ctx: Any, depth: Tensor, alpha: Tensor, prior: Tensor, valid: Tensor,
                consts: tuple[float, float, float, float]) -> Tensor:
        ext = load_extension()
        assert ext is not None  # checked by anti_floater_loss
        need = bool(depth.requires_grad or alpha.requires_grad)
        loss, g_depth, g_alpha = ext.anti_floater_forward(depth.detach().contiguous(), alpha.detach().contiguous(),
                                                          prior, valid, *consts, need)
        ctx.save_for_backward(g_depth, g_alpha)
        return loss

    @staticmethod
    def backward(ctx: Any, grad_out: Tensor) -> tuple[Tensor | None, ...]:
        g_depth, g_alpha = ctx.saved_tensors
        return grad_out * g_depth, grad_out * g_alpha, None, None, None


def anti_floater_loss(rendered_depth: Tensor, rendered_alpha: Tensor, prior_depth: Tensor, tau_d: float,
                      a0: float, lambda_alpha: float, lambda_D: float, valid: Tensor | None = None) -> Tensor:
    """:func:`.losses.anti_floater_loss` in one kernel call (CPU; [H, W] maps)."""
    if not _kernel_takes(rendered_depth):
        return L.anti_floater_loss(rendered_depth, rendered_alpha, prior_depth, tau_d, a0, lambda_alpha, lambda_D,
                                   valid)
    L._check_same(rendered_depth, prior_depth, "rendered_depth", "prior_depth")
    L._check_same(rendered_depth, rendered_alpha, "rendered_depth", "rendered_alpha")
    v = torch.zeros(0, dtype=torch.bool) if valid is None else valid.to(torch.bool).contiguous()
    out: Tensor = _AntiFloater.apply(rendered_depth, rendered_alpha.to(rendered_depth),
                                     prior_depth.to(rendered_depth).contiguous(), v,
                                     (float(tau_d), float(a0), float(lambda_alpha), float(lambda_D)))
    return out


def _kernel_takes(depth: Tensor) -> bool:
    """Whether the depth-term kernels run on this map: built, CPU, a floating [H, W] map."""
    ext = load_extension()
    return (ext is not None and depth.device.type == "cpu"
            and depth.dim() == 2 and depth.dtype in (torch.float32, torch.float64))
