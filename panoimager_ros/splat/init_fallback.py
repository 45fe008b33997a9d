"""Fallback depth for the directions the prior could not measure, so the initial model is complete.

The initial Gaussians come from the confident prior depth (:mod:`.model`). Densification only
refines where Gaussians already are, so a direction without any stays empty (black) for good:
in a weak-parallax scan (a robot turning in place with a few cm of wobble) that is every wall.
Here every *unconfident* pixel of every captured view gets a fallback depth, chosen per region
(:class:`FallbackKind`), in this order:

1. ``PROPAGATED`` — within ``propagate_px`` pixels of confident depth of the same view, the
   confident depth inpainted into the gap (Telea);
2. ``LAYOUT`` — a room-layout prior: the floor and ceiling planes at the median height of the
   confident points seen steeply downward / upward (normal = the panoramas' "up", the mean of
   their optical -y axes), walls on a vertical cylinder around the panorama whose radius per
   azimuth sector is the WALL_QUANTILE quantile of the horizontal distances of the confident
   points in that sector (walls bound the room; the floor's and ceiling's confident points reach
   their intersections with the walls). A ray takes the nearer of its plane and the wall;
3. ``FAR`` — directions above ``min_elevation_deg`` when no ceiling was seen: on a background
   sphere of radius ``far_factor`` x the median confident depth (sky, distant outdoors);
4. ``SHELL`` — anything else: the median confident depth (the pure-rotation shell).

These points only seed Gaussians: the views' depth and confidence are untouched, so the depth
anchor L_d, L_g and L_a never pull towards them (they carry no confidence) and L_c moves them
freely. World and units are the fit's (normalised) world.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from panoimager_ros.core.errors import ConfigError
from panoimager_ros.geometry.pinhole import pixel_rays
from panoimager_ros.geometry.se3 import invert_pose
from panoimager_ros.prior.layout_walls import WallFacets, sector_axes

SECTORS = 16  # azimuth sectors of the wall cylinder
MIN_PLANE_POINTS = 30  # confident points needed to place a floor / ceiling plane or a wall sector
WALL_QUANTILE = 0.9  # walls bound the room: a sector's wall lies at this quantile of its points' distances
STEEP_DEG = 45.0  # points seen this far below / above the horizon measure the floor / ceiling


class FallbackKind(enum.IntEnum):
    """Where a pixel's initial depth came from."""

    CONFIDENT = 0  # the prior's confident depth (not a fallback)
    PROPAGATED = 1  # inpainted from confident neighbours of the same view
    LAYOUT = 2  # floor / ceiling planes and wall cylinder
    FAR = 3  # background sphere
    SHELL = 4  # median-depth shell
    FACET = 5  # a swept wall facet (prior/layout_walls.py)


@dataclass
class InitFallback:
    """How the initialisation fills the directions without confident depth (``splat.fallback.*``)."""

    enabled: bool = True  # give every direction of every captured view initial Gaussians (off: confident only)
    propagate_px: int = 6  # pixels this close to confident depth (same view) take its inpainted depth; 0 = off
    layout: bool = True  # floor / ceiling planes and walls from the confident depth (needs TrainView.world_up)
    far_sphere: bool = True  # upward directions, when no ceiling is seen, go on a background sphere
    far_factor: float = 30.0  # background-sphere radius = this x the median confident depth
    min_elevation_deg: float = 10.0  # floor / ceiling / sky only this far from the horizon (walls in between)
    share: float = 0.5  # fallback Gaussians get the budget in proportion to their pixels, at most this fraction
    #   (a fixed half took detail from well-measured scans: -0.3 dB captured on the orbit, fast)

    def __post_init__(self) -> None:  # validated on construction (and by config_tree.revalidate)
        self.validate()

    def validate(self) -> None:
        """Raise ConfigError (full dotted key) on an out-of-range setting."""
        if not isinstance(self.propagate_px, int) or self.propagate_px < 0:
            raise ConfigError("fallback.propagate_px", f"must be an integer >= 0, got {self.propagate_px!r}")
        if not (math.isfinite(self.far_factor) and self.far_factor > 1.0):
            raise ConfigError("fallback.far_factor", f"must be > 1, got {self.far_factor}")
        if not 0.0 <= self.min_elevation_deg < 90.0:
            raise ConfigError("fallback.min_elevation_deg", f"must lie in [0, 90), got {self.min_elevation_deg}")
        if not 0.0 < self.share < 1.0:
            raise ConfigError("fallback.share", f"must lie in (0, 1), got {self.share}")


