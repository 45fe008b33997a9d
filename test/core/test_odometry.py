"""panoimager_ros.core.odometry: the odometry's pose at an image stamp (linear position, slerp rotation)."""

from __future__ import annotations

import numpy as np
import pytest

from panoimager_ros.core.odometry import OdometryError, OdometryTrack
from panoimager_ros.geometry.se3 import rotation_angle_deg


def _yaw_quat_wxyz(yaw: float) -> list[float]:
    return [np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]


def test_interpolation_at_a_stamp_between_samples() -> None:
    track = OdometryTrack.from_samples([2.0, 0.0, 1.0], [[2, 0, 0], [0, 0, 0], [1, 1, 0]],
                                       [_yaw_quat_wxyz(0.8), _yaw_quat_wxyz(0.0), _yaw_quat_wxyz(0.4)])
    np.testing.assert_array_equal(track.stamps, [0.0, 1.0, 2.0])  # sorted on construction
    pose = track.pose_at(0.25)
    np.testing.assert_allclose(pose[:3, 3], [0.25, 0.25, 0.0])
    yaw = np.arctan2(pose[1, 0], pose[0, 0])  # the rotation about z, by hand
    assert yaw == pytest.approx(0.1)  # a quarter of the way from 0 to 0.4 rad
    np.testing.assert_allclose(track.pose_at(1.0)[:3, 3], [1, 1, 0])  # on a sample: the sample
    assert rotation_angle_deg(track.pose_at(1.5)[:3, :3]) == pytest.approx(np.degrees(0.6))


def test_equal_stamps_keep_the_last_sample() -> None:
    track = OdometryTrack.from_samples([0.0, 0.0, 1.0], [[0, 0, 0], [5, 0, 0], [6, 0, 0]], [[1, 0, 0, 0]] * 3)
    assert len(track) == 2 and track.pose_at(0.0)[0, 3] == 5.0


def test_stamps_outside_or_in_a_gap_are_refused() -> None:
    track = OdometryTrack.from_samples([0.0, 0.1, 5.0], [[0, 0, 0]] * 3, [[1, 0, 0, 0]] * 3, source="/odom")
    with pytest.raises(OdometryError, match=r"/odom at stamp 9\.000.*within the odometry"):
        track.pose_at(9.0)
    with pytest.raises(OdometryError, match="gap"):
        track.pose_at(2.0)
    assert track.pose_at(5.04)[0, 3] == 0.0  # just past the end: the end sample
    assert track.pose_at(2.0, max_gap_s=10.0) is not None


def test_bad_samples_are_refused() -> None:
    with pytest.raises(OdometryError, match="at least one odometry message"):
        OdometryTrack.from_samples([], np.zeros((0, 3)), np.zeros((0, 4)))
    with pytest.raises(OdometryError, match="one position and quaternion per stamp"):
        OdometryTrack.from_samples([0.0, 1.0], [[0, 0, 0]], [[1, 0, 0, 0]] * 2)
    with pytest.raises(OdometryError, match="non-zero quaternions"):
        OdometryTrack.from_samples([0.0], [[0, 0, 0]], [[0, 0, 0, 0]])
