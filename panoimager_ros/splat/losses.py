"""Loss terms of the depth-constrained Gaussian optimisation (paper Ω4).

Each function handles ONE view (the trainer draws one view per step, so the paper's
sums over views become expectations over the view order). Images are ``[H, W, 3]``
float in [0, 1]; depth maps are ``[H, W]`` z-depth with 0 = unknown; weights are ``[H, W]``.
Rendered quantities carry gradients; targets are treated as constants.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor

from panoimager_ros.core.errors import InputError

SSIM_C1 = 0.01 ** 2  # SSIM stabilisers for a dynamic range of 1
SSIM_C2 = 0.03 ** 2


def _check_same(a: Tensor, b: Tensor, name_a: str, name_b: str) -> None:
    if a.shape != b.shape:
        raise InputError(name_b, f"the shape of {name_a} {tuple(a.shape)}, got {tuple(b.shape)}")


def _weight(w: Tensor | None, like: Tensor, name: str) -> Tensor:  # -> [H, W]
    if w is None:
        return torch.ones(like.shape[:2], dtype=like.dtype, device=like.device)
    if tuple(w.shape) != tuple(like.shape[:2]):
        raise InputError(name, f"shape {tuple(like.shape[:2])}, got {tuple(w.shape)}")
    return w.to(like)


# ------------------------------------------------------------ photometric
def l1(pred: Tensor, gt: Tensor, weight_map: Tensor | None = None) -> Tensor:
    """Mean of ``w * |pred - gt|`` over pixels and channels (w = 1 by default; not renormalised).

    pred, gt: [H, W, C]; weight_map: [H, W] in [0, 1].
    """
    _check_same(pred, gt, "pred", "gt")
    w = _weight(weight_map, pred, "weight_map")
    return (w[..., None] * (pred - gt).abs()).mean()


def gaussian_taps(size: int = 11, sigma: float = 1.5, dtype: torch.dtype = torch.float32,
                  device: torch.device | str = "cpu") -> Tensor:  # -> [size], sums to 1
    """Normalised 1-D Gaussian window of the SSIM."""
    x = torch.arange(size, dtype=dtype, device=device) - (size - 1) / 2.0
    g = torch.exp(-0.5 * (x / sigma) ** 2)
    return g / g.sum()


def gaussian_window(size: int = 11, sigma: float = 1.5, dtype: torch.dtype = torch.float32,
                    device: torch.device | str = "cpu") -> Tensor:  # -> [size, size], sums to 1
    """The 2-D SSIM window: the outer product of :func:`gaussian_taps`."""
    g = gaussian_taps(size, sigma, dtype, device)
    return g[:, None] * g[None, :]


@dataclass(frozen=True)
class SsimTarget:
    """The SSIM's statistics of a target image alone: constant through a fit, so a view keeps them."""

    y: Tensor  # [1, C, H, W] the target, channels first
    mu_y: Tensor  # [1, C, H, W] its windowed mean
    syy: Tensor  # [1, C, H, W] its windowed variance
    taps: Tensor  # [k] the 1-D Gaussian window


