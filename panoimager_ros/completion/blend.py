"""Spherical blending of completed targets into panoramas at the spline positions.

For spline position ``k`` the targets with ``spline_index == k`` are fused onto an
ERP sphere centred there, in the upright path frame ``world_from_position`` (the
same axes as the input panoramas), with
:func:`panoimager_ros.geometry.charts.blend_to_erp`:
``L = sum_i M_i W_i T^-1(x_i) / (sum_i M_i W_i + eps)``, ``W_i`` the Gaussian of
σ = ``blend_sigma`` in normalised chart coordinates and ``M_i`` the target's
pixel reliability > 0 (or all ones, ``use_reliability=False``). ERP pixels no target
sees stay black. Translation between targets of one position is zero by construction.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from panoimager_ros.core.errors import InputError
from panoimager_ros.core.types import CompletionResult, TargetView
from panoimager_ros.geometry.charts import blend_to_erp
from panoimager_ros.geometry.se3 import invert_pose
from panoimager_ros.io.atomic import atomic_write_png


def blend_position(
    views: list[TargetView], world_from_position: np.ndarray, height: int, sigma: float = 0.25,
    eps: float = 1e-8, use_reliability: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """(ERP (H, 2H, 3) uint8, weight sum (H, 2H)) of the views around one position frame (4, 4)."""
    if not views:
        raise InputError("views", "expected at least one TargetView to blend")
    r_wp = np.asarray(world_from_position, np.float64)[:3, :3]
    rots = [r_wp.T @ invert_pose(v.cam_from_world)[:3, :3] for v in views]  # position_from_cam
    masks = [(v.pixel_reliability > 0).astype(np.float64) if use_reliability else np.ones(v.image.shape[:2])
             for v in views]
    erp, wsum = blend_to_erp([v.image for v in views], [v.K for v in views], rots, height, 2 * height,
                             masks=masks, sigma=sigma, eps=eps)
    return np.clip(np.rint(erp), 0, 255).astype(np.uint8), wsum


def blend_completed_panoramas(
    views: list[TargetView], frames: list[np.ndarray], height: int, sigma: float = 0.25, eps: float = 1e-8
) -> list[np.ndarray]:
    """One completed ERP (H, 2H, 3) uint8 per position frame; ``views[i].spline_index`` picks the frame."""
    out = []
    for k, frame in enumerate(frames):
        group = [v for v in views if v.spline_index == k]
        out.append(blend_position(group, frame, height, sigma, eps)[0] if group
                   else np.zeros((height, 2 * height, 3), np.uint8))
    return out


def write_completed_panoramas(result: CompletionResult, directory: str | Path) -> list[Path]:
    """Write ``completed_pano_{k:03d}.png`` per completed panorama (atomic: temp file + os.replace)."""
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    paths = []
    for k, pano in enumerate(result.completed_panoramas):
        p = np.asarray(pano)
        if p.ndim != 3 or p.shape[2] != 3 or p.dtype != np.uint8:
            raise InputError(f"completed_panoramas[{k}]", f"expected (H, W, 3) uint8, got {p.shape} {p.dtype}")
        path = d / f"completed_pano_{k:03d}.png"
        atomic_write_png(path, p)
        paths.append(path)
    return paths
