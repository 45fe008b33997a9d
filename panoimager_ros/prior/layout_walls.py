"""The walls of a scan in place, swept as one vertical facet per azimuth sector (the fit's fallback layout).

A robot that turns in place with a few centimetres of wobble gives the classical prior confident
depth on near objects only: after the pose pass re-measures it, a few per cent of the walls' band
is confident, and the initial model's fallback (``splat/init_fallback.py``) places the walls on a
cylinder through the farthest confident points, at 0.4-0.9 of their distance (BENCHMARKS §8.7; the
facets' effect on the fit: §8.8).
A wall is a plane, so its whole patch of directions can vote for one distance, as the floor and
the ceiling do in ``prior/layout_planes.py``: thousands of pixels resolve a parallax of a pixel or
two that no single window can.

:func:`sweep_layout_walls`: around the panoramas' mean centre the horizon is cut into ``sectors``
azimuth sectors. In each, every candidate facet (its normal turned by up to ``max_yaw_deg`` from the
sector's middle, its distance log-spaced in ``[near, far]`` x ``reference_distance``, then refined
around the best) is scored by the mean windowed ZNCC of every panorama's sector directions (within
``max_elevation_deg`` of the horizon) warped through it into every other panorama. Only the
sector's columns are warped, so a sector costs a fraction of a panorama. A facet is accepted when
it scores ``min_zncc`` and stands ``min_contrast`` above the median candidate; the fit's fallback
then puts the walls' unmeasured pixels on it (:meth:`WallFacets.ray_depth`). ROS-free; numpy, cv2.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import cv2
import numpy as np

from panoimager_ros.core.errors import ConfigError
from panoimager_ros.geometry.erp import erp_directions
from panoimager_ros.prior.layout_planes import (
    judge_sweep,
    no_parallax_reason,
    scan_up,
    sweep_poses,
    validate_sweep,
    zncc_masked,
)
from panoimager_ros.prior.planesweep import to_gray

MIN_FACING = 0.2  # a ray meets a facet only where cos(ray, normal) exceeds this (grazing rays keep the cylinder)


@dataclass
class LayoutWallsConfig:
    """``splat.pose_refine.pre_pass.layout_walls``: the wall sweep of a scan whose depth was re-measured."""

    enabled: bool = True  # sweep wall facets after the pose pass; the fit's fallback puts the walls on them
    sectors: int = 8  # azimuth sectors around the panoramas' mean centre, one facet each
    max_elevation_deg: float = 40.0  # directions this close to the horizon belong to the walls
    height: int = 256  # ERP height the panoramas are swept at (W = 2 H)
    num_distances: int = 16  # coarse candidates per orientation, log-spaced in [near, far] x the reference
    refine_distances: int = 7  # candidates between the best coarse one's neighbours
    near: float = 0.2  # nearest candidate, as a fraction of the reference distance (median confident depth)
    far: float = 3.0  # farthest candidate, as a multiple of it
    max_yaw_deg: float = 20.0  # facet normals turned up to this far from the sector's middle ...
    yaw_steps: int = 3  # ... in this many steps (odd: the middle itself is one)
    zncc_window: int = 7  # ZNCC window (pixels, odd)
    min_zncc: float = 0.5  # the best facet's mean ZNCC must reach this ...
    min_contrast: float = 0.15  # ... and exceed the median candidate's by this (else: no parallax to measure)
    min_parallax_px: float = 0.5  # no sweep when the largest baseline, seen from half the reference distance,
    #   spans fewer sweep pixels than this (an exact rotation)

    def __post_init__(self) -> None:  # validated on construction (and by config_tree.revalidate)
        self.validate()

    def validate(self) -> None:
        """Raise ConfigError naming the first bad field (full dotted key)."""
        key = "splat.pose_refine.pre_pass.layout_walls."
        validate_sweep(self, key, {"sectors": 3, "height": 16, "num_distances": 3, "refine_distances": 3,
                                   "zncc_window": 3, "yaw_steps": 1},
                       ("max_elevation_deg", "max_yaw_deg", "min_zncc", "min_contrast"))
        if self.yaw_steps % 2 == 0:
            raise ConfigError(key + "yaw_steps", f"expected an odd number, got {self.yaw_steps}")
        if not 5.0 <= self.max_elevation_deg <= 80.0:
            raise ConfigError(key + "max_elevation_deg", f"expected a number in [5, 80], got {self.max_elevation_deg}")
        if not 0.0 <= self.max_yaw_deg < 60.0:
            raise ConfigError(key + "max_yaw_deg", f"expected a number in [0, 60), got {self.max_yaw_deg}")


@dataclass(eq=False)  # holds arrays: == is identity
class WallFacet:
    """Sector ``sector``'s wall: the plane ``normal . X = normal . centre + distance``, or None and why."""

    sector: int
    normal: np.ndarray  # (3,) unit, horizontal, pointing away from the centre
    distance: float | None  # in the poses' units; None = not accepted
    score: float  # mean ZNCC of the best candidate
    contrast: float  # best score - median candidate score
    why: str | None = None  # why no facet was accepted

    def as_dict(self) -> dict[str, Any]:
        """The facet as report.json gives it (``splat.pose_pass.layout_walls.facets``)."""
        return {"sector": self.sector, "distance": None if self.distance is None else round(self.distance, 5),
                "score": round(self.score, 4), "contrast": round(self.contrast, 4), "why": self.why}


