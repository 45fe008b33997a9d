"""panoimager_ros.pipeline.map_frame: the z-up, metric map frame from odometry, camera height or the prior's up."""

from __future__ import annotations

import numpy as np
import pytest

from panoimager_ros.core.errors import ConfigError
from panoimager_ros.core.frames_config import FramesConfig, ScaleSource, UpSource
from panoimager_ros.core.odometry import OdometryTrack
from panoimager_ros.geometry.se3 import (
    OPTICAL_FROM_BODY,
    axis_angle_to_matrix,
    invert_pose,
    make_pose,
    matrix_to_quat_wxyz,
)
from panoimager_ros.geometry.sim3 import Sim3
from panoimager_ros.pipeline.map_frame import estimate_map_frame
from panoimager_ros.synthetic.trajectories import level_pose, rot_z

STAMPS = [10.0, 10.5, 11.0, 11.5]
GT = [level_pose(np.array(c), yaw) for c, yaw in
      [((0.1, -0.1, 1.4), 0.3), ((0.5, 0.2, 1.4), 1.2), ((0.9, -0.3, 1.45), 2.0), ((0.4, -0.6, 1.4), -1.0)]]
# the pipeline's world: the first camera's optical frame, at 0.37 of metric (an arbitrary prior scale)
WORLD_FROM_GT = Sim3(0.37, np.eye(3), np.zeros(3)).compose(Sim3.from_rigid(invert_pose(GT[0])))


ODOM_FROM_GT = make_pose(rot_z(0.7), np.array([3.0, -1.0, 0.2]))  # the odometry frame: turned and shifted


def odometry_from_gt(poses: list[np.ndarray], stamps: list[float],
                     base_from_camera: np.ndarray | None = None) -> OdometryTrack:
    """odom_from_base samples at the image stamps of GT optical poses (the camera body frame at the base)."""
    camera_from_base = invert_pose(np.eye(4) if base_from_camera is None else base_from_camera)
    bases = [ODOM_FROM_GT @ p @ make_pose(OPTICAL_FROM_BODY, np.zeros(3)) @ camera_from_base for p in poses]
    return OdometryTrack.from_samples(stamps, [b[:3, 3] for b in bases], [matrix_to_quat_wxyz(b[:3, :3]) for b in bases])


def _world(poses: list[np.ndarray]) -> list[np.ndarray]:
    return [WORLD_FROM_GT.apply_pose(p) for p in poses]


def _floor_points(n: int = 400) -> np.ndarray:
    rng = np.random.default_rng(0)
    gt_floor = np.column_stack([rng.uniform(-1.5, 2.5, n), rng.uniform(-2, 1.5, n), np.zeros(n)])
    return WORLD_FROM_GT.apply_points(gt_floor)


def _distances(poses: list[np.ndarray]) -> np.ndarray:
    c = np.array([p[:3, 3] for p in poses])
    return np.linalg.norm(c[:, None] - c[None], axis=-1)


def _tilts_deg(frame, world) -> list[float]:
    return [float(np.degrees(np.arccos(np.clip(frame.map_from_camera(p)[2, 2], -1, 1)))) for p in world]


def test_odometry_gives_metric_scale_gravity_and_the_tf() -> None:
    odom = odometry_from_gt(GT, STAMPS)
    world = _world(GT)
    frame = estimate_map_frame(world, STAMPS, _floor_points(), FramesConfig(), odom)
    assert frame.up_source is UpSource.ODOMETRY and frame.scale_source is ScaleSource.ODOMETRY
    cams = [frame.map_from_camera(p) for p in world]
    np.testing.assert_allclose(_distances(cams), _distances(GT), atol=1e-6)  # metric
    assert max(_tilts_deg(frame, world)) < 1e-4  # the GT cameras are level
    np.testing.assert_allclose(cams[0][:3, 0], [1.0, 0.0, 0.0], atol=1e-6)  # x along the first heading
    np.testing.assert_allclose(cams[0][:2, 3], [0.0, 0.0], atol=1e-6)
    for p, s in zip(cams, STAMPS):  # map_from_odom @ odom_from_camera == map_from_camera
        np.testing.assert_allclose(frame.map_from_odom @ odom.pose_at(s), p, atol=1e-6)
    assert frame.odometry["agrees"] and frame.odometry["relative"] < 1e-6 and not frame.warnings


