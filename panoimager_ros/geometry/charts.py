"""Tangent-space charts: ERP panorama (Ω1) <-> overlapping perspective charts (Ω2).

A panorama is cut into ``N_v`` square pinhole charts that share its optical
centre. Chart ``i`` has the rotation ``pano_from_chart[i]`` (3, 3):
``X_pano_optical = R_i @ X_chart_optical``. Every chart frame is OpenCV optical;
its x axis points towards increasing ERP longitude ("right" in the panorama)
and its y axis towards decreasing latitude ("down"), so an equator chart is
upright. Pole charts use the longitude-0 right vector (x = pano +x).

Default layout (``ChartSampling.RINGS``, 18 charts), longitudes in degrees,
lon 0 = panorama +z, lon +90 = +x:

* 8 charts on the equator at lon = 0, 45, ..., 315;
* 4 charts at lat +45 at lon = 22.5, 112.5, 202.5, 292.5 (offset half an
  equator step, so they sit above the gaps between equator charts);
* 4 charts at lat -45 at the same longitudes;
* 2 pole charts (lat +90 and -90).

Coverage: with this layout the minimum square field of view that sees every
direction is about 71.8 deg (bisection on 200k Fibonacci directions with
:func:`coverage_count`, 256 px charts; see test_charts.py). The default
``fov_deg = 90`` (the paper's target FoV) covers 100% of the sphere with every
direction seen by at least 2 charts and equator neighbours overlapping by 45 deg.

Back-projection (:func:`blend_to_erp`) uses inverse mapping: each ERP pixel
direction is projected into every chart and the chart is sampled bilinearly,
weighted by the Gaussian confidence ``W_i`` of the paper (sigma = 0.25 in
normalised chart coordinates).
"""

from __future__ import annotations

import enum
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from panoimager_ros.core.errors import ConfigError, InputError
from panoimager_ros.core.types import Chart
from panoimager_ros.geometry.erp import check_erp_shape, dir_to_pixel, erp_directions, sample_erp
from panoimager_ros.geometry.pinhole import intrinsics_from_fov, pixel_rays

_RINGS_COUNT = 18  # the RINGS layout is defined for exactly this many charts
_GOLDEN_ANGLE = np.pi * (3.0 - np.sqrt(5.0))


class ChartSampling(enum.Enum):
    """How the chart directions are placed on the sphere."""

    RINGS = "rings"  # 8 equator + 4 at +45 + 4 at -45 + 2 poles (18 charts only)
    FIBONACCI = "fibonacci"  # any count, near-uniform Fibonacci-sphere directions


class Interp(enum.Enum):
    """Interpolation of ERP <-> chart resampling."""

    BILINEAR = "bilinear"  # bilinear, seam-wrapped / pole-reflected
    NEAREST = "nearest"  # nearest pixel centre


@dataclass
class ChartConfig:
    """How a panorama is cut into perspective charts."""

    num_charts: int = 18  # N_v viewing directions (RINGS requires 18)
    sampling: ChartSampling = ChartSampling.RINGS  # layout of the viewing directions
    fov_deg: float = 90.0  # square chart FoV (deg); RINGS needs >= ~71.8 for full coverage
    size: int = 160  # chart width = height, pixels (the default preset; fast 96, quality 256)
    blend_sigma: float = 0.25  # Gaussian blending sigma in normalised chart coords [-1, 1]

    def __post_init__(self) -> None:
        if not isinstance(self.sampling, ChartSampling):
            raise ConfigError("charts.sampling", f"expected a ChartSampling, got {self.sampling!r}")
        if int(self.num_charts) < 1:
            raise ConfigError("charts.num_charts", f"must be >= 1, got {self.num_charts}")
        if self.sampling is ChartSampling.RINGS and self.num_charts != _RINGS_COUNT:
            raise ConfigError(
                "charts.num_charts",
                f"RINGS sampling is defined for {_RINGS_COUNT} charts, got {self.num_charts}; use FIBONACCI",
            )
        if not 0.0 < float(self.fov_deg) < 180.0:
            raise ConfigError("charts.fov_deg", f"must lie in (0, 180), got {self.fov_deg}")
        if int(self.size) < 8:
            raise ConfigError("charts.size", f"must be >= 8 pixels, got {self.size}")
        if not float(self.blend_sigma) > 0.0:
            raise ConfigError("charts.blend_sigma", f"must be > 0, got {self.blend_sigma}")


# ------------------------------------------------------------------ layout

