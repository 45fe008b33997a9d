"""The self-check after every fit: does the map reproduce its own inputs?

Every input panorama is re-rendered at its estimated pose (``prior.pano_world_from_cam``) and
compared with the input: PSNR, SSIM and coverage (the fraction of directions whose rendered
alpha reaches ``covered_alpha``), at two ERP heights: the fit's own resolution (the ERP height
whose pixel angle matches the training charts, ``charts.size * 180 / charts.fov_deg``) and the
output render size (``output.render_height``). A panorama below ``min_psnr_db`` or
``min_coverage`` at either height gets one warning naming it: a map that cannot re-render its
inputs is not trustworthy anywhere else (a wrong pose, black walls, a fit that diverged).

ROS-free; torch is imported only when rendering.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from functools import lru_cache
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np

from panoimager_ros.core.errors import InputError
from panoimager_ros.core.selfcheck_config import SelfCheckConfig
from panoimager_ros.core.types import CancelToken, Panorama, PriorResult

if TYPE_CHECKING:
    from panoimager_ros.core.config import PipelineConfig
    from panoimager_ros.splat.model import GaussianModel


@dataclass
class ViewCheck:
    """One input panorama re-rendered at one ERP size."""

    pano: int  # panorama index (keyframe order)
    height: int  # ERP height of the comparison (width = 2 x height)
    psnr_db: float  # PSNR of the render against the input (capped at 99 dB)
    ssim: float  # mean SSIM (Gaussian window, sigma 1.5)
    coverage: float  # fraction of (unmasked) directions with rendered alpha >= covered_alpha


@dataclass
class SelfCheckResult:
    """All comparisons, and the warnings they raised."""

    views: list[ViewCheck] = field(default_factory=list)  # per panorama and height
    warnings: list[str] = field(default_factory=list)  # one per failing panorama, naming it
    failing: list[int] = field(default_factory=list)  # indices of the failing panoramas
    time_s: float = 0.0  # wall time of the check

    @property
    def passed(self) -> bool:
        """True when no panorama failed the check."""
        return not self.failing

    def per_panorama(self) -> list[dict[str, Any]]:
        """Per panorama: its worst figures over the heights, and the figures per height."""
        out = []
        for i in sorted({v.pano for v in self.views}):
            mine = [v for v in self.views if v.pano == i]
            out.append({"pano": i, "psnr_db": min(v.psnr_db for v in mine), "ssim": min(v.ssim for v in mine),
                        "coverage": min(v.coverage for v in mine), "ok": i not in self.failing,
                        "by_height": {str(v.height): {"psnr_db": v.psnr_db, "ssim": v.ssim, "coverage": v.coverage}
                                      for v in mine}})
        return out

    def to_dict(self) -> dict[str, Any]:
        """The check as JSON-ready data (report.json ``selfcheck``)."""
        return {"passed": self.passed, "failing": list(self.failing), "time_s": self.time_s,
                "panoramas": self.per_panorama(), "warnings": list(self.warnings),
                "views": [asdict(v) for v in self.views]}

    def summary_line(self) -> str:
        """One line for the CLI summary."""
        cells = ", ".join(f"{p['pano']}: {p['psnr_db']:.1f} dB / SSIM {p['ssim']:.2f} / cov {p['coverage']:.1%}"
                          for p in self.per_panorama())
        verdict = "ok" if self.passed else f"FAILED for panoramas {self.failing}"
        return f"self-check {verdict} ({cells})"


def ssim_map_mean(a: np.ndarray, b: np.ndarray, mask: np.ndarray | None = None) -> float:
    """Mean SSIM of float images (h, w, 3) in [0, 1] (Gaussian window sigma 1.5), over ``mask`` (h, w) bool."""
    c1, c2 = 0.01 ** 2, 0.03 ** 2

    def g(im: np.ndarray) -> np.ndarray:
        return cv2.GaussianBlur(im, (11, 11), 1.5, borderType=cv2.BORDER_REFLECT)

    x, y = a.astype(np.float32), b.astype(np.float32)
    mx, my = g(x), g(y)
    vx, vy, cxy = g(x * x) - mx * mx, g(y * y) - my * my, g(x * y) - mx * my
    smap = (((2 * mx * my + c1) * (2 * cxy + c2)) / ((mx * mx + my * my + c1) * (vx + vy + c2))).mean(axis=-1)
    return float(smap[mask].mean() if mask is not None else smap.mean())


def compare_view(render: np.ndarray, alpha: np.ndarray, target: np.ndarray, covered_alpha: float,
                 mask: np.ndarray | None = None) -> tuple[float, float, float]:
    """(PSNR dB, SSIM, coverage) of a render (h, w, 3) float [0, 1] with alpha (h, w) against target (h, w, 3) float."""
    if render.shape != target.shape or alpha.shape != target.shape[:2]:
        raise InputError("self-check render", f"shape {target.shape} like its input, got {render.shape}")
    m = np.ones(alpha.shape, bool) if mask is None else np.asarray(mask, bool)
    if not m.any():
        return 99.0, 1.0, 1.0
    mse = float(np.mean((np.clip(render, 0, 1)[m] - target[m]) ** 2))
    psnr = 99.0 if mse <= 1e-10 else min(99.0, -10.0 * math.log10(mse))
    return psnr, ssim_map_mean(np.clip(render, 0, 1), target, m), float(np.mean(alpha[m] >= covered_alpha))


def fit_height(chart_size: int, chart_fov_deg: float, cap: int) -> int:
    """ERP height whose pixel angle matches the training charts' (180 deg / H = fov / size), capped."""
    return int(max(8, min(cap, round(chart_size * 180.0 / chart_fov_deg))))