@dataclass(eq=False)  # holds arrays: == is identity
class WallFacets:
    """The scan's up (3,), its mean centre (3,), the sectors' azimuth axes a1, a2 (3,) and one facet per sector.

    Sector k is centred on the horizontal direction ``cos(2 pi k / S) a1 + sin(2 pi k / S) a2``.
    """

    up: np.ndarray
    centre: np.ndarray
    a1: np.ndarray
    a2: np.ndarray
    sectors: int
    facets: list[WallFacet] = field(default_factory=list)  # facets[k].sector == k, or empty (no sweep)
    why: str | None = None  # why no sweep ran

    def accepted(self) -> list[WallFacet]:
        """The facets with a distance."""
        return [f for f in self.facets if f.distance is not None]

    def scaled(self, s: float) -> WallFacets:
        """The same facets in the world x' = s x (centre and distances multiply by s)."""
        facets = [replace(f, distance=None if f.distance is None else f.distance * s) for f in self.facets]
        return replace(self, centre=self.centre * s, facets=facets)

    def sector_of(self, dirs: np.ndarray) -> np.ndarray:  # (K, 3) -> (K,) int
        """The sector of each direction's horizontal part."""
        phi = np.arctan2(dirs @ self.a2, dirs @ self.a1)
        return np.round(phi / (2 * math.pi / self.sectors)).astype(int) % self.sectors

    def ray_depth(self, origin: np.ndarray, dirs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(ray depth (K,), met (K,) bool) of unit world ``dirs`` (K, 3) from ``origin`` (3,) to their sectors' facets.

        A ray meets its facet where the facet was accepted, it faces it (cos > MIN_FACING) and the hit
        lies ahead; elsewhere ``met`` is False and the depth 0.
        """
        t = np.zeros(len(dirs))
        met = np.zeros(len(dirs), bool)
        if not self.facets:
            return t, met
        sector = self.sector_of(dirs)
        for f in self.accepted():
            sel = sector == f.sector
            den = dirs[sel] @ f.normal
            hit = (float(f.normal @ self.centre) + float(f.distance or 0.0) - float(f.normal @ origin)) \
                / np.where(den > MIN_FACING, den, 1.0)
            ok = (den > MIN_FACING) & (hit > 0)
            idx = np.flatnonzero(sel)
            t[idx[ok]] = hit[ok]
            met[idx[ok]] = True
        return t, met

    def as_dict(self) -> dict[str, Any]:
        """report.json's ``splat.pose_pass.layout_walls``."""
        return {"sectors": self.sectors, "accepted": len(self.accepted()), "why": self.why,
                "facets": [f.as_dict() for f in self.facets]}


def sector_axes(up: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two horizontal unit axes (a1, a2), a2 = up x a1, fixed by ``up`` alone."""
    a1 = np.cross(up, [1.0, 0.0, 0.0] if abs(up[0]) < 0.9 else [0.0, 1.0, 0.0])
    a1 /= np.linalg.norm(a1)
    return a1, np.cross(up, a1)


def sweep_layout_walls(images: Sequence[np.ndarray], world_from_cams: Sequence[np.ndarray],
                       reference_distance: float, cfg: LayoutWallsConfig) -> WallFacets:
    """One wall facet per sector of uint8 ERP ``images[i]`` taken at ``world_from_cams[i]`` (4, 4); see the module."""
    poses = sweep_poses("layout walls", images, world_from_cams, reference_distance)
    up = scan_up(poses)
    a1, a2 = sector_axes(up)
    out = WallFacets(up, np.mean([p[:3, 3] for p in poses], axis=0), a1, a2, cfg.sectors)
    out.why = no_parallax_reason(poses, reference_distance, cfg.height, cfg.min_parallax_px)
    if out.why is not None:
        return out
    grays = [to_gray(im, cfg.height) / np.float32(255.0) for im in images]  # (H, 2H) in [0, 1]
    dirs = [erp_directions(cfg.height, 2 * cfg.height).astype(np.float64) @ p[:3, :3].T for p in poses]  # (H, W, 3)
    sectors = [_sector_map(d, out, cfg.max_elevation_deg) for d in dirs]
    coarse = reference_distance * np.exp(np.linspace(math.log(cfg.near), math.log(cfg.far), cfg.num_distances))
    out.facets = [_sweep_sector(k, out, grays, dirs, sectors, poses, coarse, cfg) for k in range(cfg.sectors)]
    return out


def _sector_map(dirs: np.ndarray, walls: WallFacets, max_elevation_deg: float) -> np.ndarray:  # (H, W, 3) -> (H, W)
    """Each direction's sector, -1 outside the walls' band (more than ``max_elevation_deg`` from the horizon)."""
    band = np.abs(dirs @ walls.up) < math.sin(math.radians(max_elevation_deg))
    return np.where(band, walls.sector_of(dirs.reshape(-1, 3)).reshape(band.shape), -1)


@dataclass(eq=False)  # holds arrays: == is identity
class _Patch:
    """One panorama's view of one sector: the crop's rows and (wrapped) columns, its directions and mask."""

    origin: np.ndarray  # (3,) the panorama's centre
    dirs: np.ndarray  # (h, w, 3) world directions
    mask: np.ndarray  # (h, w) bool: in the sector, within max_elevation_deg of the horizon
    ref: np.ndarray  # (h, w) the panorama's grey crop


def _patch(gray: np.ndarray, dirs: np.ndarray, sectors: np.ndarray, origin: np.ndarray, k: int,
           pad: int) -> _Patch | None:
    mask = sectors == k  # (H, W)
    if not mask.any():
        return None
    rows = np.flatnonzero(mask.any(axis=1))
    rsl = slice(max(int(rows[0]) - pad, 0), min(int(rows[-1]) + pad + 1, mask.shape[0]))
    cols = _wrapped_span(mask.any(axis=0), pad)
    return _Patch(origin, dirs[rsl][:, cols], mask[rsl][:, cols], gray[rsl][:, cols])


def _wrapped_span(used: np.ndarray, pad: int) -> np.ndarray:  # (W,) bool -> column indices, contiguous mod W
    """The shortest run of columns, modulo W, holding every used one, ``pad`` more on each side."""
    idx = np.flatnonzero(used)
    w = len(used)
    gaps = np.diff(np.r_[idx, idx[0] + w])  # the gap after each used column
    g = int(np.argmax(gaps))
    start = int(idx[(g + 1) % len(idx)])
    length = (int(idx[g]) - start) % w + 1
    return np.arange(start - pad, start + length + pad) % w


def _sweep_sector(k: int, walls: WallFacets, grays: list[np.ndarray], dirs: list[np.ndarray], sectors: list[np.ndarray],
                  poses: list[np.ndarray], coarse: np.ndarray, cfg: LayoutWallsConfig) -> WallFacet:
    """Sector k's best facet over the yaws and ``coarse`` distances, refined in distance; accepted or why not."""
    phi = 2 * math.pi * k / cfg.sectors
    mid = math.cos(phi) * walls.a1 + math.sin(phi) * walls.a2
    side = np.cross(walls.up, mid)
    patches = [_patch(g, d, s, p[:3, 3], k, cfg.zncc_window // 2) for g, d, s, p in zip(grays, dirs, sectors, poses)]
    yaws = np.radians(np.linspace(-cfg.max_yaw_deg, cfg.max_yaw_deg, cfg.yaw_steps))
    normals = [math.cos(b) * mid + math.sin(b) * side for b in yaws]
    scores = np.array([[_score(patches, grays, poses, n, float(n @ walls.centre) + r, cfg.height, cfg.zncc_window)
                        for r in coarse] for n in normals])  # (yaws, distances)
    y, i = (int(a) for a in np.unravel_index(int(np.argmax(scores)), scores.shape))
    n = normals[y]
    offset = float(n @ walls.centre)
    pick = judge_sweep(coarse, scores, i, lambda r: _score(patches, grays, poses, n, offset + r, cfg.height,
                                                           cfg.zncc_window), cfg.refine_distances, cfg, "facet")
    return WallFacet(k, n, *pick)


def _score(patches: list[_Patch | None], grays: list[np.ndarray], poses: list[np.ndarray], normal: np.ndarray,
           offset: float, height: int, window: int) -> float:
    """Mean windowed ZNCC of every ordered pair's warp of its sector patch through ``normal . X = offset``."""
    total, count = 0.0, 0
    for i, pa in enumerate(patches):
        if pa is None:
            continue
        den = pa.dirs @ normal
        t = (offset - float(normal @ pa.origin)) / np.where(den > MIN_FACING, den, 1.0)
        valid = pa.mask & (den > MIN_FACING) & (t > 0)
        if not valid.any():
            continue
        pts = (pa.origin + t[..., None] * pa.dirs).astype(np.float32)  # (h, w, 3)
        for j, other in enumerate(poses):
            if j == i:
                continue
            u, v = _erp_pixel((pts - other[:3, 3].astype(np.float32)) @ other[:3, :3].astype(np.float32), height)
            warped = cv2.remap(grays[j], u, v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
            z, ok = zncc_masked(pa.ref, warped, valid, window)
            total += float(z[ok].sum())
            count += int(ok.sum())
    return total / count if count else -1.0


def _erp_pixel(local: np.ndarray, height: int) -> tuple[np.ndarray, np.ndarray]:  # (h, w, 3) -> 2 x (h, w) f32
    """Fractional ERP pixel (u, v) of camera-frame vectors (any length), as ``geometry.erp.dir_to_pixel``
    computes it, in float32 and without normalising (a sweep's hot loop); u may lie outside [0, W): the
    remap wraps it.
    """
    x, y, z = local[..., 0], local[..., 1], local[..., 2]
    u = (np.arctan2(x, z) + np.float32(math.pi)) * np.float32(height / math.pi) - np.float32(0.5)
    v = (np.float32(math.pi / 2) - np.arctan2(-y, np.hypot(x, z))) * np.float32(height / math.pi) - np.float32(0.5)
    return u, v
