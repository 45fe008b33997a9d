"""Pinhole camera helpers (OpenCV convention: x right, y down, z forward).

``K`` is the (3, 3) intrinsic matrix; pixel centres are at integer
coordinates, so pixel (0, 0) covers [-0.5, 0.5]^2 and the principal point of
a W x H image centred on the axis is ((W - 1) / 2, (H - 1) / 2).
Depth of a pinhole image is *z-depth* (along the optical axis).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from panoimager_ros.core.errors import ConfigError

Mat = NDArray[np.float64]


def intrinsics_from_fov(fov_x_deg: float, width: int, height: int) -> Mat:
    """K for a horizontal field of view (deg), square pixels, centred principal point."""
    if not 0.0 < fov_x_deg < 180.0:
        raise ConfigError("fov_x_deg", f"must lie in (0, 180), got {fov_x_deg}")
    f = 0.5 * width / np.tan(np.radians(fov_x_deg) / 2.0)
    return np.array([[f, 0.0, (width - 1) / 2.0], [0.0, f, (height - 1) / 2.0], [0.0, 0.0, 1.0]])


def pixel_grid(height: int, width: int) -> tuple[Mat, Mat]:
    """(u, v) pixel-centre grids, each (H, W)."""
    v, u = np.meshgrid(np.arange(height, dtype=np.float64), np.arange(width, dtype=np.float64), indexing="ij")
    return u, v


def pixel_rays(k: Mat, height: int, width: int) -> Mat:
    """Camera-frame rays with z = 1 for every pixel, shape (H, W, 3)."""
    u, v = pixel_grid(height, width)
    kinv = np.linalg.inv(k)
    pix = np.stack([u, v, np.ones_like(u)], axis=-1)
    return pix @ kinv.T


def backproject(depth_z: Mat, k: Mat) -> Mat:
    """z-depth map (H, W) -> camera-frame points (H, W, 3)."""
    h, w = depth_z.shape
    return pixel_rays(k, h, w) * depth_z[..., None]


def project(points_cam: Mat, k: Mat) -> tuple[Mat, Mat, Mat]:
    """Camera-frame points (..., 3) -> (u, v, z). Points with z <= 0 get u = v = nan."""
    z = points_cam[..., 2]
    safe = np.where(z > 1e-9, z, np.nan)
    u = k[0, 0] * points_cam[..., 0] / safe + k[0, 2]
    v = k[1, 1] * points_cam[..., 1] / safe + k[1, 2]
    return u, v, z