def _chart_lonlat(cfg: ChartConfig) -> tuple[np.ndarray, np.ndarray]:
    """Viewing directions as (lon, lat) radians, each (N,)."""
    if cfg.sampling is ChartSampling.RINGS:
        lon_eq = np.arange(8) * 45.0
        lon_ring = 22.5 + np.arange(4) * 90.0
        lon = np.concatenate([lon_eq, lon_ring, lon_ring, [0.0, 0.0]])
        lat = np.concatenate([np.zeros(8), np.full(4, 45.0), np.full(4, -45.0), [90.0, -90.0]])
        return np.radians(lon), np.radians(lat)
    i = np.arange(cfg.num_charts, dtype=np.float64)
    lat = np.arcsin(1.0 - (2.0 * i + 1.0) / cfg.num_charts)
    lon = np.mod(i * _GOLDEN_ANGLE + np.pi, 2.0 * np.pi) - np.pi
    return lon, lat


def chart_rotations(cfg: ChartConfig) -> np.ndarray:
    """(N, 3, 3) pano_from_chart rotations: ``X_pano_optical = R @ X_chart_optical``."""
    lon, lat = _chart_lonlat(cfg)
    cl, sl, cb, sb = np.cos(lon), np.sin(lon), np.cos(lat), np.sin(lat)
    z = np.stack([cb * sl, -sb, cb * cl], axis=-1)  # viewing direction (ERP convention)
    x = np.stack([cl, np.zeros_like(cl), -sl], axis=-1)  # d/dlon, horizontal "right"
    y = np.cross(z, x)  # "down" (towards decreasing latitude)
    return np.stack([x, y, z], axis=-1)


def chart_intrinsics(cfg: ChartConfig) -> np.ndarray:
    """(3, 3) K shared by all charts of ``cfg`` (square, centred principal point)."""
    return intrinsics_from_fov(cfg.fov_deg, cfg.size, cfg.size)


# --------------------------------------------------------- ERP -> pinhole

def _rotation_of(pano_from_cam: np.ndarray, name: str = "pano_from_cam") -> np.ndarray:
    """Accept a (3, 3) rotation or a (4, 4) pose (its rotation part is used)."""
    m = np.asarray(pano_from_cam, dtype=np.float64)
    if m.shape not in ((3, 3), (4, 4)):
        raise InputError(name, f"expected a (3, 3) rotation or (4, 4) pose, got shape {m.shape}")
    return m[:3, :3]


def _pano_rays(K: np.ndarray, pano_from_cam: np.ndarray, height: int, width: int) -> np.ndarray:
    """Ray (z = 1 in the camera) of every pinhole pixel, in the pano frame: (h, w, 3)."""
    return pixel_rays(np.asarray(K, dtype=np.float64), height, width) @ _rotation_of(pano_from_cam).T


