"""RGB-D forward warping into a pinhole target camera (completion stage, L_g loss).

A source view (pinhole z-depth or ERP ray depth) is back-projected to world
points, which are projected into the target camera and z-buffered (the nearest
surface wins). Only valid source pixels are used: depth finite and > 0 and not
on a depth discontinuity (:func:`depth_edge_mask`, the paper's
``ΔD > 0.05 d_max`` rule). NaN / 0 depth never reaches the output.

Splatting: each source point lands on the single target pixel whose centre is
nearest to its projection (no footprint). Where the target magnifies the
source, this leaves holes (and a far surface may show through gaps of a near
one); they are left for the completion stage, which sees them in ``mask``.

Poses: ``cam_from_world`` (4, 4) maps world points into each camera (OpenCV
optical frame); pinhole depth is z-depth, ERP depth is ray depth.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from panoimager_ros.core.errors import ConfigError, InputError
from panoimager_ros.geometry.erp import check_erp_shape, erp_directions
from panoimager_ros.geometry.pinhole import pixel_rays
from panoimager_ros.geometry.se3 import invert_pose, transform_points

_MIN_Z = 1e-6  # points closer than this (or behind) the target are dropped


@dataclass
class WarpResult:
    """A warped RGB-D view in the target camera."""

    image: np.ndarray  # (h, w, C) float32, source colour units, 0 where invalid
    depth: np.ndarray  # (h, w) float32 z-depth in the target camera, 0 where invalid
    mask: np.ndarray  # (h, w) bool, pixels that received a source point


def _valid_depth(depth: np.ndarray) -> np.ndarray:
    return np.isfinite(depth) & (depth > 0)


def depth_edge_mask(depth: np.ndarray, rel_thresh: float = 0.05, wrap_columns: bool = False) -> np.ndarray:
    """(h, w) bool, True where the largest 4-neighbour depth jump exceeds ``rel_thresh * d_max``.

    ``d_max`` is the largest valid (finite, > 0) depth. Only pairs of valid pixels
    count as jumps (a hole next to a pixel is not an edge). Both sides of a jump
    are flagged. ``wrap_columns`` joins the first and last columns (ERP seam).
    """
    d = np.asarray(depth, dtype=np.float64)
    if d.ndim != 2:
        raise InputError("depth", f"expected an (h, w) array, got shape {d.shape}")
    if not rel_thresh >= 0:
        raise ConfigError("edge_rel_thresh", f"must be >= 0, got {rel_thresh}")
    valid = _valid_depth(d)
    edge = np.zeros(d.shape, dtype=bool)
    if not valid.any():
        return edge
    thresh = rel_thresh * float(d[valid].max())
    dz = np.where(valid, d, 0.0)
    for axis in (0, 1):
        if axis == 1 and wrap_columns:
            a, b = dz, np.roll(dz, -1, axis=1)
            va, vb = valid, np.roll(valid, -1, axis=1)
        else:
            sl_a = (slice(None, -1), slice(None)) if axis == 0 else (slice(None), slice(None, -1))
            sl_b = (slice(1, None), slice(None)) if axis == 0 else (slice(None), slice(1, None))
            a, b, va, vb = dz[sl_a], dz[sl_b], valid[sl_a], valid[sl_b]
        jump = va & vb & (np.abs(a - b) > thresh)
        if axis == 1 and wrap_columns:
            edge |= jump | np.roll(jump, 1, axis=1)
        else:
            edge[sl_a] |= jump
            edge[sl_b] |= jump
    return edge


def _check_pose(pose: np.ndarray, name: str) -> np.ndarray:
    p = np.asarray(pose, dtype=np.float64)
    if p.shape != (4, 4):
        raise InputError(name, f"expected a (4, 4) cam_from_world pose, got shape {p.shape}")
    return p


def forward_warp_points(
    points_world: np.ndarray,  # (N, 3)
    colors: np.ndarray,  # (N, C)
    cam_from_world_dst: np.ndarray,  # (4, 4)
    K_dst: np.ndarray,  # (3, 3)
    dst_hw: tuple[int, int],
) -> WarpResult:
    """Project coloured world points into a pinhole camera with a z-buffer (nearest wins)."""
    pts = np.asarray(points_world, dtype=np.float64)
    col = np.asarray(colors)
    if pts.ndim != 2 or pts.shape[1] != 3 or col.ndim != 2 or col.shape[0] != pts.shape[0]:
        raise InputError("points_world/colors", f"expected (N, 3) and (N, C), got {pts.shape} and {col.shape}")
    h, w = int(dst_hw[0]), int(dst_hw[1])
    K = np.asarray(K_dst, dtype=np.float64)
    cam = transform_points(_check_pose(cam_from_world_dst, "cam_from_world_dst"), pts)
    z = cam[:, 2]
    ok = np.isfinite(cam).all(axis=1) & (z > _MIN_Z)
    zs = np.where(ok, z, 1.0)
    u = np.floor(K[0, 0] * cam[:, 0] / zs + K[0, 1] * cam[:, 1] / zs + K[0, 2] + 0.5)
    v = np.floor(K[1, 1] * cam[:, 1] / zs + K[1, 2] + 0.5)
    ok &= (u >= 0) & (u < w) & (v >= 0) & (v < h)
    sel = np.nonzero(ok)[0]
    lin = v[sel].astype(np.int64) * w + u[sel].astype(np.int64)
    order = np.lexsort((z[sel], lin))  # by target pixel, then depth
    lin_sorted = lin[order]
    first = np.ones(lin_sorted.shape, dtype=bool)
    first[1:] = lin_sorted[1:] != lin_sorted[:-1]
    win = sel[order[first]]  # nearest point per hit pixel
    pix = lin_sorted[first]
    image = np.zeros((h * w, col.shape[1]), dtype=np.float32)
    depth = np.zeros(h * w, dtype=np.float32)
    mask = np.zeros(h * w, dtype=bool)
    image[pix] = col[win]
    depth[pix] = z[win]
    mask[pix] = True
    return WarpResult(image.reshape(h, w, -1), depth.reshape(h, w), mask.reshape(h, w))


def _as_channels(image: np.ndarray, hw: tuple[int, int], name: str) -> np.ndarray:
    img = np.asarray(image)
    if img.shape[:2] != tuple(hw) or img.ndim not in (2, 3):
        raise InputError(name, f"expected (h, w[, C]) with h, w = {tuple(hw)}, got shape {img.shape}")
    return img[..., None] if img.ndim == 2 else img


def warp_pinhole_to_pinhole(
    image: np.ndarray,  # (h, w[, C]) source colours
    depth_z: np.ndarray,  # (h, w) source z-depth, 0 / NaN = unknown
    K_src: np.ndarray,  # (3, 3)
    cam_from_world_src: np.ndarray,  # (4, 4)
    K_dst: np.ndarray,  # (3, 3)
    cam_from_world_dst: np.ndarray,  # (4, 4)
    dst_hw: tuple[int, int],
    edge_rel_thresh: float = 0.05,
) -> WarpResult:
    """Forward-warp a pinhole RGB-D view into another pinhole camera."""
    d = np.asarray(depth_z, dtype=np.float64)
    if d.ndim != 2:
        raise InputError("depth_z", f"expected an (h, w) array, got shape {d.shape}")
    img = _as_channels(image, d.shape, "image")
    keep = _valid_depth(d) & ~depth_edge_mask(d, edge_rel_thresh)
    cam_pts = pixel_rays(np.asarray(K_src, dtype=np.float64), *d.shape)[keep] * d[keep][:, None]
    world_from_src = invert_pose(_check_pose(cam_from_world_src, "cam_from_world_src"))
    pts = transform_points(world_from_src, cam_pts)
    return forward_warp_points(pts, img[keep], cam_from_world_dst, K_dst, dst_hw)


def warp_erp_to_pinhole(
    erp_image: np.ndarray,  # (H, W[, C]) ERP colours
    erp_ray_depth: np.ndarray,  # (H, W) ray depth, 0 / NaN = unknown
    cam_from_world_src: np.ndarray,  # (4, 4) of the panorama's optical frame
    K_dst: np.ndarray,  # (3, 3)
    cam_from_world_dst: np.ndarray,  # (4, 4)
    dst_hw: tuple[int, int],
    edge_rel_thresh: float = 0.05,
) -> WarpResult:
    """Forward-warp an ERP RGB-D panorama (ray depth) into a pinhole camera."""
    d = np.asarray(erp_ray_depth, dtype=np.float64)
    if d.ndim != 2:
        raise InputError("erp_ray_depth", f"expected an (H, W) array, got shape {d.shape}")
    check_erp_shape(d, "erp_ray_depth")
    img = _as_channels(erp_image, d.shape, "erp_image")
    keep = _valid_depth(d) & ~depth_edge_mask(d, edge_rel_thresh, wrap_columns=True)
    cam_pts = erp_directions(*d.shape)[keep] * d[keep][:, None]
    world_from_src = invert_pose(_check_pose(cam_from_world_src, "cam_from_world_src"))
    pts = transform_points(world_from_src, cam_pts)
    return forward_warp_points(pts, img[keep], cam_from_world_dst, K_dst, dst_hw)
