"""Render 3D Gaussians into an ERP panorama through the tangent charts.

The panorama camera (``world_from_cam`` (4, 4) of its OpenCV optical frame) is split into
the perspective charts of :mod:`panoimager_ros.geometry.charts`; each chart is rendered with
:func:`panoimager_ros.splat.rasterize.render`, its z-depth turned into RAY depth
(``z * |K^-1 (u, v, 1)|``), and the charts are fused on the sphere with the Gaussian
confidence weights of ``blend_to_erp``. Colour is blended as rendered (background included);
depth is blended alpha-weighted, ``depth = blend(alpha * ray_depth) / blend(alpha)``, so
transparent chart borders do not pull it to 0. Not differentiable (export / preview only).
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from torch import Tensor

from panoimager_ros.core.errors import InputError
from panoimager_ros.geometry.charts import ChartConfig, blend_to_erp, chart_intrinsics, chart_rotations
from panoimager_ros.geometry.pinhole import pixel_rays
from panoimager_ros.splat.rasterize import RasterBackend, render

if TYPE_CHECKING:
    from panoimager_ros.splat.model import GaussianModel


def default_chart_config(height: int) -> ChartConfig:
    """ChartConfig whose chart pixels subtend about the ERP pixel angle (180 deg / height)."""
    base = ChartConfig()
    size = max(16, int(round(height * base.fov_deg / 180.0)))
    return dataclasses.replace(base, size=size)


def chart_cam_from_world(world_from_cam: np.ndarray, pano_from_chart: np.ndarray) -> np.ndarray:
    """(4, 4) cam_from_world of a chart sharing the panorama's optical centre."""
    world_from_chart = np.asarray(world_from_cam, dtype=np.float64).copy()
    world_from_chart[:3, :3] = world_from_chart[:3, :3] @ pano_from_chart
    return np.linalg.inv(world_from_chart)


def render_erp(
    means: Tensor,  # [N, 3] world
    quats_wxyz: Tensor,  # [N, 4]
    scales: Tensor,  # [N, 3] linear
    opacities: Tensor,  # [N] in (0, 1)
    colors: Tensor,  # [N, 3] in [0, 1]
    world_from_cam: np.ndarray,  # (4, 4) world_from_cam of the panorama optical frame
    height: int,
    width: int,
    chart_cfg: ChartConfig | None = None,  # default: default_chart_config(height)
    background: Tensor | None = None,  # [3]
    backend: RasterBackend = RasterBackend.AUTO,
    near: float = 0.01,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(rgb (H, W, 3) float32, ray depth (H, W) float32 (0 = empty), alpha (H, W) float32) of the ERP."""
    pose = np.asarray(world_from_cam, dtype=np.float64)
    if pose.shape != (4, 4):
        raise InputError("world_from_cam", f"expected a (4, 4) pose, got shape {pose.shape}")
    if width != 2 * height or height <= 0:
        raise InputError("height/width", f"expected an ERP size with width == 2 * height, got {width}x{height}")
    cfg = chart_cfg if chart_cfg is not None else default_chart_config(height)
    K = chart_intrinsics(cfg)
    rotations = chart_rotations(cfg)
    ray_scale = np.linalg.norm(pixel_rays(K, cfg.size, cfg.size), axis=-1)  # (s, s) |K^-1 (u, v, 1)|
    k_t = torch.as_tensor(K, dtype=means.dtype, device=means.device)
    images = []
    with torch.no_grad():
        for rot in rotations:
            cam = torch.as_tensor(chart_cam_from_world(pose, rot), dtype=means.dtype, device=means.device)
            out = render(means, quats_wxyz, scales, opacities, colors, cam, k_t, cfg.size, cfg.size,
                         background=background, backend=backend, near=near)
            rgb = out.rgb.detach().cpu().double().numpy()
            alpha = out.alpha.detach().cpu().double().numpy()
            ray_accum = out.depth_accum.detach().cpu().double().numpy() * ray_scale  # alpha * ray depth
            images.append(np.concatenate([rgb, ray_accum[..., None], alpha[..., None]], axis=-1))
    fused, _ = blend_to_erp(images, [K] * len(images), list(rotations), height, width, sigma=cfg.blend_sigma)
    alpha = fused[..., 4]
    depth = np.where(alpha > 1e-6, fused[..., 3] / np.maximum(alpha, 1e-6), 0.0)
    return fused[..., :3].astype(np.float32), depth.astype(np.float32), alpha.astype(np.float32)


def render_panorama(model: GaussianModel, world_from_cam: np.ndarray, height: int) -> tuple[np.ndarray, np.ndarray]:
    """ERP render (rgb (H, 2H, 3) float in [0, 1], ray depth (H, 2H)) of a model at a world_from_cam pose."""
    with torch.no_grad():
        rgb, depth, _alpha = render_erp(
            model.means, model.quats_normalized, model.scales, model.opacities, model.colors,
            np.asarray(world_from_cam, dtype=np.float64), height, 2 * height,
        )
    return _np(rgb), _np(depth)


def _np(x: Any) -> np.ndarray:
    return x.detach().cpu().numpy() if isinstance(x, torch.Tensor) else np.asarray(x)