@dataclass
class _Layout:
    """Room layout in the fit's world."""

    up: np.ndarray | None  # (3,) unit, or None (no layout)
    floor: float | None  # floor height along up, or None
    ceiling: float | None  # ceiling height along up, or None
    median_depth: float  # median confident ray depth
    points: np.ndarray  # (M, 3) confident world points (a subsample)


def _confident(v: Any, conf_threshold: float) -> np.ndarray:  # -> (h, w) bool
    d = np.asarray(v.depth, np.float64) if v.depth is not None else None
    if d is None:
        return np.zeros(np.asarray(v.image).shape[:2], bool)
    ok = np.isfinite(d) & (d > 0)
    if v.depth_conf is not None:
        ok &= np.asarray(v.depth_conf, np.float64) >= conf_threshold
    return ok


def _view_geometry(v: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(centre (3,), unit world dirs (h, w, 3), |K^-1 (u, v, 1)| (h, w)) of a pinhole view."""
    world_from_cam = invert_pose(np.asarray(v.cam_from_world, np.float64))
    h, w = np.asarray(v.image).shape[:2]
    rays = pixel_rays(np.asarray(v.K, np.float64), h, w)
    norm = np.linalg.norm(rays, axis=-1)
    return world_from_cam[:3, 3], (rays / norm[..., None]) @ world_from_cam[:3, :3].T, norm


def estimate_layout(views: Sequence[Any], conf_threshold: float, use_layout: bool,
                    rng: np.random.Generator, max_points: int = 20000) -> _Layout:
    """Median depth, up direction, floor / ceiling heights from the confident depth of the views."""
    pts, depths, elev = [], [], []
    ups = [np.asarray(v.world_up, np.float64) for v in views if getattr(v, "world_up", None) is not None]
    up = None
    if ups and use_layout:
        m = np.mean(ups, axis=0)
        up = m / np.linalg.norm(m) if np.linalg.norm(m) > 1e-6 else None
    for v in views:
        ok = _confident(v, conf_threshold)
        if not ok.any():
            continue
        c, dirs, norm = _view_geometry(v)
        t = np.asarray(v.depth, np.float64)[ok] * norm[ok]
        p = c + t[:, None] * dirs[ok]
        pts.append(p)
        depths.append(t)
        if up is not None:
            elev.append(np.degrees(np.arcsin(np.clip(dirs[ok] @ up, -1, 1))))
    if not pts:
        return _Layout(up, None, None, 0.0, np.zeros((0, 3)))
    p, t = np.concatenate(pts), np.concatenate(depths)
    floor = ceiling = None
    if up is not None:
        e, hgt = np.concatenate(elev), p @ up
        if int((e < -STEEP_DEG).sum()) >= MIN_PLANE_POINTS:
            floor = float(np.median(hgt[e < -STEEP_DEG]))
        if int((e > STEEP_DEG).sum()) >= MIN_PLANE_POINTS:
            ceiling = float(np.median(hgt[e > STEEP_DEG]))
    if len(p) > max_points:
        p = p[rng.choice(len(p), max_points, replace=False)]
    return _Layout(up, floor, ceiling, float(np.median(t)), p)


Walls = tuple[np.ndarray, np.ndarray, np.ndarray]  # radii (SECTORS,), azimuth axes a1 (3,), a2 (3,)


def _sector(horiz: np.ndarray, a1: np.ndarray, a2: np.ndarray) -> np.ndarray:  # (K, 3) -> (K,) int
    return (((np.arctan2(horiz @ a2, horiz @ a1) + math.pi) / (2 * math.pi)) * SECTORS).astype(int) % SECTORS


def _wall_radii(layout: _Layout, centre: np.ndarray) -> Walls | None:
    """Wall distance per azimuth sector around ``centre``: a high quantile of the points' horizontal distances."""
    if layout.up is None or len(layout.points) < MIN_PLANE_POINTS:
        return None
    rel = layout.points - centre
    horiz = rel - np.outer(rel @ layout.up, layout.up)
    dist = np.linalg.norm(horiz, axis=1)
    a1, a2 = sector_axes(layout.up)
    sector = _sector(horiz, a1, a2)
    glob = float(np.quantile(dist, WALL_QUANTILE))
    radii = np.full(SECTORS, glob)
    for s in range(SECTORS):
        sel = dist[sector == s]
        if len(sel) >= MIN_PLANE_POINTS:
            radii[s] = max(float(np.quantile(sel, WALL_QUANTILE)), layout.median_depth * 0.5)
    return radii, a1, a2


def _layout_depth(layout: _Layout, centre: np.ndarray, dirs: np.ndarray, cfg: InitFallback,
                  walls: Walls | None, facets: WallFacets | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(ray depth (K,), kind (K,)) of unit world dirs (K, 3) from ``centre`` by the layout / far / shell rules.

    With ``facets``, a wall ray that meets its sector's facet takes it instead of the cylinder.
    """
    t = np.full(len(dirs), layout.median_depth)
    kind = np.full(len(dirs), int(FallbackKind.SHELL))
    if layout.up is None:
        return t, kind
    s_el = dirs @ layout.up  # sin(elevation)
    low = math.sin(math.radians(cfg.min_elevation_deg))
    h_c = float(centre @ layout.up)
    if walls is not None and cfg.layout:
        radii, a1, a2 = walls
        horiz = dirs - np.outer(s_el, layout.up)
        cos_el = np.maximum(np.linalg.norm(horiz, axis=1), 1e-6)
        t_wall = radii[_sector(horiz, a1, a2)] / cos_el
        kind[:] = int(FallbackKind.LAYOUT)
        met = np.zeros(len(dirs), bool)
        if facets is not None:
            t_facet, met = facets.ray_depth(centre, dirs)
            t_wall = np.where(met, t_facet, t_wall)
        t = np.where(np.abs(s_el) < 0.999, t_wall, t)
        for plane, sign in ((layout.floor, -1.0), (layout.ceiling, 1.0)):
            if plane is None or sign * (plane - h_c) <= 0:
                continue
            hit = sign * s_el > low
            t_plane = (plane - h_c) / np.where(hit, s_el, 1.0)
            met &= ~(hit & (t_plane < t_wall))  # the floor / ceiling comes first: a LAYOUT ray
            t = np.where(hit, np.minimum(t_plane, t_wall), t)
        kind[met] = int(FallbackKind.FACET)
    if cfg.far_sphere and layout.ceiling is None:
        sky = s_el > low
        t = np.where(sky, cfg.far_factor * layout.median_depth, t)
        kind = np.where(sky, int(FallbackKind.FAR), kind)
    return t, kind


def _propagated(v: Any, ok: np.ndarray, px: int) -> np.ndarray:  # -> (h, w) z-depth, 0 where not propagated
    if px <= 0 or not ok.any() or ok.all():
        return np.zeros(ok.shape)
    dist = cv2.distanceTransform((~ok).astype(np.uint8), cv2.DIST_L2, 3)
    near = (~ok) & (dist <= px)
    if not near.any():
        return np.zeros(ok.shape)
    depth = np.where(ok, np.asarray(v.depth, np.float64), 0.0).astype(np.float32)
    filled = cv2.inpaint(depth, (~ok).astype(np.uint8), 3, cv2.INPAINT_TELEA).astype(np.float64)
    return np.where(near & np.isfinite(filled) & (filled > 0), filled, 0.0)


def fallback_points(views: Sequence[Any], conf_threshold: float, cfg: InitFallback, rng: np.random.Generator,
                    walls: WallFacets | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World points (M, 3), colours (M, 3) and FallbackKind (M,) for every unconfident pixel of the views.

    Pixels whose ``pixel_weight`` is 0 (outside the panorama) get none. ``walls``: swept wall facets
    in the views' world, used where a wall ray meets one (``FACET``).
    """
    layout = estimate_layout(views, conf_threshold, cfg.layout, rng)
    if layout.median_depth <= 0:
        return np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, np.int64)
    pts, cols, kinds = [], [], []
    walls_cache: dict[tuple[float, ...], Walls | None] = {}
    for v in views:
        ok = _confident(v, conf_threshold)
        todo = ~ok
        if v.pixel_weight is not None:
            todo &= np.asarray(v.pixel_weight, np.float64) > 0
        if not todo.any():
            continue
        c, dirs, norm = _view_geometry(v)
        key = tuple(np.round(c, 6))
        if key not in walls_cache:
            walls_cache[key] = _wall_radii(layout, c)
        prop = _propagated(v, ok, cfg.propagate_px) * norm  # ray depth
        t, kind = _layout_depth(layout, c, dirs[todo], cfg, walls_cache[key], walls)
        use_prop = prop[todo] > 0
        t = np.where(use_prop, prop[todo], t)
        kind = np.where(use_prop, int(FallbackKind.PROPAGATED), kind)
        pts.append(c + t[:, None] * dirs[todo])
        cols.append(np.asarray(v.image, np.float64)[todo])
        kinds.append(kind)
    if not pts:
        return np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, np.int64)
    return np.concatenate(pts), np.clip(np.concatenate(cols), 0.0, 1.0), np.concatenate(kinds).astype(np.int64)


def kind_counts(kinds: np.ndarray) -> dict[str, int]:
    """How many points of each FallbackKind (names lower-case)."""
    return {k.name.lower(): int((kinds == int(k)).sum()) for k in FallbackKind}
