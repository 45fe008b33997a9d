"""Spherical multi-view plane sweep: ERP ray depth of a reference panorama from its neighbours.

For each depth hypothesis ``d`` (a sphere of radius ``d`` around the reference
centre, sampled uniformly in inverse depth), every reference ERP pixel is
lifted to ``c_r + d * W_r dir``, projected into each neighbour ERP and sampled
(every direction is visible in a panorama, so no pixel falls outside). The
photometric cost is ``1 - ZNCC`` over a small window (box filters), the best
half of the neighbours are averaged (occlusion robustness), the volume is
smoothed per slice, and a winner-take-all with parabolic refinement in inverse
depth gives the depth. Confidence requires a good ZNCC peak, texture, enough
triangulation angle and agreement with a neighbour's own depth map; the rest
is filled edge-aware from confident pixels and kept at low confidence.

Poses are ``world_from_cam`` (4, 4) of each panorama optical frame.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from panoimager_ros.core.errors import InputError
from panoimager_ros.core.threads import ordered_map
from panoimager_ros.geometry.erp import dir_to_pixel, erp_directions


@dataclass
class SweepParams:
    """Settings of the spherical plane sweep."""

    height: int = 128  # ERP height of the depth maps (width = 2 * height)
    num_planes: int = 64  # depth hypotheses, uniform in inverse depth
    zncc_window: int = 5  # ZNCC window (pixels, odd)
    aggregation_window: int = 5  # box smoothing of each cost slice (pixels, odd; 1 = off)
    max_neighbours: int = 4  # nearest panoramas used per reference
    min_zncc: float = 0.5  # ZNCC at the cost minimum below which a pixel is not confident
    min_texture: float = 2.0  # grey-level std (0..255) in the window below which a pixel is not confident
    min_triangulation_deg: float = 2.0  # max ray angle over neighbours below which depth is ill-posed
    consistency_tol: float = 0.05  # relative depth disagreement allowed by the cross-check
    fill_confidence: float = 0.1  # confidence given to filled (inferred) pixels
    fill_iterations: int = 40  # edge-aware diffusion steps of the filling


def to_gray(image: np.ndarray, height: int) -> np.ndarray:
    """RGB/grey ERP (H, W[, 3]) -> float32 grey (height, 2 height), area-resampled."""
    img = np.asarray(image)
    if img.ndim == 3:
        img = cv2.cvtColor(img.astype(np.uint8) if img.dtype != np.uint8 else img, cv2.COLOR_RGB2GRAY)
    return cv2.resize(img.astype(np.float32), (2 * height, height), interpolation=cv2.INTER_AREA)


def inverse_depth_samples(min_depth: float, max_depth: float, num: int) -> np.ndarray:
    """(num,) depths from near to far, uniform in inverse depth."""
    if not 0.0 < min_depth < max_depth:
        raise InputError("depth range", f"expected 0 < min < max, got {min_depth}, {max_depth}")
    return 1.0 / np.linspace(1.0 / min_depth, 1.0 / max_depth, num)


def _pad_erp(img: np.ndarray, p: int) -> np.ndarray:
    """Pad an ERP image by p pixels: columns wrap, rows reflect through the poles."""
    w = img.shape[1]
    top = np.roll(img[:p][::-1], w // 2, axis=1)
    bottom = np.roll(img[-p:][::-1], w // 2, axis=1)
    rows = np.concatenate([top, img, bottom], axis=0)
    return np.concatenate([rows[:, -p:], rows, rows[:, :p]], axis=1)


def _erp_pixel(pts: np.ndarray, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """float32 points (..., 3) -> ERP pixel (u, v) (the :mod:`erp` convention), fast path."""
    x, y, z = pts[..., 0], pts[..., 1], pts[..., 2]
    lon = np.arctan2(x, z)
    lat = np.arctan2(-y, np.sqrt(x * x + z * z))
    u = (lon + np.float32(np.pi)) * np.float32(width / (2 * np.pi)) - np.float32(0.5)
    v = (np.float32(np.pi / 2) - lat) * np.float32(height / np.pi) - np.float32(0.5)
    return u, v


def warp_to_reference(
    gray_n: np.ndarray,  # (h, w) neighbour grey ERP
    dirs_n: np.ndarray,  # (h, w, 3) reference pixel directions rotated into the neighbour: R_nr @ dir
    t_n: np.ndarray,  # (3,) translation of cam_n_from_cam_r
    depth: float,
    padded: np.ndarray | None = None,  # _pad_erp(gray_n, 2), to reuse across depths
) -> np.ndarray:
    """Neighbour image resampled onto the reference ERP for one sphere of radius ``depth``:
    the reference point ``depth * dir`` is ``depth * R_nr dir + t_n`` in the neighbour.
    """
    h, w = gray_n.shape
    pts = dirs_n.astype(np.float32, copy=False) * np.float32(depth) + np.asarray(t_n, np.float32)
    u, v = _erp_pixel(pts, w, h)
    p = 2
    src = _pad_erp(gray_n, p) if padded is None else padded
    return cv2.remap(src, u + p, v + p, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


def _box(x: np.ndarray, k: int) -> np.ndarray:
    return cv2.boxFilter(x, -1, (k, k), borderType=cv2.BORDER_REFLECT)


def zncc(a: np.ndarray, b: np.ndarray, k: int, eps: float = 1.0) -> np.ndarray:
    """Windowed zero-normalised cross-correlation of two (h, w) float32 images, in [-1, 1]."""
    ma, mb = _box(a, k), _box(b, k)
    va = _box(a * a, k) - ma * ma
    vb = _box(b * b, k) - mb * mb
    cov = _box(a * b, k) - ma * mb
    return cov / np.sqrt(np.maximum(va, 0) * np.maximum(vb, 0) + eps)


def cost_volume(gray_r: np.ndarray, grays_n: Sequence[np.ndarray], n_from_r: Sequence[np.ndarray], depths: np.ndarray,
                p: SweepParams) -> np.ndarray:
    """(D, h, w) float32 cost ``1 - ZNCC``, mean of the best half of the neighbours."""
    dirs = erp_directions(*gray_r.shape)
    rotated = [(dirs @ t[:3, :3].T).astype(np.float32) for t in n_from_r]  # rotate once per neighbour
    shifts = [t[:3, 3] for t in n_from_r]
    padded = [_pad_erp(g, 2) for g in grays_n]
    keep = max(1, (len(grays_n) + 1) // 2)
    vol = np.empty((len(depths),) + gray_r.shape, np.float32)
    for k, d in enumerate(depths):
        costs = np.stack([1.0 - zncc(gray_r, warp_to_reference(g, rd, s, d, pg), p.zncc_window)
                          for g, rd, s, pg in zip(grays_n, rotated, shifts, padded)])
        c = np.partition(costs, keep - 1, axis=0)[:keep].mean(0) if keep < len(costs) else costs.mean(0)
        vol[k] = _box(c, p.aggregation_window) if p.aggregation_window > 1 else c
    return vol


def winner_take_all(vol: np.ndarray, depths: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Argmin with parabolic sub-sample refinement in inverse depth: (depth (h, w), min cost (h, w))."""
    k = np.argmin(vol, axis=0)
    kk = np.clip(k, 1, len(depths) - 2)

    def take(o: int) -> np.ndarray:
        return np.take_along_axis(vol, (kk + o)[None], 0)[0]

    cm, c0, cp = take(-1), take(0), take(1)
    den = cm - 2.0 * c0 + cp
    off = np.where(den > 1e-9, 0.5 * (cm - cp) / np.maximum(den, 1e-9), 0.0)
    off = np.where(k == kk, np.clip(off, -0.5, 0.5), 0.0)  # no refinement at the range ends
    inv = 1.0 / depths
    step = inv[1] - inv[0] if len(inv) > 1 else 0.0
    inv_d = inv[k] + off * step
    return (1.0 / np.maximum(inv_d, 1e-12)).astype(np.float32), np.take_along_axis(vol, k[None], 0)[0]