def run_self_check(images: Sequence[np.ndarray], world_from_cams: Sequence[np.ndarray], model: Any,
                   heights: Sequence[int], cfg: SelfCheckConfig, background: Sequence[float] = (0.0, 0.0, 0.0),
                   masks: Sequence[np.ndarray | None] | None = None, cancel: Any = None) -> SelfCheckResult:
    """Re-render every input (uint8 ERP ``images[i]`` at ``world_from_cams[i]`` (4, 4)) and compare at each height.

    The map is rendered once per panorama, at the largest height; the smaller comparisons use
    that render area-averaged (as the input is), which keeps the check to one render per input.

    ``masks[i]``: (H_i, W_i) bool of the input's directions to judge (None = all). ``cancel``: a
    CancelToken checked before each render (CancelledError when it fires).
    """
    t0 = time.perf_counter()
    res = SelfCheckResult()
    if len(images) != len(world_from_cams):
        raise InputError("self-check", f"one pose per panorama, got {len(world_from_cams)} for {len(images)}")
    sizes = sorted(set(int(x) for x in heights), reverse=True)
    for i, (img, pose) in enumerate(zip(images, world_from_cams)):
        if cancel is not None:
            cancel.raise_if_cancelled(f"self-check of panorama {i}")
        big_rgb, big_alpha = _render(model, pose, sizes[0], background)  # one render; smaller sizes are area-averaged
        for h in sizes:
            rgb, alpha = (big_rgb, big_alpha) if h == sizes[0] else (
                cv2.resize(big_rgb, (2 * h, h), interpolation=cv2.INTER_AREA),
                cv2.resize(big_alpha, (2 * h, h), interpolation=cv2.INTER_AREA))
            target = cv2.resize(img, (2 * h, h), interpolation=cv2.INTER_AREA).astype(np.float32) / 255.0
            mask_i = None if masks is None else masks[i]
            m = None if mask_i is None else \
                cv2.resize(mask_i.astype(np.uint8), (2 * h, h), interpolation=cv2.INTER_NEAREST) > 0
            res.views.append(ViewCheck(i, h, *compare_view(rgb, alpha, target, cfg.covered_alpha, m)))
    for p in res.per_panorama():
        if p["psnr_db"] < cfg.min_psnr_db or p["coverage"] < cfg.min_coverage:
            res.failing.append(p["pano"])
            res.warnings.append(
                f"self-check: panorama {p['pano']} re-renders at its pose at {p['psnr_db']:.1f} dB "
                f"(threshold {cfg.min_psnr_db:g}) with {p['coverage']:.1%} of its directions covered "
                f"(threshold {cfg.min_coverage:.0%}): the map does not reproduce this input")
    res.time_s = time.perf_counter() - t0
    return res


