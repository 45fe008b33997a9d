"""Camera models for the ground-truth renderers: ERP and pinhole ray generation, supersampling.

A scene is rendered through a *tracer*: ``trace(origin (3,), dirs (N, 3) unit world rays,
pixel_angle (N,) rad, shade: bool) -> (t (N,) ray depth, inf where nothing is hit;
rgb (N, 3) float in [0, 1] or None when ``shade`` is False)``.

Depth is taken from the ray through each pixel centre (never averaged across
edges); colour is the mean of ``s x s`` sub-pixel rays.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from panoimager_ros.core.errors import InputError
from panoimager_ros.geometry.erp import pixel_to_dir
from panoimager_ros.geometry.pinhole import pixel_rays
from panoimager_ros.geometry.se3 import invert_pose

Tracer = Callable[[np.ndarray, np.ndarray, np.ndarray, bool], tuple[np.ndarray, np.ndarray | None]]
DirsFn = Callable[[float, float], np.ndarray]  # sub-pixel offset (du, dv) -> (H, W, 3) world unit dirs


def check_pose(pose: np.ndarray, name: str) -> tuple[np.ndarray, np.ndarray]:
    """(rotation (3, 3), translation (3,)) of a finite rigid (4, 4) pose, else InputError."""
    p = np.asarray(pose, dtype=np.float64)
    if p.shape != (4, 4) or not np.all(np.isfinite(p)):
        raise InputError(name, f"expected a finite (4, 4) pose, got shape {p.shape}")
    rot = p[:3, :3]
    if not np.allclose(rot.T @ rot, np.eye(3), atol=1e-6):
        raise InputError(name, "expected an orthonormal rotation block")
    return rot, p[:3, 3].copy()


def check_size(height: int, width: int) -> None:
    """Raise InputError unless ``height`` and ``width`` are positive."""
    if height < 1 or width < 1:
        raise InputError("image size", f"expected positive height and width, got {height}x{width}")


def render_rays(trace: Tracer, origin: np.ndarray, dirs_fn: DirsFn, pixel_angle: np.ndarray,
                supersample: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """RGB (H, W, 3) uint8 from s x s sub-rays and ray depth (H, W) float32 at the pixel centres (0 = miss)."""
    centre = dirs_fn(0.0, 0.0)
    h, w = centre.shape[:2]
    flat = centre.reshape(-1, 3)
    ang = pixel_angle.reshape(-1)
    t, rgb = trace(origin, flat, ang, supersample <= 1)
    if supersample > 1:
        offs = (np.arange(supersample) + 0.5) / supersample - 0.5
        acc = np.zeros((h * w, 3), dtype=np.float32)
        for dv in offs:
            for du in offs:
                _, sub_rgb = trace(origin, dirs_fn(float(du), float(dv)).reshape(-1, 3), ang / supersample, True)
                acc += sub_rgb
        rgb = acc / (supersample * supersample)
    img = (np.clip(rgb, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8).reshape(h, w, 3)  # type: ignore[arg-type]
    depth = np.where(np.isfinite(t), t, 0.0).reshape(h, w).astype(np.float32)
    return img, depth


def erp_render(trace: Tracer, world_from_cam: np.ndarray, height: int, width: int,
               supersample: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """ERP render (geometry/erp.py convention): (rgb (H, W, 3) uint8, ray depth (H, W) float32)."""
    check_size(height, width)
    rot, origin = check_pose(world_from_cam, "world_from_cam")
    v, u = np.meshgrid(np.arange(height, dtype=np.float64), np.arange(width, dtype=np.float64), indexing="ij")

    def dirs_fn(du: float, dv: float) -> np.ndarray:
        return pixel_to_dir(u + du, v + dv, width, height) @ rot.T

    pixel_angle = np.full((height, width), np.pi / height)  # the row spacing; columns are never coarser
    return render_rays(trace, origin, dirs_fn, pixel_angle, supersample)


def pinhole_render(trace: Tracer, cam_from_world: np.ndarray, K: np.ndarray, height: int, width: int,
                   supersample: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """Pinhole render with K (3, 3): (rgb (H, W, 3) uint8, z-depth (H, W) float32, 0 = miss)."""
    check_size(height, width)
    check_pose(cam_from_world, "cam_from_world")
    rot, origin = check_pose(invert_pose(np.asarray(cam_from_world, dtype=np.float64)), "cam_from_world")
    k = np.asarray(K, dtype=np.float64)
    kinv = np.linalg.inv(k)
    rays = pixel_rays(k, height, width)  # (H, W, 3), z = 1
    norm = np.linalg.norm(rays, axis=-1)

    def dirs_fn(du: float, dv: float) -> np.ndarray:
        r = rays + np.array([du, dv, 0.0]) @ kinv.T
        return (r / np.linalg.norm(r, axis=-1, keepdims=True)) @ rot.T

    pixel_angle = 1.0 / (float(k[0, 0]) * norm)  # tangential pixel size, the larger one
    rgb, ray_depth = render_rays(trace, origin, dirs_fn, pixel_angle, supersample)
    return rgb, (ray_depth / norm).astype(np.float32)