def triangulation_angle_deg(depth: np.ndarray, world_from_cams: list[np.ndarray], ref: int,
                            others: list[int]) -> np.ndarray:
    """(h, w) largest angle (deg) at the 3D point between the reference ray and a neighbour's ray."""
    dirs = erp_directions(*depth.shape)
    c_r = world_from_cams[ref][:3, 3]
    pts = c_r + (dirs * depth[..., None]) @ world_from_cams[ref][:3, :3].T
    best = np.zeros(depth.shape)
    a = c_r - pts
    for n in others:
        b = world_from_cams[n][:3, 3] - pts
        ang = np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), np.sum(a * b, -1))
        best = np.maximum(best, np.degrees(ang))
    return best


def cross_check(depths: list[np.ndarray], world_from_cams: list[np.ndarray], ref: int, others: list[int],
                tol: float) -> np.ndarray:
    """(h, w) bool: the reference depth agrees (relative ``tol``) with some neighbour's depth map."""
    d_r = depths[ref]
    h, w = d_r.shape
    dirs = erp_directions(h, w)
    pts = world_from_cams[ref][:3, 3] + (dirs * d_r[..., None]) @ world_from_cams[ref][:3, :3].T
    ok = np.zeros((h, w), bool)
    for n in others:
        local = (pts - world_from_cams[n][:3, 3]) @ world_from_cams[n][:3, :3]
        dist = np.linalg.norm(local, axis=-1)
        u, v = dir_to_pixel(local, w, h)
        cols = np.mod(np.rint(u).astype(np.int64), w)
        rows = np.clip(np.rint(v).astype(np.int64), 0, h - 1)
        d_n = depths[n][rows, cols]
        ok |= np.abs(d_n - dist) < tol * dist
    return ok


