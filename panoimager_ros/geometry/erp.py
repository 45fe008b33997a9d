"""The one equirectangular (ERP) convention used everywhere in panoimager_ros.

Convention (pixel centres, W x H image, normally W == 2 H):

* pixel ``(u, v)`` (column, row; both may be fractional) has
  ``lon = (u + 0.5) / W * 2*pi - pi`` and ``lat = pi/2 - (v + 0.5) / H * pi``;
* its unit direction in the camera frame is
  ``x = cos(lat) sin(lon)``, ``y = -sin(lat)``, ``z = cos(lat) cos(lon)``;
* the camera frame is the OpenCV / optical frame: x right, y down, z forward.

So the image centre looks along +z, row 0 looks up (-y), and the left/right
image borders meet at the +-180 deg seam behind the camera (-z).

Depth stored with an ERP image is *ray depth* (distance along the unit
direction), not z-depth.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from panoimager_ros.core.errors import InputError

FloatArray = NDArray[np.floating]


def check_erp_shape(image: np.ndarray, name: str = "panorama") -> tuple[int, int]:
    """Return ``(H, W)`` of an ERP image, raising :class:`InputError` unless W == 2 H."""
    if image.ndim not in (2, 3):
        raise InputError(name, f"expected an HxW or HxWxC array, got shape {image.shape}")
    h, w = image.shape[:2]
    if w != 2 * h or h < 2:
        raise InputError(name, f"expected a 2:1 equirectangular image, got {w}x{h}")
    return h, w


def pixel_to_lonlat(u: FloatArray, v: FloatArray, width: int, height: int) -> tuple[FloatArray, FloatArray]:
    """Pixel coordinates ``(u, v)`` (any shape) -> ``(lon, lat)`` in radians."""
    lon = (np.asarray(u, dtype=np.float64) + 0.5) / width * 2.0 * np.pi - np.pi
    lat = np.pi / 2.0 - (np.asarray(v, dtype=np.float64) + 0.5) / height * np.pi
    return lon, lat


def lonlat_to_pixel(lon: FloatArray, lat: FloatArray, width: int, height: int) -> tuple[FloatArray, FloatArray]:
    """``(lon, lat)`` in radians -> fractional pixel ``(u, v)``; u is wrapped into [-0.5, W - 0.5)."""
    u = (np.asarray(lon, dtype=np.float64) + np.pi) / (2.0 * np.pi) * width - 0.5
    u = np.mod(u + 0.5, width) - 0.5
    v = (np.pi / 2.0 - np.asarray(lat, dtype=np.float64)) / np.pi * height - 0.5
    return u, v


def lonlat_to_dir(lon: FloatArray, lat: FloatArray) -> FloatArray:
    """``(lon, lat)`` (shape S) -> unit directions (shape S x 3) in the optical camera frame."""
    lon = np.asarray(lon, dtype=np.float64)
    lat = np.asarray(lat, dtype=np.float64)
    c = np.cos(lat)
    return np.stack([c * np.sin(lon), -np.sin(lat), c * np.cos(lon)], axis=-1)


def dir_to_lonlat(d: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Directions (S x 3, need not be unit) -> ``(lon, lat)`` in radians."""
    d = np.asarray(d, dtype=np.float64)
    n = np.linalg.norm(d, axis=-1)
    n = np.where(n > 0, n, 1.0)
    lon = np.arctan2(d[..., 0], d[..., 2])
    lat = np.arcsin(np.clip(-d[..., 1] / n, -1.0, 1.0))
    return lon, lat


def pixel_to_dir(u: FloatArray, v: FloatArray, width: int, height: int) -> FloatArray:
    """Pixel ``(u, v)`` -> unit direction (S x 3), optical camera frame."""
    return lonlat_to_dir(*pixel_to_lonlat(u, v, width, height))


def dir_to_pixel(d: FloatArray, width: int, height: int) -> tuple[FloatArray, FloatArray]:
    """Direction (S x 3) -> fractional ERP pixel ``(u, v)``."""
    return lonlat_to_pixel(*dir_to_lonlat(d), width, height)


def erp_directions(height: int, width: int) -> FloatArray:
    """Unit ray direction of every pixel centre: array of shape (H, W, 3), optical frame."""
    v, u = np.meshgrid(np.arange(height), np.arange(width), indexing="ij")
    return pixel_to_dir(u.astype(np.float64), v.astype(np.float64), width, height)


def sample_erp(image: np.ndarray, u: FloatArray, v: FloatArray) -> np.ndarray:
    """Bilinearly sample an ERP image at fractional pixels, wrapping correctly.

    Columns wrap around the +-180 deg seam. Rows past the poles are reflected
    *through the pole*: row -1 at column u is row 0 at column u + W/2. This is
    the continuous extension of the sphere, so samples near the poles blend
    pixels that are actually neighbours on the sphere.

    Args:
        image: (H, W) or (H, W, C) array.
        u, v: fractional pixel coordinates, any shape S.

    Returns:
        float64 array of shape S or S x C.
    """
    h, w = image.shape[:2]
    img = np.asarray(image, dtype=np.float64)
    u = np.asarray(u, dtype=np.float64)
    v = np.asarray(v, dtype=np.float64)
    u0 = np.floor(u)
    v0 = np.floor(v)
    fu = u - u0
    fv = v - v0
    out: FloatArray | float = 0.0
    for dv, wv in ((0, 1.0 - fv), (1, fv)):
        for du, wu in ((0, 1.0 - fu), (1, fu)):
            rows, cols = _wrap_rows_cols(v0 + dv, u0 + du, h, w)
            wgt = wu * wv
            px = img[rows, cols]
            out = out + (px * wgt[..., None] if img.ndim == 3 else px * wgt)
    return np.asarray(out)


def _wrap_rows_cols(rows: FloatArray, cols: FloatArray, h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    """Integer rows/cols -> in-range indices, reflecting rows through the poles."""
    rows = rows.astype(np.int64)
    cols = cols.astype(np.int64)
    above = rows < 0
    below = rows >= h
    rows = np.where(above, -rows - 1, rows)
    rows = np.where(below, 2 * h - rows - 1, rows)
    flip = above | below
    cols = np.where(flip, cols + w // 2, cols)
    return np.clip(rows, 0, h - 1), np.mod(cols, w)