def test_a_camera_extrinsic_is_taken_into_account() -> None:
    base_from_camera = make_pose(np.eye(3), np.array([0.2, 0.0, 0.5]))  # 20 cm ahead, 50 cm above the base
    bases = odometry_from_gt(GT, STAMPS, base_from_camera)
    cfg = FramesConfig(base_from_camera=(0.2, 0.0, 0.5, 0.0, 0.0, 0.0, 1.0))
    frame = estimate_map_frame(_world(GT), STAMPS, _floor_points(), cfg, bases)
    assert frame.odometry["relative"] < 1e-6
    without = estimate_map_frame(_world(GT), STAMPS, _floor_points(), FramesConfig(), bases)
    assert without.odometry["relative"] > 1e-3  # the lever arm shows when it is ignored


def test_a_disagreeing_odometry_warns() -> None:
    moved = [p.copy() for p in GT]
    moved[2][:3, 3] += [0.3, 0.0, 0.0]
    frame = estimate_map_frame(_world(GT), STAMPS, _floor_points(), FramesConfig(), odometry_from_gt(moved, STAMPS))
    assert frame.scale_source is ScaleSource.ODOMETRY and not frame.odometry["agrees"]
    assert any("disagrees" in w for w in frame.warnings)


def test_an_unusable_odometry_falls_back_with_a_warning() -> None:
    t = np.arange(9.0, 12.0, 0.1)
    still = OdometryTrack.from_samples(t, np.zeros((len(t), 3)), [[1, 0, 0, 0]] * len(t), source="/odom")
    frame = estimate_map_frame(_world(GT), STAMPS, _floor_points(), FramesConfig(camera_height=1.4), still)
    assert frame.scale_source is ScaleSource.CAMERA_HEIGHT and frame.up_source is UpSource.PRIOR_CAMERAS
    assert "odometry /odom not used" in frame.warnings[0] and "cameras that move" in frame.warnings[0]
    far = OdometryTrack.from_samples([0.0, 1.0], [[0, 0, 0], [1, 0, 0]], [[1, 0, 0, 0]] * 2, source="/odom")
    frame = estimate_map_frame(_world(GT), STAMPS, _floor_points(), FramesConfig(), far)
    assert frame.scale_source is ScaleSource.NONE and "within the odometry" in frame.warnings[0]


def test_camera_height_scales_by_the_floor() -> None:
    world = _world(GT)
    frame = estimate_map_frame(world, STAMPS, _floor_points(), FramesConfig(camera_height=1.4))
    assert frame.scale_source is ScaleSource.CAMERA_HEIGHT and frame.up_source is UpSource.PRIOR_CAMERAS
    cams = [frame.map_from_camera(p) for p in world]
    np.testing.assert_allclose(_distances(cams), _distances(GT), rtol=0.02)  # median floor of 4 cameras
    assert np.mean([c[2, 3] for c in cams]) == pytest.approx(1.4)  # the floor at z = 0
    assert max(_tilts_deg(frame, world)) < 1e-4
    np.testing.assert_allclose(frame.map_from_world.apply_points(_floor_points())[:, 2], 0.0, atol=0.03)


def test_without_a_floor_or_a_height_the_scale_stays_the_priors() -> None:
    world = _world(GT)
    frame = estimate_map_frame(world, STAMPS, np.zeros((0, 3)), FramesConfig(camera_height=1.4))
    assert frame.scale_source is ScaleSource.NONE and "not used" in frame.warnings[0]
    frame = estimate_map_frame(world, STAMPS, _floor_points(), FramesConfig())
    assert frame.scale_source is ScaleSource.NONE and frame.map_from_world.scale == 1.0 and not frame.warnings
    np.testing.assert_allclose(frame.map_from_camera(world[0])[:3, 3], 0.0, atol=1e-12)  # first camera at 0
    assert max(_tilts_deg(frame, world)) < 1e-4  # still z up: the panoramas' shared vertical


def test_up_from_the_prior_is_the_mean_camera_up() -> None:
    tilted = [p.copy() for p in GT]
    tilted[1][:3, :3] = axis_angle_to_matrix([np.radians(4.0), 0, 0]) @ tilted[1][:3, :3]
    frame = estimate_map_frame(_world(tilted), STAMPS, _floor_points(), FramesConfig())
    tilts = _tilts_deg(frame, _world(tilted))
    assert tilts[1] == pytest.approx(3.0, abs=0.05) and max(tilts[0], tilts[2], tilts[3]) == pytest.approx(1.0, abs=0.05)


@pytest.mark.parametrize("kwargs, key", [
    ({"camera_height": -1.0}, "frames.camera_height"),
    ({"base_from_camera": (0.0, 0.0, 0.0)}, "frames.base_from_camera"),
    ({"base_from_camera": (0.0,) * 7}, "frames.base_from_camera"),
    ({"odom_tolerance": 0.0}, "frames.odom_tolerance"),
])
def test_bad_config_is_refused(kwargs, key) -> None:
    with pytest.raises(ConfigError, match=key):
        FramesConfig(**kwargs)