def edge_aware_fill(depth: np.ndarray, conf: np.ndarray, gray: np.ndarray,
                    p: SweepParams) -> tuple[np.ndarray, np.ndarray]:
    """Fill pixels with conf < 0.5 from confident ones: intensity-weighted front propagation of
    inverse depth, then a coarse normalised convolution for what is left. Filled pixels get
    ``fill_confidence``; nothing is filled when no pixel is confident.
    """
    known = conf >= 0.5
    if not known.any():
        return np.zeros_like(depth, dtype=np.float32), np.zeros_like(conf, dtype=np.float32)
    inv = np.where(known, 1.0 / np.maximum(depth, 1e-9), 0.0)
    val, cert = inv.copy(), known.astype(np.float64)
    sigma = max(float(np.std(gray)) * 0.1, 1.0)
    shifts = [(1, 0), (-1, 0), (0, 1), (0, -1)]
    wts = [np.exp(-np.abs(gray - _shift(gray, s)) / sigma) for s in shifts]
    for _ in range(p.fill_iterations):
        num = sum(w * _shift(cert * val, s) for s, w in zip(shifts, wts))
        den = sum(w * _shift(cert, s) for s, w in zip(shifts, wts))
        reach = np.max([w * _shift(cert, s) for s, w in zip(shifts, wts)], axis=0)
        upd = ~known & (den > 1e-6)
        val = np.where(upd, num / np.maximum(den, 1e-12), val)
        cert = np.where(upd, reach, cert)
    hole = ~known & (cert <= 1e-6)
    if hole.any():
        k = max(depth.shape) // 4 * 2 + 1
        kn = known.astype(np.float32)
        coarse = _box(inv.astype(np.float32) * kn, k) / np.maximum(_box(kn, k), 1e-6)
        val = np.where(hole, coarse, val)
    out = np.where(known, depth, np.where(val > 0, 1.0 / np.maximum(val, 1e-12), 0.0)).astype(np.float32)
    filled_conf = np.where(out > 0, p.fill_confidence, 0.0)
    return out, np.where(known, conf, filled_conf).astype(np.float32)


def _neighbours(world_from_cams: list[np.ndarray], ref: int, k: int) -> list[int]:
    c = np.array([m[:3, 3] for m in world_from_cams])
    dist = np.linalg.norm(c - c[ref], axis=1)
    order = [int(n) for n in np.argsort(dist) if n != ref]
    return order[:k]


def sweep_depths(
    images: list[np.ndarray],  # each (H, W[, 3]) ERP, any size (resampled to p.height)
    world_from_cams: list[np.ndarray],  # each (4, 4)
    min_depth: float,
    max_depth: float,
    p: SweepParams,
    workers: int = 1,  # threads for the per-panorama cost volumes (core/threads.py; same result for any count)
) -> tuple[list[np.ndarray], list[np.ndarray], list[np.ndarray]]:
    """Per panorama: ray depth (h, 2h) float32, confidence (h, 2h) in [0, 1] and triangulated depth (h, 2h).

    The triangulated depth is the swept depth where the images triangulate the pixel (a good
    ZNCC peak, texture, enough ray angle) whether or not it passes the cross-check, 0 elsewhere
    (the motion regime counts it, prior/regime.py); it is never filled.
    """
    if len(images) < 2 or len(images) != len(world_from_cams):
        raise InputError("plane sweep", f"expected >= 2 images with one pose each, got "
                                        f"{len(images)} images and {len(world_from_cams)} poses")
    grays = [to_gray(im, p.height) for im in images]
    planes = inverse_depth_samples(min_depth, max_depth, p.num_planes)
    def sweep_one(r: int) -> tuple[np.ndarray, np.ndarray, list[int]]:
        others = _neighbours(world_from_cams, r, p.max_neighbours)
        n_from_r = [np.linalg.inv(world_from_cams[n]) @ world_from_cams[r] for n in others]
        d, c = winner_take_all(cost_volume(grays[r], [grays[n] for n in others], n_from_r, planes, p), planes)
        return d, 1.0 - c, others

    raw, zn, nbrs = (list(x) for x in zip(*ordered_map(sweep_one, list(range(len(images))), workers)))
    depths, confs, triangulated = [], [], []
    for r in range(len(images)):
        g = grays[r]
        tex = np.sqrt(np.maximum(_box(g * g, p.zncc_window) - _box(g, p.zncc_window) ** 2, 0))
        tri = (zn[r] >= p.min_zncc) & (tex >= p.min_texture)
        tri &= triangulation_angle_deg(raw[r], world_from_cams, r, nbrs[r]) >= p.min_triangulation_deg
        ok = tri & cross_check(raw, world_from_cams, r, nbrs[r], p.consistency_tol)
        score = np.clip((zn[r] - p.min_zncc) / max(1.0 - p.min_zncc, 1e-6), 0, 1)
        conf = np.where(ok, 0.5 + 0.5 * score, 0.0).astype(np.float32)
        d, cf = edge_aware_fill(raw[r], conf, g, p)
        depths.append(d)
        confs.append(cf)
        triangulated.append(np.where(tri, raw[r], 0.0).astype(np.float32))
    return depths, confs, triangulated


def _shift(x: np.ndarray, s: tuple[int, int]) -> np.ndarray:
    """Shift by (rows, cols): columns wrap (ERP seam), rows replicate the border."""
    y = np.roll(x, s[1], axis=1)
    if s[0] == 1:
        return np.concatenate([y[:1], y[:-1]], axis=0)
    if s[0] == -1:
        return np.concatenate([y[1:], y[-1:]], axis=0)
    return y