@lru_cache(maxsize=4)
def _erp_lookup(height: int) -> tuple[np.ndarray, np.ndarray, list[tuple[np.ndarray, np.ndarray]]]:
    """(K (3, 3), pano_from_chart (18, 3, 3), per chart cv2.remap maps (H, 2H) float32) of an ERP render.

    Each ERP direction is read from the one chart (of default_chart_config(height)) that holds it
    nearest its centre; the other charts' maps point outside (-1), so summing the remapped charts
    assembles the panorama. Cheaper than the Gaussian-weighted blend of splat.erp_render, which
    dominates the cost of an ERP render there; the difference is confined to chart seams.
    """
    from panoimager_ros.geometry.charts import chart_intrinsics, chart_rotations
    from panoimager_ros.geometry.erp import erp_directions
    from panoimager_ros.splat.erp_render import default_chart_config

    cfg = default_chart_config(height)
    k, rots = chart_intrinsics(cfg), chart_rotations(cfg)
    dirs = erp_directions(height, 2 * height).reshape(-1, 3)
    cam = np.einsum("mi,nij->nmj", dirs, rots)  # (N, M, 3): R^T d per chart
    z = np.where(cam[..., 2] > 1e-9, cam[..., 2], 1e-9)
    u, v = k[0, 0] * cam[..., 0] / z + k[0, 2], k[1, 1] * cam[..., 1] / z + k[1, 2]
    lim = cfg.size - 0.5
    inside = (cam[..., 2] > 1e-9) & (u >= -0.5) & (u <= lim) & (v >= -0.5) & (v <= lim)
    best = np.argmax(np.where(inside, cam[..., 2], -2.0), axis=0)  # (M,)
    maps = []
    for i in range(len(rots)):
        own = best == i
        maps.append((np.where(own, u[i], -2.0).reshape(height, 2 * height).astype(np.float32),
                     np.where(own, v[i], -2.0).reshape(height, 2 * height).astype(np.float32)))
    return k, rots, maps


def _render(model: Any, pose: np.ndarray, height: int, background: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
    """ERP (rgb (H, 2H, 3), alpha (H, 2H)) of the model at world_from_cam ``pose`` through nearest charts."""
    import torch

    from panoimager_ros.splat.erp_render import chart_cam_from_world
    from panoimager_ros.splat.model import frustum_candidates
    from panoimager_ros.splat.rasterize import render

    k, rots, maps = _erp_lookup(int(height))
    size = int(round(2 * k[0, 2] + 1))
    dt, dev = model.means.dtype, model.means.device
    k_t = torch.as_tensor(k, dtype=dt, device=dev)
    bg = torch.tensor(list(background), dtype=dt, device=dev)
    params = (model.means, model.quats_normalized, model.scales, model.opacities, model.colors)
    out = np.zeros((height, 2 * height, 4), np.float32)
    with torch.no_grad():
        params = tuple(p.detach() for p in params)
        for rot, (mx, my) in zip(rots, maps):
            cam = torch.as_tensor(chart_cam_from_world(np.asarray(pose, np.float64), rot), dtype=dt, device=dev)
            keep = frustum_candidates(params[0], params[2], cam, k_t, size, size)
            sub = tuple(p[keep] for p in params) if 0 < int(keep.sum()) < keep.numel() else params
            means, quats, scales, opacities, colors = sub
            r = render(means, quats, scales, opacities, colors, cam, k_t, size, size, background=bg)
            chart = torch.cat([r.rgb, r.alpha[..., None]], dim=-1).cpu().numpy().astype(np.float32)
            out += cv2.remap(chart, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    return out[..., :3], out[..., 3]


def pipeline_self_check(panoramas: Sequence[Panorama], prior: PriorResult, model: GaussianModel, cfg: PipelineConfig,
                        cancel: CancelToken | None = None) -> SelfCheckResult | None:
    """The self-check of a pipeline run's fitted ``model`` at the prior's poses, at the fit's resolution and the
    output render size (None when off). The directions ``prior.mask`` keeps out of the fit are not judged.
    """
    from panoimager_ros.prior.mask import kept_masks

    sc: SelfCheckConfig = cfg.selfcheck
    if not sc.enabled:
        return None
    heights = (fit_height(cfg.charts.size, cfg.charts.fov_deg, sc.max_fit_height), cfg.output.render_height)
    images = [p.image for p in panoramas]
    return run_self_check(images, prior.pano_world_from_cam, model, heights, sc, cfg.splat.background,
                          masks=kept_masks(cfg.prior.mask, images), cancel=cancel)
