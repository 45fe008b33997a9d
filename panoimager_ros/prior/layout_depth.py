"""A planar room of a scan: floor, ceiling and one wall facet per azimuth sector, as one depth for any pose.

The planes are the types of :mod:`panoimager_ros.prior.layout_planes` and
:mod:`panoimager_ros.prior.layout_walls`; :func:`room_from_points` fits them to a map's points
(the photometric sweeps of those modules reject the floor of a real room whose sun patches moved
between captures: best mean ZNCC 0.16 on ZInD). :meth:`LayoutRoom.ray_depth` gives every ERP ray
of a pose the nearest of its hits (the floor below the horizon, the ceiling above, its sector's
facet), 0 where it meets none: a depth for textureless walls and floors that the map's own
Gaussians smear, for views far from any capture. ROS-free; numpy.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from panoimager_ros.core.errors import InputError
from panoimager_ros.geometry.erp import erp_directions
from panoimager_ros.prior.layout_planes import LayoutPlane, LayoutPlanes, PlaneSide, scan_up
from panoimager_ros.prior.layout_walls import WallFacet, WallFacets, sector_axes

MIN_ELEVATION_DEG = math.degrees(math.asin(1e-3))  # rays flatter than this never meet the floor or the ceiling


@dataclass(eq=False)  # holds arrays: == is identity
class LayoutRoom:
    """The swept floor / ceiling planes and wall facets of one scan, in the poses' frame."""

    planes: LayoutPlanes
    walls: WallFacets

    @property
    def has_geometry(self) -> bool:
        """True when at least one plane or facet was accepted."""
        return bool(self.planes.accepted() or self.walls.accepted())

    def summary(self) -> str:
        """One line: what was accepted."""
        sides = [p.side.value for p in self.planes.accepted()]
        return (f"{' + '.join(sides) or 'no floor / ceiling'}, {len(self.walls.accepted())} of "
                f"{self.walls.sectors} wall facets")

    def ray_depth(self, world_from_cam: np.ndarray, height: int) -> np.ndarray:
        """(height, 2 height) ERP ray depth at ``world_from_cam`` to the nearest accepted surface, 0 = none."""
        pose = np.asarray(world_from_cam, np.float64)
        if pose.shape != (4, 4):
            raise InputError("world_from_cam", f"expected a (4, 4) pose, got shape {pose.shape}")
        caps = self.planes.depth_maps([pose], height, MIN_ELEVATION_DEG)[0]  # the floor below, the ceiling above
        best = np.where(caps > 0, caps, np.inf)
        dirs = erp_directions(height, 2 * height).astype(np.float64) @ pose[:3, :3].T  # (h, 2h, 3) world
        t_wall, met = self.walls.ray_depth(pose[:3, 3], dirs.reshape(-1, 3))
        t_wall, met = t_wall.reshape(best.shape), met.reshape(best.shape)
        best = np.where(met & (t_wall < best), t_wall, best)
        return np.where(np.isfinite(best), best, 0.0)


STEEP_DEG = 50.0  # points this far below / above a camera's horizon are on the floor / ceiling
WALL_BAND_DEG = 30.0  # points this close to the mean centre's horizon are on the walls
MIN_POINTS = 50  # a plane or facet needs this many points


def _cap_distance(xyz: np.ndarray, centres: np.ndarray, up: np.ndarray, sign: float,
                  quantile: float) -> tuple[float | None, int]:
    """The ``quantile`` of the distances along ``sign * up`` from the cameras to the points seen steeply that way,
    and their count.
    """
    d = xyz[None, :, :] - centres[:, None, :]  # (C, N, 3)
    rise = sign * (d @ up)
    steep = rise > np.sin(np.radians(STEEP_DEG)) * np.maximum(np.linalg.norm(d, axis=-1), 1e-12)
    n = int(steep.sum())
    return (float(np.quantile(rise[steep], quantile)) if n >= MIN_POINTS else None), n


def room_from_points(xyz: np.ndarray, world_from_cams: Sequence[np.ndarray], sectors: int = 8,
                     quantile: float = 0.25, wall_quantile: float = 0.5) -> LayoutRoom:
    """A planar room fitted to the map's points ``xyz`` (N, 3): the floor and the ceiling at the ``quantile`` of
    the distances of the points seen steeply below / above the cameras, each sector's wall at the
    ``wall_quantile`` of its points near the horizon (along the sector's middle direction).
    """
    pts = np.asarray(xyz, np.float64).reshape(-1, 3)
    poses = [np.asarray(p, np.float64) for p in world_from_cams]
    up = scan_up(poses)
    centres = np.array([p[:3, 3] for p in poses])
    centre = centres.mean(0)
    planes = LayoutPlanes(up, centre)
    for side in PlaneSide:
        dist, n = _cap_distance(pts, centres, up, side.sign, quantile)
        planes.planes.append(LayoutPlane(side, dist, float(n), 0.0, None if dist else f"{n} points"))
    a1, a2 = sector_axes(up)
    walls = WallFacets(up, centre, a1, a2, sectors)
    rel = pts - centre
    horiz = rel - np.outer(rel @ up, up)
    flat = np.abs(rel @ up) < np.sin(np.radians(WALL_BAND_DEG)) * np.maximum(np.linalg.norm(rel, axis=1), 1e-12)
    sector = walls.sector_of(horiz / np.maximum(np.linalg.norm(horiz, axis=1, keepdims=True), 1e-12))
    for k in range(sectors):
        phi = 2 * np.pi * k / sectors
        normal = np.cos(phi) * a1 + np.sin(phi) * a2
        sel = flat & (sector == k)
        dist = float(np.quantile(horiz[sel] @ normal, wall_quantile)) if sel.sum() >= MIN_POINTS else None
        walls.facets.append(WallFacet(k, normal, dist, float(sel.sum()), 0.0, None if dist else "too few points"))
    return LayoutRoom(planes, walls)