def _blur(t: Tensor, taps: Tensor) -> Tensor:  # [1, C, H, W] -> [1, C, H, W]
    """The separable Gaussian window (zero padding): along the rows, then the columns, per channel."""
    c, k = t.shape[1], taps.shape[0]
    rows = F.conv2d(t, taps.view(1, 1, 1, k).expand(c, 1, 1, k), padding=(0, k // 2), groups=c)
    return F.conv2d(rows, taps.view(1, 1, k, 1).expand(c, 1, k, 1), padding=(k // 2, 0), groups=c)


def ssim_target(gt: Tensor, window: int = 11, sigma: float = 1.5, dtype: torch.dtype | None = None) -> SsimTarget:
    """Precompute the target side of :func:`ssim_map` for gt [H, W, C] (in ``dtype``, default gt's)."""
    if gt.dim() != 3:
        raise InputError("gt", f"an [H, W, C] image, got shape {tuple(gt.shape)}")
    y = gt.to(dtype or gt.dtype).permute(2, 0, 1)[None]
    taps = gaussian_taps(window, sigma, y.dtype, y.device)
    mu_y = _blur(y, taps)
    return SsimTarget(y, mu_y, _blur(y * y, taps) - mu_y ** 2, taps)


def _ssim_from_moments(mu_x: Tensor, mu_y: Tensor, sxx: Tensor, syy: Tensor, sxy: Tensor) -> Tensor:
    num = (2 * mu_x * mu_y + SSIM_C1) * (2 * sxy + SSIM_C2)
    den = (mu_x ** 2 + mu_y ** 2 + SSIM_C1) * (sxx + syy + SSIM_C2)
    return (num / den)[0].mean(0)


def ssim_map(pred: Tensor, gt: Tensor, window: int = 11, sigma: float = 1.5,
             target: SsimTarget | None = None) -> Tensor:  # -> [H, W]
    """Per-pixel SSIM (mean over channels) with a Gaussian window, zero padding at the border.

    The window is applied separably, to x, x^2 and x y in one call; ``target``: :func:`ssim_target`
    of gt (with this window), to skip its share. :func:`ssim_map_reference` is the 2-D oracle.
    """
    _check_same(pred, gt, "pred", "gt")
    if pred.dim() != 3:
        raise InputError("pred", f"an [H, W, C] image, got shape {tuple(pred.shape)}")
    tg = ssim_target(gt, window, sigma, pred.dtype) if target is None else target
    c = pred.shape[2]
    x = pred.permute(2, 0, 1)[None]
    moments = _blur(torch.cat([x, x * x, x * tg.y], dim=1), tg.taps)  # [1, 3C, H, W]
    mu_x = moments[:, :c]
    return _ssim_from_moments(mu_x, tg.mu_y, moments[:, c:2 * c] - mu_x ** 2, tg.syy,
                              moments[:, 2 * c:] - mu_x * tg.mu_y)


def ssim_map_reference(pred: Tensor, gt: Tensor, window: int = 11, sigma: float = 1.5) -> Tensor:  # -> [H, W]
    """:func:`ssim_map` with the 2-D window, one convolution per moment: the test oracle."""
    c = pred.shape[2]
    x, y = pred.permute(2, 0, 1)[None], gt.to(pred).permute(2, 0, 1)[None]
    k = gaussian_window(window, sigma, pred.dtype, pred.device).expand(c, 1, window, window)

    def filt(t: Tensor) -> Tensor:
        return F.conv2d(t, k, padding=window // 2, groups=c)

    mu_x, mu_y = filt(x), filt(y)
    return _ssim_from_moments(mu_x, mu_y, filt(x * x) - mu_x ** 2, filt(y * y) - mu_y ** 2, filt(x * y) - mu_x * mu_y)


def dssim(pred: Tensor, gt: Tensor, weight_map: Tensor | None = None, target: SsimTarget | None = None) -> Tensor:
    """Structural dissimilarity ``mean(w * (1 - SSIM))`` (= 1 - mean SSIM when w = 1). pred, gt: [H, W, C]."""
    s = ssim_map(pred, gt, target=target)
    return (_weight(weight_map, pred, "weight_map") * (1.0 - s)).mean()


def photometric_loss(pred: Tensor, gt: Tensor, lambda_dssim: float = 0.2,
                     weight_map: Tensor | None = None, target: SsimTarget | None = None) -> Tensor:
    """``l_pho = (1 - lambda_dssim) L1 + lambda_dssim (1 - SSIM)``. pred, gt: [H, W, 3]."""
    out = (1.0 - lambda_dssim) * l1(pred, gt, weight_map)
    if lambda_dssim > 0:
        out = out + lambda_dssim * dssim(pred, gt, weight_map, target)
    return out


def color_term(pred: Tensor, gt: Tensor, synthetic: bool, omega: float, lambda_syn: float,
               lambda_dssim: float = 0.2, pixel_weight: Tensor | None = None,
               target: SsimTarget | None = None) -> Tensor:
    """One view's share of L_c: l_pho for a captured view, ``lambda_syn * omega_t * l_pho`` for a synthesized one.

    pred, gt: [H, W, 3]; pixel_weight: [H, W] (e.g. the completion's pixel reliability); target:
    gt's :func:`ssim_target`, when kept.
    """
    pho = photometric_loss(pred, gt, lambda_dssim, pixel_weight, target)
    return lambda_syn * omega * pho if synthetic else pho


# ------------------------------------------------------------ depth anchoring
def depth_l1(pred_depth: Tensor, target_depth: Tensor, conf: Tensor | None = None) -> Tensor:
    """Confidence-weighted mean ``sum c |D_hat - D| / sum c`` over pixels with D > 0 (0 if none).

    pred_depth, target_depth, conf: [H, W].
    """
    _check_same(pred_depth, target_depth, "pred_depth", "target_depth")
    tgt = target_depth.to(pred_depth)
    valid = torch.isfinite(tgt) & (tgt > 0)
    c = _weight(conf, pred_depth[..., None], "conf") * valid
    diff = torch.where(valid, (pred_depth - torch.where(valid, tgt, 0.0)).abs(), torch.zeros_like(pred_depth))
    return (c * diff).sum() / c.sum().clamp(min=1e-8)


def depth_term(pred_depth: Tensor, target_depth: Tensor | None, synthetic: bool, omega: float,
               lambda_d_syn: float, conf: Tensor | None = None) -> Tensor:
    """One view's share of L_d: depth_l1 on a captured view; ``lambda_d_syn * omega_t * depth_l1``
    against the proxy depth D~_t on a synthesized one. No depth -> 0 (still connected to the graph).
    """
    if target_depth is None:
        return pred_depth.sum() * 0.0
    d = depth_l1(pred_depth, target_depth, conf)
    return lambda_d_syn * omega * d if synthetic else d


# ------------------------------------------------------------ geometric consistency
@dataclass
class Reprojection:
    """Source depth reprojected into a destination view."""

    depth: Tensor  # [h, w] z-buffered reprojected z-depth D_proj in the destination, 0 where nothing landed
    phi: Tensor  # [h, w] forward-backward residual (source pixels), inf where nothing landed / no back depth
    landed: Tensor  # [h, w] bool, a source point landed here


def _as64(x: Any, device: torch.device) -> Tensor:
    return torch.as_tensor(x, dtype=torch.float64, device=device)


def _lift(depth: Tensor, uv: Tensor, k: Tensor, world_from_cam: Tensor) -> Tensor:
    """Pixels uv [M, 2] with z-depth [M] -> world points [M, 3]."""
    x = (uv[:, 0] - k[0, 2]) / k[0, 0] * depth
    y = (uv[:, 1] - k[1, 2]) / k[1, 1] * depth
    cam = torch.stack([x, y, depth], dim=1)
    return cam @ world_from_cam[:3, :3].T + world_from_cam[:3, 3]


def _project(pts: Tensor, k: Tensor, cam_from_world: Tensor) -> tuple[Tensor, Tensor]:
    """World points [M, 3] -> pixel coords [M, 2], z [M]."""
    cam = pts @ cam_from_world[:3, :3].T + cam_from_world[:3, 3]
    z = cam[:, 2]
    safe = torch.where(z > 1e-9, z, torch.ones_like(z))
    uv = torch.stack([k[0, 0] * cam[:, 0] / safe + k[0, 2], k[1, 1] * cam[:, 1] / safe + k[1, 2]], dim=1)
    return uv, z


@dataclass
class ForwardSplat:
    """The z-buffered forward warp of a source depth into a destination view.

    It depends on the two views only (not on the rendered depth), so a fit can keep it while
    neither pose moves; :func:`check_backward` then adds the forward-backward residual.
    """

    pix: Tensor  # [P] int64 the destination pixels (flat index) where a source point landed, ascending
    d_at: Tensor  # [P] float64 the z-buffered z-depth D_proj there (the nearest point's)
    ray_src: Tensor  # [P, 3] float64 the destination ray through the winner's exact landing position, per unit
    #   of destination z-depth, in the source camera frame: a depth d there lands at origin_src + d ray_src
    origin_src: Tensor  # [3] float64 the destination camera centre in the source camera frame
    uv_src: Tensor  # [P, 2] float32 the winning point's source pixel (u, v): integers, exact in float32
    hw: tuple[int, int]  # destination (h, w)

    def d_proj(self) -> Tensor:  # -> [h * w] float64, 0 where nothing landed
        """D_proj as a flat map."""
        h, w = self.hw
        return torch.zeros(h * w, dtype=torch.float64, device=self.d_at.device).index_put_((self.pix,), self.d_at)

    def landed(self) -> Tensor:  # -> [h * w] bool
        """Where a source point landed, as a flat mask."""
        h, w = self.hw
        return torch.zeros(h * w, dtype=torch.bool, device=self.pix.device).index_fill_(0, self.pix, True)

    def nbytes(self) -> int:
        """Memory held by the tensors (bytes)."""
        return sum(t.element_size() * t.numel() for t in (self.pix, self.d_at, self.ray_src, self.uv_src))


@torch.no_grad()
def forward_splat(src_depth: Tensor, K_src: Tensor, cam_from_world_src: Tensor, K_dst: Tensor,
                  cam_from_world_dst: Tensor, dst_hw: tuple[int, int], near: float = 1e-3) -> ForwardSplat:
    """Forward-warp a source z-depth [H, W] into a destination view with a z-buffer.

    Valid source pixels p (depth > 0) are lifted, moved into the destination and splatted to the
    nearest pixel; the nearest surface wins (``scatter_reduce('amin')``, ties: the first point).
    Poses are OpenCV cam_from_world (4, 4).
    """
    h, w = dst_hw
    src = _as64(src_depth, src_depth.device if isinstance(src_depth, Tensor) else "cpu")
    dev = src.device
    ks, kd, ts, td = (_as64(m, dev) for m in (K_src, K_dst, cam_from_world_src, cam_from_world_dst))
    vs, us = torch.nonzero(torch.isfinite(src) & (src > 0), as_tuple=True)
    uv_src = torch.stack([us, vs], dim=1).to(torch.float64)
    pts = _lift(src[vs, us], uv_src, ks, torch.linalg.inv(ts))
    q, z = _project(pts, kd, td)
    qi = torch.round(q).long()
    inb = (z > near) & (qi[:, 0] >= 0) & (qi[:, 0] < w) & (qi[:, 1] >= 0) & (qi[:, 1] < h)
    q, z, qi, uv_src = q[inb], z[inb], qi[inb], uv_src[inb]
    lin = qi[:, 1] * w + qi[:, 0]
    zbuf = torch.full((h * w,), math.inf, dtype=torch.float64, device=dev).scatter_reduce(0, lin, z, "amin")
    idx = torch.arange(len(z), device=dev)
    cand = torch.where(z <= zbuf[lin], idx, torch.full_like(idx, len(z)))
    win = torch.full((h * w,), len(z), dtype=torch.long, device=dev).scatter_reduce(0, lin, cand, "amin")
    landed = win < len(z)
    pix = torch.nonzero(landed, as_tuple=True)[0]
    return splat_from_winners(pix, zbuf[pix], q[win[pix]], uv_src[win[pix]].to(torch.float32), kd, ts, td, (h, w))


def splat_from_winners(pix: Tensor, d_at: Tensor, q: Tensor, uv_src: Tensor, kd: Tensor, ts: Tensor, td: Tensor,
                       hw: tuple[int, int]) -> ForwardSplat:
    """The ForwardSplat of the z-buffer's winners: landing pixels pix [P], their z-depth d_at [P], exact
    landing positions q [P, 2] and source pixels uv_src [P, 2]; kd, ts, td: float64 K_dst and the poses.
    """
    rays = torch.stack([(q[:, 0] - kd[0, 2]) / kd[0, 0], (q[:, 1] - kd[1, 2]) / kd[1, 1],
                        torch.ones_like(q[:, 0])], dim=1)  # [P, 3] destination frame, z = 1
    src_from_dst = ts @ torch.linalg.inv(td)
    return ForwardSplat(pix, d_at, rays @ src_from_dst[:3, :3].T, src_from_dst[:3, 3].clone(), uv_src, hw)


def _back_residual(origin_src: Tensor, ray_src: Tensor, uv_src: Tensor, depth: Tensor,
                   ks: Tensor) -> tuple[Tensor, Tensor]:  # -> dist [P], z [P]
    """Lift landing points at destination z-depth ``depth`` [P] (float64) along ``ray_src`` [P, 3] from
    ``origin_src`` [3], project them into the source (K ``ks``), and return their pixel distance to
    ``uv_src`` [P, 2] and their source z. Shared by :func:`check_backward` and :func:`warp_consistency_loss`.
    """
    cam = origin_src + depth[:, None] * ray_src  # [P, 3] the lifted points in the source frame
    z = cam[:, 2]
    safe = torch.where(z > 1e-9, z, torch.ones_like(z))
    p_back = cam[:, :2] / safe[:, None] * torch.stack([ks[0, 0], ks[1, 1]]) + torch.stack([ks[0, 2], ks[1, 2]])
    return (p_back - uv_src.to(torch.float64)).norm(dim=1), z


@torch.no_grad()
def check_backward(fs: ForwardSplat, K_src: Tensor, dst_depth: Tensor | None = None, near: float = 1e-3,
                   dtype: torch.dtype = torch.float32) -> Reprojection:
    """Add the backward check to a forward warp: the destination depth at the landing pixel
    (``dst_depth`` [h, w], e.g. the current rendered depth; D_proj itself when None) lifts the
    landing point back, it is projected into the source, and ``phi`` is its pixel distance to p.
    """
    h, w = fs.hw
    dev = fs.d_at.device
    ks = _as64(K_src, dev)
    d_proj = fs.d_proj()
    back = d_proj if dst_depth is None else _as64(dst_depth, dev).reshape(-1)
    phi = torch.full((h * w,), math.inf, dtype=torch.float64, device=dev)
    d = back[fs.pix]
    sel = d > 0
    dist, z_back = _back_residual(fs.origin_src, fs.ray_src[sel], fs.uv_src[sel], d[sel], ks)
    phi[fs.pix[sel]] = torch.where(z_back > near, dist, torch.full_like(dist, math.inf))
    return Reprojection(d_proj.reshape(h, w).to(dtype), phi.reshape(h, w).to(dtype), fs.landed().reshape(h, w))


def reprojected_depth(src_depth: Tensor, K_src: Tensor, cam_from_world_src: Tensor, K_dst: Tensor,
                      cam_from_world_dst: Tensor, dst_hw: tuple[int, int], dst_depth: Tensor | None = None,
                      near: float = 1e-3) -> Reprojection:
    """Forward-warp a source z-depth [H, W] into a destination view with a z-buffer, and check it
    backward: :func:`forward_splat` then :func:`check_backward` (see both).
    """
    fs = forward_splat(src_depth, K_src, cam_from_world_src, K_dst, cam_from_world_dst, dst_hw, near)
    dtype = src_depth.dtype if isinstance(src_depth, Tensor) and src_depth.is_floating_point() else torch.float32
    return check_backward(fs, K_src, dst_depth, near, dtype)


def fb_weight(phi: Tensor, tau: float) -> Tensor:  # [h, w] -> [h, w]
    """``w = exp(-phi)`` where phi < tau, else 0."""
    return torch.where(phi < tau, torch.exp(-phi.clamp(min=0.0)), torch.zeros_like(phi))


def huber(x: Tensor, delta: float) -> Tensor:
    """Elementwise Huber: 0.5 x^2 for |x| <= delta, delta (|x| - delta / 2) beyond."""
    a = x.abs()
    return torch.where(a <= delta, 0.5 * x * x, delta * (a - 0.5 * delta))


def geometric_consistency_loss(rendered_depth: Tensor, d_proj: Tensor, phi: Tensor, tau: float,
                               delta: float, eps: float = 1e-6) -> Tensor:
    """One view's L_g: ``sum w rho(D_hat - D_proj) / (sum w + eps)`` over verified pixels.

    rendered_depth (with grad), d_proj, phi: [h, w]; only pixels with d_proj > 0 and phi < tau count.
    """
    _check_same(rendered_depth, d_proj, "rendered_depth", "d_proj")
    _check_same(rendered_depth, phi, "rendered_depth", "phi")
    dp = d_proj.to(rendered_depth)
    wgt = fb_weight(phi.to(rendered_depth), tau) * (dp > 0)
    rho = huber(rendered_depth - dp, delta)
    return (wgt * rho).sum() / (wgt.sum() + eps)


def warp_consistency_loss(fs: ForwardSplat, K_src: Tensor, rendered_depth: Tensor, tau: float, delta: float,
                          near: float = 1e-3, eps: float = 1e-6) -> Tensor:
    """One source's L_g from its kept forward warp, on the landed pixels alone (the fit's fast path).

    The value of ``geometric_consistency_loss(rendered_depth, rep.depth, rep.phi, ...)`` with
    ``rep = check_backward(fs, K_src, rendered_depth.detach())`` (the dense oracle), up to the
    order of the sum: the pixels where nothing landed have weight 0 there.
    rendered_depth: [h, w] with grad.
    """
    d_hat = rendered_depth.reshape(-1)[fs.pix]  # [P] with grad
    back = d_hat.detach().to(torch.float64)
    dist, z = _back_residual(fs.origin_src, fs.ray_src, fs.uv_src, back, _as64(K_src, back.device))
    phi = torch.where((back > 0) & (z > near), dist, torch.full_like(dist, math.inf)).to(rendered_depth.dtype)
    dp = fs.d_at.to(rendered_depth.dtype)
    wgt = fb_weight(phi, tau) * (dp > 0)
    return (wgt * huber(d_hat - dp, delta)).sum() / (wgt.sum() + eps)


# ------------------------------------------------------------ anti-floater
def suspicious_mask(rendered_depth: Tensor, rendered_alpha: Tensor, prior_depth: Tensor, tau_d: float,
                    a0: float, valid: Tensor | None = None) -> Tensor:  # -> [H, W] bool
    """``m = [D > 0] [|D_hat - D| > tau_d] [alpha_hat > a0]`` (and `valid`, e.g. confident prior)."""
    d = prior_depth.to(rendered_depth)
    m = (d > 0) & ((rendered_depth - d).abs() > tau_d) & (rendered_alpha > a0)
    return m if valid is None else m & valid.to(torch.bool)


def anti_floater_loss(rendered_depth: Tensor, rendered_alpha: Tensor, prior_depth: Tensor, tau_d: float,
                      a0: float, lambda_alpha: float, lambda_D: float, valid: Tensor | None = None) -> Tensor:
    """One view's L_a: mean over ALL pixels of ``m (lambda_alpha alpha_hat + lambda_D |D_hat - D|)``.

    rendered_depth, rendered_alpha (with grad), prior_depth, valid: [H, W].
    """
    _check_same(rendered_depth, prior_depth, "rendered_depth", "prior_depth")
    _check_same(rendered_depth, rendered_alpha, "rendered_depth", "rendered_alpha")
    m = suspicious_mask(rendered_depth.detach(), rendered_alpha.detach(), prior_depth, tau_d, a0, valid)
    d = prior_depth.to(rendered_depth)
    per_px = lambda_alpha * rendered_alpha + lambda_D * (rendered_depth - torch.where(m, d, 0.0)).abs()
    return torch.where(m, per_px, torch.zeros_like(per_px)).mean()
