"""Tests of panoimager_ros/prior/layout_depth.py: a planar room fitted to points, and its depth at any pose.

Points on a box room (floor, ceiling, four walls) with a few floaters stand in for a map: the
fitted floor and ceiling give the exact ray depth of the box where a ray meets them, and the
walls that face a sector's middle give theirs; too few points give no geometry and no depth.
"""

from __future__ import annotations

import numpy as np
import pytest

from panoimager_ros.geometry.erp import erp_directions
from panoimager_ros.prior.layout_depth import room_from_points
from panoimager_ros.synthetic.trajectories import level_pose

X, Y, CEIL, CAM = 2.0, 3.0, 2.5, 1.4  # box half-widths, ceiling height, camera height (metres)


def _box_points(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    u = rng.uniform(-1, 1, (n, 2))
    z = rng.uniform(0, CEIL, n)
    faces = [np.c_[u[:, 0] * X, u[:, 1] * Y, np.zeros(n)], np.c_[u[:, 0] * X, u[:, 1] * Y, np.full(n, CEIL)],
             np.c_[np.full(n, X), u[:, 1] * Y, z], np.c_[np.full(n, -X), u[:, 1] * Y, z],
             np.c_[u[:, 0] * X, np.full(n, Y), z], np.c_[u[:, 0] * X, np.full(n, -Y), z]]
    floaters = rng.uniform([-X, -Y, 0], [X, Y, CEIL], (n // 20, 3))
    return np.vstack([*faces, floaters])


def _box_depth(pose: np.ndarray, h: int) -> tuple[np.ndarray, np.ndarray]:
    """(exact ray depth of the box, world directions) at ``pose``."""
    d = erp_directions(h, 2 * h) @ pose[:3, :3].T
    c = pose[:3, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        ts = [np.where(d[..., 2] < 0, -c[2] / d[..., 2], np.inf), np.where(d[..., 2] > 0, (CEIL - c[2]) / d[..., 2], np.inf),
              np.where(d[..., 0] > 0, (X - c[0]) / d[..., 0], np.inf), np.where(d[..., 0] < 0, (-X - c[0]) / d[..., 0], np.inf),
              np.where(d[..., 1] > 0, (Y - c[1]) / d[..., 1], np.inf), np.where(d[..., 1] < 0, (-Y - c[1]) / d[..., 1], np.inf)]
    return np.min(ts, axis=0), d


@pytest.fixture(scope="module")
def cams() -> list[np.ndarray]:
    return [level_pose(np.array([x, y, CAM]), yaw) for x, y, yaw in ((0.0, 0.0, 0.0), (0.5, -0.4, 1.0), (-0.3, 0.6, 2.0))]


def test_floor_ceiling_and_facing_walls_give_the_box_depth(cams) -> None:
    room = room_from_points(_box_points(3000), cams, sectors=8)
    assert room.has_geometry and len(room.walls.accepted()) == 8
    target = level_pose(np.array([0.3, 0.2, CAM]), 0.5)
    got = room.ray_depth(target, 64)
    want, dirs = _box_depth(target, 64)
    rel = np.abs(got - want) / want
    steep = np.abs(dirs[..., 2]) > np.sin(np.radians(60))  # floor and ceiling only
    assert np.median(rel[steep]) < 0.02
    horizontal = np.abs(dirs[..., 2]) < 0.1
    facing = horizontal & (np.max(np.abs(dirs[..., :2]), -1) > np.cos(np.radians(10)))  # towards a wall's middle
    assert facing.sum() > 20 and np.median(rel[facing]) < 0.05
    assert np.median(rel) < 0.1 and np.all(got > 0)


def test_too_few_points_give_no_geometry(cams) -> None:
    room = room_from_points(_box_points(3), cams)
    assert not room.has_geometry and "no floor" in room.summary()
    assert not room.ray_depth(cams[0], 16).any()