def _sample_erp_nearest(erp: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Nearest-pixel ERP lookup (columns wrap, rows clamp), keeps the dtype."""
    h, w = erp.shape[:2]
    cols = np.mod(np.floor(u + 0.5).astype(np.int64), w)
    rows = np.clip(np.floor(v + 0.5).astype(np.int64), 0, h - 1)
    return erp[rows, cols]


def resample_erp_to_pinhole(
    erp: np.ndarray,  # (H, W) or (H, W, C)
    K: np.ndarray,  # (3, 3)
    pano_from_cam: np.ndarray,  # (3, 3) rotation (or (4, 4) pose; rotation used)
    height: int,
    width: int,
    interp: Interp = Interp.BILINEAR,
) -> np.ndarray:
    """Render a pinhole view of an ERP image from the panorama centre: float64 (h, w[, C])."""
    check_erp_shape(erp, "erp")
    u, v = dir_to_pixel(_pano_rays(K, pano_from_cam, height, width), erp.shape[1], erp.shape[0])
    if interp is Interp.NEAREST:
        return _sample_erp_nearest(erp, u, v).astype(np.float64)
    if interp is Interp.BILINEAR:
        return sample_erp(erp, u, v)
    raise InputError("interp", f"expected an Interp, got {interp!r}")


def erp_ray_depth_to_pinhole_z(
    erp_ray_depth: np.ndarray,  # (H, W) ray depth, 0 = unknown
    K: np.ndarray,  # (3, 3)
    pano_from_cam: np.ndarray,  # (3, 3) rotation (or (4, 4) pose; rotation used)
    height: int,
    width: int,
) -> np.ndarray:
    """ERP ray depth -> pinhole z-depth (h, w) float64; NEAREST sampling, 0 / non-finite -> 0."""
    d = np.asarray(erp_ray_depth, dtype=np.float64)
    if d.ndim != 2:
        raise InputError("erp_ray_depth", f"expected an (H, W) array, got shape {d.shape}")
    check_erp_shape(d, "erp_ray_depth")
    rays = _pano_rays(K, pano_from_cam, height, width)  # |ray| = ray length per unit z
    u, v = dir_to_pixel(rays, d.shape[1], d.shape[0])
    ray_depth = _sample_erp_nearest(d, u, v)
    ray_depth = np.where(np.isfinite(ray_depth) & (ray_depth > 0), ray_depth, 0.0)
    return ray_depth / np.linalg.norm(rays, axis=-1)


def decompose(image: np.ndarray, pano_index: int, cfg: ChartConfig) -> list[Chart]:
    """Cut an ERP RGB panorama (H, W, 3) into ``cfg.num_charts`` uint8 RGB charts."""
    check_erp_shape(image, f"panorama {pano_index}")
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise InputError(f"panorama {pano_index}", f"expected (H, W, 3) uint8 RGB, got {image.dtype} {image.shape}")
    rots = chart_rotations(cfg)
    K = chart_intrinsics(cfg)
    s = cfg.size
    rays = pixel_rays(K, s, s)  # (s, s, 3), chart frame
    pano_rays = np.einsum("nij,hwj->nhwi", rots, rays)  # (N, s, s, 3): all charts in one sample
    u, v = dir_to_pixel(pano_rays, image.shape[1], image.shape[0])
    px = sample_erp(image, u, v)  # (N, s, s, 3) float64
    px = np.clip(np.rint(px), 0, 255).astype(np.uint8)
    return [
        Chart(
            pano_index=pano_index,
            chart_index=i,
            image=px[i],
            K=K.copy(),
            pano_from_chart=rots[i].copy(),
            valid=np.ones((s, s), dtype=bool),
        )
        for i in range(len(rots))
    ]


# --------------------------------------------------------- pinhole -> ERP

def _normalised_coords(u: np.ndarray, v: np.ndarray, K: np.ndarray, height: int,
                       width: int) -> tuple[np.ndarray, np.ndarray]:
    """Pixel (u, v) -> chart coords in [-1, 1] (image borders at +-1, principal point at 0)."""
    return (u - K[0, 2]) / (0.5 * width), (v - K[1, 2]) / (0.5 * height)


def blend_weights(K: np.ndarray, height: int, width: int, sigma: float = 0.25) -> np.ndarray:
    """(h, w) Gaussian confidence ``exp(-||(u,v) - (u0,v0)||^2 / 2 sigma^2)`` in normalised coords."""
    if not sigma > 0:
        raise ConfigError("blend_sigma", f"must be > 0, got {sigma}")
    v, u = np.meshgrid(np.arange(height, dtype=np.float64), np.arange(width, dtype=np.float64), indexing="ij")
    un, vn = _normalised_coords(u, v, np.asarray(K, dtype=np.float64), height, width)
    return np.exp(-(un**2 + vn**2) / (2.0 * sigma**2))


def _project_dirs(dirs: np.ndarray, K: np.ndarray, pano_from_cam: np.ndarray, height: int,
                  width: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pano-frame directions (M, 3) -> chart pixel (u, v) and an inside mask, each (M,)."""
    cam = dirs @ _rotation_of(pano_from_cam)  # R^T d for every row
    z = cam[:, 2]
    front = z > 1e-9
    zs = np.where(front, z, 1.0)
    u = K[0, 0] * cam[:, 0] / zs + K[0, 1] * cam[:, 1] / zs + K[0, 2]
    v = K[1, 1] * cam[:, 1] / zs + K[1, 2]
    inside = front & (u >= -0.5) & (u <= width - 0.5) & (v >= -0.5) & (v <= height - 0.5)
    return u, v, inside


def _bilinear(img: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Bilinear sample of a pinhole image at (M,) pixels, border replicated: (M,) or (M, C)."""
    h, w = img.shape[:2]
    u = np.clip(u, 0.0, w - 1.0)
    v = np.clip(v, 0.0, h - 1.0)
    u0 = np.minimum(np.floor(u).astype(np.int64), w - 2) if w > 1 else np.zeros(u.shape, np.int64)
    v0 = np.minimum(np.floor(v).astype(np.int64), h - 2) if h > 1 else np.zeros(v.shape, np.int64)
    fu, fv = u - u0, v - v0
    u1, v1 = np.minimum(u0 + 1, w - 1), np.minimum(v0 + 1, h - 1)
    if img.ndim == 3:
        fu, fv = fu[:, None], fv[:, None]
    top = img[v0, u0] * (1 - fu) + img[v0, u1] * fu
    bottom = img[v1, u0] * (1 - fu) + img[v1, u1] * fu
    return top * (1 - fv) + bottom * fv


def _check_blend_inputs(images: Sequence[np.ndarray], Ks: Sequence[np.ndarray], pano_from_cams: Sequence[np.ndarray],
                        masks: Sequence[np.ndarray] | None) -> None:
    n = len(images)
    if n == 0 or len(Ks) != n or len(pano_from_cams) != n or (masks is not None and len(masks) != n):
        raise InputError("blend_to_erp", f"expected equal non-empty lists, got {n} images, {len(Ks)} Ks, "
                         f"{len(pano_from_cams)} poses, {None if masks is None else len(masks)} masks")
    shape = np.asarray(images[0]).shape
    for i, img in enumerate(images):
        if np.asarray(img).ndim != len(shape) or np.asarray(img).shape[2:] != shape[2:]:
            raise InputError(f"image {i}", f"expected the same channel layout as image 0 {shape}")
        if masks is not None and np.asarray(masks[i]).shape != np.asarray(img).shape[:2]:
            raise InputError(f"mask {i}", f"expected shape {np.asarray(img).shape[:2]}")


def blend_to_erp(
    images: list[np.ndarray],  # each (h_i, w_i) or (h_i, w_i, C)
    Ks: list[np.ndarray],  # each (3, 3)
    pano_from_cams: list[np.ndarray],  # each (3, 3) rotation (or (4, 4); rotation used)
    height: int,
    width: int,
    masks: list[np.ndarray] | None = None,  # each (h_i, w_i) bool / [0, 1] validity
    sigma: float = 0.25,
    eps: float = 1e-8,
) -> tuple[np.ndarray, np.ndarray]:
    """Gaussian-weighted fusion of charts onto the sphere.

    ``erp = sum_i W_i M_i I_i / (sum_i W_i M_i + eps)`` by inverse mapping: every ERP
    pixel direction is projected into each chart; masked charts are sampled as
    ``bilinear(M I) / bilinear(M)`` so invalid pixels never bleed in.
    Returns ``(erp float64 (H, W[, C]), weight_sum (H, W))``; weight 0 = not covered.
    """
    _check_blend_inputs(images, Ks, pano_from_cams, masks)
    if not sigma > 0:
        raise ConfigError("blend_sigma", f"must be > 0, got {sigma}")
    dirs = erp_directions(height, width).reshape(-1, 3)
    tail = np.asarray(images[0]).shape[2:]
    num = np.zeros((dirs.shape[0],) + tail)
    den = np.zeros(dirs.shape[0])
    for i, img in enumerate(images):
        img = np.asarray(img, dtype=np.float64)
        K = np.asarray(Ks[i], dtype=np.float64)
        h, w = img.shape[:2]
        u, v, inside = _project_dirs(dirs, K, pano_from_cams[i], h, w)
        idx = np.nonzero(inside)[0]
        u, v = u[idx], v[idx]
        un, vn = _normalised_coords(u, v, K, h, w)
        wgt = np.exp(-(un**2 + vn**2) / (2.0 * sigma**2))
        if masks is None:
            num[idx] += _bilinear(img, u, v) * (wgt[:, None] if img.ndim == 3 else wgt)
            den[idx] += wgt
            continue
        m = np.asarray(masks[i], dtype=np.float64)
        mi = m[..., None] * img if img.ndim == 3 else m * img
        wm = wgt * _bilinear(m, u, v)
        num[idx] += _bilinear(mi, u, v) * (wgt[:, None] if img.ndim == 3 else wgt)
        den[idx] += wm
    out = num / ((den + eps)[:, None] if num.ndim == 2 else den + eps)
    return out.reshape((height, width) + tail), den.reshape(height, width)


def coverage_count(cfg: ChartConfig, dirs: np.ndarray) -> np.ndarray:
    """(M,) number of charts of ``cfg`` whose image contains each pano direction of ``dirs`` (M, 3)."""
    d = np.asarray(dirs, dtype=np.float64)
    if d.ndim != 2 or d.shape[1] != 3:
        raise InputError("dirs", f"expected an (M, 3) array, got shape {d.shape}")
    K = chart_intrinsics(cfg)
    count = np.zeros(d.shape[0], dtype=np.int64)
    for r in chart_rotations(cfg):
        count += _project_dirs(d, K, r, cfg.size, cfg.size)[2]
    return count
