"""Image, depth and trajectory metrics for the benchmarks (numpy / scipy only).

Trajectories are lists of world_from_cam (4, 4) poses, estimated and ground
truth in the same order. ATE aligns the estimate to the ground truth with a
Sim(3) (or SE(3)) Umeyama fit of the camera centres; RPE and relative rotation
errors need no alignment.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import gaussian_filter

from panoimager_ros.core.errors import InputError
from panoimager_ros.geometry.se3 import (
    average_rotations,
    invert_pose,
    rotation_angle_deg,
    umeyama,
)

COINCIDENT_EPS = 1e-6  # metres (RMS spread): centres closer than this count as coincident


def _as_float_images(a: np.ndarray, b: np.ndarray, data_range: float | None) -> tuple[np.ndarray, np.ndarray, float]:
    a = np.asarray(a)
    b = np.asarray(b)
    if a.shape != b.shape:
        raise InputError("images", f"expected equal shapes, got {a.shape} and {b.shape}")
    if data_range is None:
        data_range = 255.0 if a.dtype == np.uint8 else 1.0
    return a.astype(np.float64), b.astype(np.float64), float(data_range)


def psnr(a: np.ndarray, b: np.ndarray, mask: np.ndarray | None = None, data_range: float | None = None) -> float:
    """Peak signal-to-noise ratio in dB; ``inf`` for identical images.

    a, b: (H, W) or (H, W, C), uint8 (range 255) or float (range 1 unless ``data_range``);
    mask: (H, W) bool, pixels to count.
    """
    fa, fb, rng = _as_float_images(a, b, data_range)
    err = (fa - fb) ** 2
    if mask is not None:
        m = np.asarray(mask, dtype=bool)
        if m.shape != fa.shape[:2]:
            raise InputError("mask", f"expected shape {fa.shape[:2]}, got {m.shape}")
        if not m.any():
            raise InputError("mask", "expected at least one valid pixel")
        err = err[m]
    mse = float(np.mean(err))
    return float("inf") if mse == 0.0 else float(10.0 * np.log10(rng * rng / mse))


def ssim(a: np.ndarray, b: np.ndarray, data_range: float | None = None, sigma: float = 1.5,
         mask: np.ndarray | None = None) -> float:
    """Mean structural similarity with a Gaussian window (sigma 1.5, 11 taps), averaged over channels.

    a, b: (H, W) or (H, W, C); mask: (H, W) bool restricts the averaging of the SSIM map.
    """
    fa, fb, rng = _as_float_images(a, b, data_range)
    if fa.ndim == 2:
        fa, fb = fa[..., None], fb[..., None]
    c1, c2 = (0.01 * rng) ** 2, (0.03 * rng) ** 2
    maps = []

    def g(im: np.ndarray) -> np.ndarray:
        return gaussian_filter(im, sigma, truncate=3.5, mode="reflect")

    for ch in range(fa.shape[2]):
        x, y = fa[..., ch], fb[..., ch]
        mx, my = g(x), g(y)
        vx, vy, cxy = g(x * x) - mx * mx, g(y * y) - my * my, g(x * y) - mx * my
        maps.append(((2 * mx * my + c1) * (2 * cxy + c2)) / ((mx * mx + my * my + c1) * (vx + vy + c2)))
    smap = np.mean(maps, axis=0)
    if mask is not None:
        m = np.asarray(mask, dtype=bool)
        if m.shape != smap.shape or not m.any():
            raise InputError("mask", f"expected a non-empty (H, W) = {smap.shape} mask")
        return float(smap[m].mean())
    return float(smap.mean())


@dataclass
class DepthMetrics:
    """Depth error statistics against ground truth."""

    abs_rel: float  # mean |pred - gt| / gt
    rmse: float  # root mean squared error, metres
    delta_1: float  # fraction with max(pred/gt, gt/pred) < 1.25
    count: int  # number of pixels evaluated


def depth_metrics(pred: np.ndarray, gt: np.ndarray, mask: np.ndarray | None = None) -> DepthMetrics:
    """AbsRel, RMSE and delta<1.25 over pixels where both depths are finite and > 0 (and ``mask``)."""
    p = np.asarray(pred, dtype=np.float64)
    g = np.asarray(gt, dtype=np.float64)
    if p.shape != g.shape:
        raise InputError("depth", f"expected equal shapes, got {p.shape} and {g.shape}")
    valid = np.isfinite(p) & np.isfinite(g) & (p > 0) & (g > 0)
    if mask is not None:
        valid &= np.asarray(mask, dtype=bool)
    if not valid.any():
        raise InputError("depth", "expected at least one pixel with valid predicted and ground-truth depth")
    pv, gv = p[valid], g[valid]
    ratio = np.maximum(pv / gv, gv / pv)
    return DepthMetrics(abs_rel=float(np.mean(np.abs(pv - gv) / gv)), rmse=float(np.sqrt(np.mean((pv - gv) ** 2))),
                        delta_1=float(np.mean(ratio < 1.25)), count=int(valid.sum()))


@dataclass
class AteResult:
    """Absolute trajectory error after alignment."""

    rmse: float  # RMS of centre errors after alignment, ground-truth units
    mean: float  # mean centre error
    max: float  # largest centre error
    rotation_rmse_deg: float  # RMS orientation error after alignment, degrees
    scale: float  # s of the alignment x_gt ~= s R x_est + t
    rotation: np.ndarray  # (3, 3) R of the alignment
    translation: np.ndarray  # (3,) t of the alignment
    degenerate: str | None = None  # why the alignment was reduced (coincident centres), or None


def _check_trajectories(est: Sequence[np.ndarray], gt: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    e = np.asarray(est, dtype=np.float64)
    g = np.asarray(gt, dtype=np.float64)
    if e.ndim != 3 or e.shape[1:] != (4, 4) or e.shape != g.shape or len(e) == 0:
        raise InputError("trajectories", f"expected two equal-length lists of (4, 4) poses, got {e.shape}, {g.shape}")
    return e, g


def _spread(points: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum((points - points.mean(0)) ** 2, axis=1))))


def ate(est_world_from_cams: Sequence[np.ndarray], gt_world_from_cams: Sequence[np.ndarray],
        with_scale: bool = True) -> AteResult:
    """Absolute trajectory error after Sim(3) (``with_scale``) or SE(3) alignment of the centres.

    When either set of centres is coincident (spread < COINCIDENT_EPS, or fewer than 3 poses),
    the centres cannot fix a rotation: the alignment uses the mean rotation gt_R @ est_R^T, scale
    1 and the centroid offset, and ``degenerate`` says so.
    """
    e, g = _check_trajectories(est_world_from_cams, gt_world_from_cams)
    ce, cg = e[:, :3, 3], g[:, :3, 3]
    degenerate = None
    if len(e) < 3 or _spread(ce) < COINCIDENT_EPS or _spread(cg) < COINCIDENT_EPS:
        r = average_rotations(g[:, :3, :3] @ np.transpose(e[:, :3, :3], (0, 2, 1)))
        s = 1.0
        t = cg.mean(0) - r @ ce.mean(0)
        degenerate = f"coincident or too few centres ({len(e)} poses): rotation-only alignment, scale fixed to 1"
    else:
        s, r, t = umeyama(ce, cg, with_scale=with_scale)
    err = np.linalg.norm(s * ce @ r.T + t - cg, axis=1)
    rot_err = np.array([rotation_angle_deg((r @ re).T @ rg) for re, rg in zip(e[:, :3, :3], g[:, :3, :3])])
    return AteResult(rmse=float(np.sqrt(np.mean(err**2))), mean=float(err.mean()), max=float(err.max()),
                     rotation_rmse_deg=float(np.sqrt(np.mean(rot_err**2))), scale=float(s), rotation=r,
                     translation=np.asarray(t), degenerate=degenerate)


@dataclass
class RpeResult:
    """Relative pose error between consecutive frames."""

    trans_rmse: float  # RMS relative translation error (ground-truth units)
    trans_mean: float  # mean relative translation error
    rot_rmse_deg: float  # RMS relative rotation error, degrees
    rot_mean_deg: float  # mean relative rotation error, degrees
    count: int  # number of pose pairs


def rpe(est_world_from_cams: Sequence[np.ndarray], gt_world_from_cams: Sequence[np.ndarray],
        delta: int = 1, scale: float = 1.0) -> RpeResult:
    """Relative pose error over pairs (i, i + delta); estimated translations are multiplied by ``scale``."""
    e, g = _check_trajectories(est_world_from_cams, gt_world_from_cams)
    if delta < 1 or delta >= len(e):
        raise InputError("delta", f"expected 1 <= delta < {len(e)}, got {delta}")
    te, re_ = [], []
    for i in range(len(e) - delta):
        rel_e = invert_pose(e[i]) @ e[i + delta]
        rel_e[:3, 3] *= scale
        rel_g = invert_pose(g[i]) @ g[i + delta]
        err = invert_pose(rel_g) @ rel_e
        te.append(np.linalg.norm(err[:3, 3]))
        re_.append(rotation_angle_deg(err[:3, :3]))
    ta, ra = np.array(te), np.array(re_)
    return RpeResult(trans_rmse=float(np.sqrt(np.mean(ta**2))), trans_mean=float(ta.mean()),
                     rot_rmse_deg=float(np.sqrt(np.mean(ra**2))), rot_mean_deg=float(ra.mean()), count=len(ta))


def rotation_error_deg(est_world_from_cams: Sequence[np.ndarray],
                       gt_world_from_cams: Sequence[np.ndarray]) -> np.ndarray:
    """Angle (deg) between estimated and true relative rotations for every pair i < j.

    Gauge-free (needs no alignment). Returns (P,) with pairs in order (0,1), (0,2), ..., (1,2), ...
    """
    e, g = _check_trajectories(est_world_from_cams, gt_world_from_cams)
    out = []
    for i in range(len(e)):
        for j in range(i + 1, len(e)):
            rel_e = e[i, :3, :3].T @ e[j, :3, :3]
            rel_g = g[i, :3, :3].T @ g[j, :3, :3]
            out.append(rotation_angle_deg(rel_e.T @ rel_g))
    return np.array(out, dtype=np.float64)
