"""panoimager_ros.io.odometry: a bag's nav_msgs/Odometry as an OdometryTrack (synthetic/odometry.py writes one)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from panoimager_ros.core.errors import InputError
from panoimager_ros.geometry.se3 import OPTICAL_FROM_BODY, invert_pose, make_pose, rotation_error_deg
from panoimager_ros.io.odometry import read_odometry
from panoimager_ros.synthetic.odometry import odometry_from_gt
from panoimager_ros.synthetic.scenes import TrajectoryKind, make_capture
from panoimager_ros.synthetic.writer import ODOM_TOPIC, write_bag


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    """(bag path, GT optical poses, stamps) of a tiny line scan with 20 Hz odometry."""
    cap = make_capture(TrajectoryKind.LINE, num_panos=3, height=16, seed=0)
    gt = [p.world_from_cam_gt for p in cap.panoramas]
    stamps = [p.stamp for p in cap.panoramas]
    path = write_bag(replace(cap, odometry=odometry_from_gt(gt, stamps)), tmp_path_factory.mktemp("b") / "bag")
    return path, gt, stamps


def test_the_odometry_is_read_back_and_places_each_camera(bag) -> None:
    path, gt, stamps = bag
    track = read_odometry(path, ODOM_TOPIC)
    assert (track.frame_id, track.child_frame_id, track.source) == ("odom", "base_link", ODOM_TOPIC)
    assert len(track) > 3 * len(stamps) and np.all(np.diff(track.stamps) > 0)
    assert not set(np.round(track.stamps, 6)) & set(np.round(stamps, 6))  # samples fall between the images
    body = make_pose(OPTICAL_FROM_BODY, np.zeros(3))
    odom_from_world = invert_pose(gt[0] @ body)  # the odometry starts at the first camera
    for s, pose in zip(stamps, gt):  # at each image stamp: the camera's GT pose in odom
        got, want = track.pose_at(s), odom_from_world @ pose @ body
        np.testing.assert_allclose(got[:3, 3], want[:3, 3], atol=5e-3)
        assert rotation_error_deg(got[:3, :3], want[:3, :3]) < 2.0  # the 20 Hz samples cut the yaw's corners


def test_a_missing_or_mistyped_topic_is_named(bag) -> None:
    path, _, _ = bag
    with pytest.raises(InputError, match=f"/wheel_odom.*odometry topics there: {ODOM_TOPIC}"):
        read_odometry(path, "/wheel_odom")
    with pytest.raises(InputError, match="expected nav_msgs/msg/Odometry"):
        read_odometry(path, "/ground_truth/pose")
