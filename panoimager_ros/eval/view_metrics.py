"""Scores of one ERP novel view against its ground truth, and the nearest-photo baseline.

A novel view is compared over a latitude band (default -60..75 deg: the tripod and the
photographer below, the ceiling's pole above, are left out) with PSNR, SSIM, ZNCC (the mean
over colour channels of the zero-normalised cross-correlation, unchanged by a per-channel gain
and offset, i.e. robust to exposure and white balance) and LPIPS where its weights are installed.
The baseline is the nearest captured photo turned to the target's orientation (no geometry):
what a viewer gets without the map.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass

import numpy as np

from panoimager_ros.core.errors import InputError
from panoimager_ros.eval.metrics import psnr, ssim
from panoimager_ros.geometry.erp import dir_to_pixel, erp_directions, sample_erp

LAT_MIN_DEG = -60.0  # lowest latitude compared (below: tripod, photographer)
LAT_MAX_DEG = 75.0  # highest latitude compared (above: the pole's stretched pixels)
PSNR_CAP_DB = 99.0  # PSNR of identical images, so that means stay finite

LpipsFn = Callable[[np.ndarray, np.ndarray], float]


@dataclass
class ViewScores:
    """The scores of one view (over the latitude band)."""

    psnr: float  # dB, capped at PSNR_CAP_DB
    ssim: float  # mean SSIM of the band crop (its window sees no row outside it)
    zncc: float  # mean over channels of the zero-normalised cross-correlation, in [-1, 1]
    lpips: float | None  # AlexNet LPIPS of the band crop, None without weights

    def as_dict(self, prefix: str) -> dict[str, float | None]:
        """The scores as ``{prefix_psnr: ..., ...}``."""
        return {f"{prefix}_{k}": v for k, v in asdict(self).items()}


def latitude_rows(height: int, lat_min_deg: float = LAT_MIN_DEG, lat_max_deg: float = LAT_MAX_DEG) -> tuple[int, int]:
    """[r0, r1): the ERP rows whose pixel-centre latitude lies within [lat_min_deg, lat_max_deg]."""
    if height < 2 or not -90.0 <= lat_min_deg < lat_max_deg <= 90.0:
        raise InputError("latitude band", f"expected height >= 2 and -90 <= min < max <= 90, got {height}, "
                         f"{lat_min_deg}..{lat_max_deg}")
    lat = 90.0 - (np.arange(height) + 0.5) / height * 180.0
    rows = np.flatnonzero((lat >= lat_min_deg) & (lat <= lat_max_deg))
    if rows.size == 0:
        raise InputError("latitude band", f"expected at least one row of {height} within {lat_min_deg}..{lat_max_deg}")
    return int(rows[0]), int(rows[-1]) + 1


def latitude_mask(height: int, width: int, lat_min_deg: float = LAT_MIN_DEG,
                  lat_max_deg: float = LAT_MAX_DEG) -> np.ndarray:
    """(height, width) bool: True on the rows of :func:`latitude_rows`."""
    r0, r1 = latitude_rows(height, lat_min_deg, lat_max_deg)
    m = np.zeros((height, width), bool)
    m[r0:r1] = True
    return m


def zncc(a: np.ndarray, b: np.ndarray, mask: np.ndarray | None = None) -> float:
    """Mean over channels of the Pearson correlation of a and b ((H, W) or (H, W, C)) on the ``mask`` pixels.

    A channel with no variance in either image scores 0 (nothing to correlate).
    """
    fa, fb = np.asarray(a, np.float64), np.asarray(b, np.float64)
    if fa.shape != fb.shape:
        raise InputError("images", f"expected equal shapes, got {fa.shape} and {fb.shape}")
    if fa.ndim == 2:
        fa, fb = fa[..., None], fb[..., None]
    m = np.ones(fa.shape[:2], bool) if mask is None else np.asarray(mask, bool)
    if m.shape != fa.shape[:2] or not m.any():
        raise InputError("mask", f"expected a non-empty {fa.shape[:2]} mask")
    vals = []
    for c in range(fa.shape[2]):
        x, y = fa[..., c][m], fb[..., c][m]
        x, y = x - x.mean(), y - y.mean()
        den = float(np.sqrt(np.sum(x * x) * np.sum(y * y)))
        vals.append(float(np.sum(x * y) / den) if den > 1e-12 else 0.0)
    return float(np.mean(vals))


def reorient_erp(image: np.ndarray, src_world_from_cam: np.ndarray, tgt_world_from_cam: np.ndarray) -> np.ndarray:
    """The ERP ``image`` taken at ``src`` turned to the orientation of ``tgt`` (centres ignored); same shape, float.

    Pixel direction d of the target looks along R_tgt d in the world, i.e. R_src^T R_tgt d in the source.
    """
    h, w = image.shape[:2]
    r = np.asarray(src_world_from_cam, np.float64)[:3, :3].T @ np.asarray(tgt_world_from_cam, np.float64)[:3, :3]
    u, v = dir_to_pixel(erp_directions(h, w) @ r.T, w, h)
    return sample_erp(image, u, v)


def nearest_index(centres: Sequence[np.ndarray], target: np.ndarray) -> int:
    """Index of the centre (3,) closest to ``target`` (3,)."""
    c = np.asarray(centres, np.float64).reshape(-1, 3)
    if len(c) == 0:
        raise InputError("centres", "expected at least one capture centre")
    return int(np.argmin(np.linalg.norm(c - np.asarray(target, np.float64)[None], axis=1)))


def inside_extent(centres: np.ndarray, k: int, margin: float) -> bool:
    """True when centre k lies in the floor-plane (x, y) bounding box of the other centres, grown by ``margin``."""
    c = np.asarray(centres, np.float64)
    others = np.delete(c, k, axis=0)[:, :2]
    if len(others) < 2:
        return False
    lo, hi = others.min(0) - margin, others.max(0) + margin
    return bool(np.all(c[k, :2] >= lo) and np.all(c[k, :2] <= hi))


def score_view(gt: np.ndarray, pred: np.ndarray, lpips_fn: LpipsFn | None = None,
               lat_min_deg: float = LAT_MIN_DEG, lat_max_deg: float = LAT_MAX_DEG) -> ViewScores:
    """Scores of ``pred`` against ``gt`` (both (H, 2H, 3) float in [0, 1]) over the latitude band."""
    g, p = np.clip(np.asarray(gt, np.float64), 0, 1), np.clip(np.asarray(pred, np.float64), 0, 1)
    if g.shape != p.shape or g.ndim != 3:
        raise InputError("views", f"expected two equal (H, W, 3) images, got {g.shape} and {p.shape}")
    r0, r1 = latitude_rows(g.shape[0], lat_min_deg, lat_max_deg)
    m = latitude_mask(g.shape[0], g.shape[1], lat_min_deg, lat_max_deg)
    lp = None if lpips_fn is None else float(lpips_fn(g[r0:r1].astype(np.float32), p[r0:r1].astype(np.float32)))
    return ViewScores(psnr=min(psnr(g, p, mask=m, data_range=1.0), PSNR_CAP_DB),
                      ssim=ssim(g[r0:r1], p[r0:r1], data_range=1.0), zncc=zncc(g, p, m), lpips=lp)


def side_by_side(images: Sequence[np.ndarray], labels: Sequence[str], gap: int = 4) -> np.ndarray:
    """(H, sum W + gaps, 3) uint8: the float [0, 1] images left to right, each labelled in its top-left corner."""
    import cv2

    if not images or len(images) != len(labels):
        raise InputError("side_by_side", f"expected as many labels as images, got {len(images)} and {len(labels)}")
    h = images[0].shape[0]
    tiles = []
    for im, label in zip(images, labels):
        t = np.ascontiguousarray((np.clip(np.asarray(im, np.float64), 0, 1) * 255 + 0.5).astype(np.uint8))
        if t.shape[0] != h:
            raise InputError("side_by_side", f"expected images of height {h}, got {t.shape[0]}")
        scale = max(h / 512.0, 0.3)
        cv2.putText(t, label, (8, int(24 * scale) + 4), cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), 3, cv2.LINE_AA)
        cv2.putText(t, label, (8, int(24 * scale) + 4), cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 255), 1,
                    cv2.LINE_AA)
        tiles += [t, np.full((h, gap, 3), 255, np.uint8)]
    return np.concatenate(tiles[:-1], axis=1)
