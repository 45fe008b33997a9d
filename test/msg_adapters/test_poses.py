"""msg_adapters.poses: world_from_cam (optical) <-> geometry_msgs / nav_msgs, stamps."""

from __future__ import annotations

import numpy as np
import pytest

from msg_adapters.errors import MessageError
from msg_adapters.poses import (
    PoseFrame,
    matrices_to_path,
    matrices_to_pose_array,
    matrix_to_pose,
    matrix_to_pose_stamped,
    ns_to_stamp,
    path_to_matrices,
    pose_array_to_matrices,
    pose_msg_to_matrix,
    seconds_to_stamp,
    stamp_to_ns,
    stamp_to_seconds,
)
from panoimager_ros.geometry import se3

RNG = np.random.default_rng(2)


def _random_pose() -> np.ndarray:
    return se3.make_pose(se3.axis_angle_to_matrix(RNG.normal(size=3)), RNG.normal(size=3))


def test_identity_optical_is_identity_quaternion(family):
    msg = matrix_to_pose(np.eye(4), PoseFrame.OPTICAL, family("geometry_msgs/msg/Pose"))
    q = msg.orientation
    assert (q.x, q.y, q.z, q.w) == pytest.approx((0.0, 0.0, 0.0, 1.0))


def test_known_quaternion_xyzw_order(family):
    """90 degrees about z is (x, y, z, w) = (0, 0, sin 45, cos 45) in ROS order."""
    m = se3.make_pose(se3.axis_angle_to_matrix(np.array([0.0, 0.0, np.pi / 2])), np.array([1.0, 2.0, 3.0]))
    msg = matrix_to_pose(m, msg_cls=family("geometry_msgs/msg/Pose"))
    q, p = msg.orientation, msg.position
    s = np.sqrt(0.5)
    assert (q.x, q.y, q.z, q.w) == pytest.approx((0.0, 0.0, s, s))
    assert (p.x, p.y, p.z) == (1.0, 2.0, 3.0)


def test_rep103_body_x_forward_is_optical_z_forward(family):
    cls = family("geometry_msgs/msg/Pose")
    for _ in range(5):
        world_from_cam = _random_pose()
        body = pose_msg_to_matrix(matrix_to_pose(world_from_cam, PoseFrame.BODY_REP103, cls), PoseFrame.OPTICAL)
        r_opt, r_body = world_from_cam[:3, :3], body[:3, :3]
        np.testing.assert_allclose(r_body[:, 0], r_opt[:, 2], atol=1e-9)  # body x (forward) = optical z
        np.testing.assert_allclose(r_body[:, 1], -r_opt[:, 0], atol=1e-9)  # body y (left) = -optical x
        np.testing.assert_allclose(r_body[:, 2], -r_opt[:, 1], atol=1e-9)  # body z (up) = -optical y
        np.testing.assert_allclose(body[:3, 3], world_from_cam[:3, 3], atol=1e-12)  # same origin


@pytest.mark.parametrize("frame", list(PoseFrame))
def test_pose_round_trip(family, frame):
    cls = family("geometry_msgs/msg/PoseStamped")
    for _ in range(5):
        m = _random_pose()
        msg = matrix_to_pose_stamped(m, "map", 7.5, frame, cls)
        assert isinstance(msg, cls) and msg.header.frame_id == "map"
        assert stamp_to_seconds(msg.header.stamp) == 7.5
        np.testing.assert_allclose(pose_msg_to_matrix(msg, frame), m, atol=1e-12)


def test_pose_array_and_path(family):
    mats = [_random_pose() for _ in range(4)]
    arr = matrices_to_pose_array(mats, "map", 1.0, PoseFrame.BODY_REP103, family("geometry_msgs/msg/PoseArray"))
    assert len(arr.poses) == 4 and arr.header.frame_id == "map"
    for a, b in zip(pose_array_to_matrices(arr, PoseFrame.BODY_REP103), mats):
        np.testing.assert_allclose(a, b, atol=1e-12)
    stamps = [0.5, 1.0, 1.5, 2.25]
    path = matrices_to_path(mats, "map", 3.0, stamps=stamps, msg_cls=family("nav_msgs/msg/Path"))
    back, back_stamps = path_to_matrices(path)
    assert back_stamps == stamps and stamp_to_seconds(path.header.stamp) == 3.0
    for a, b in zip(back, mats):
        np.testing.assert_allclose(a, b, atol=1e-12)
    with pytest.raises(MessageError, match="one stamp per pose"):
        matrices_to_path(mats, "map", stamps=[0.0], msg_cls=family("nav_msgs/msg/Path"))


def test_rosbags_path_serializes(typestore):
    path = matrices_to_path([np.eye(4), _random_pose()], "map", 2.0, msg_cls=typestore.types["nav_msgs/msg/Path"])
    raw = typestore.serialize_cdr(path, "nav_msgs/msg/Path")
    back = typestore.deserialize_cdr(raw, "nav_msgs/msg/Path")
    np.testing.assert_allclose(path_to_matrices(back)[0][0], np.eye(4), atol=1e-12)


def test_bad_poses_raise():
    with pytest.raises(MessageError, match="4, 4"):
        matrix_to_pose(np.eye(3))
    flipped = np.diag([1.0, 1.0, -1.0, 1.0])
    with pytest.raises(MessageError, match="det"):
        matrix_to_pose(flipped)

    class Zero:
        class orientation:
            x = y = z = w = 0.0

        class position:
            x = y = z = 0.0

    with pytest.raises(MessageError, match="quaternion"):
        pose_msg_to_matrix(Zero())


def test_stamps(family):
    like = family("std_msgs/msg/Header")
    t = seconds_to_stamp(1.25, like)
    assert (t.sec, t.nanosec) == (1, 250_000_000)
    assert stamp_to_seconds(t) == 1.25 and stamp_to_ns(t) == 1_250_000_000
    t = seconds_to_stamp(2.9999999999, like)  # rounds up into the next second
    assert (t.sec, t.nanosec) == (3, 0)
    big = 1_700_000_000.123456789
    assert abs(stamp_to_seconds(seconds_to_stamp(big, like)) - big) < 1e-6
    exact = 1_700_000_000_123_456_789
    assert stamp_to_ns(ns_to_stamp(exact, like)) == exact
    with pytest.raises(MessageError, match="nanoseconds"):
        ns_to_stamp(-1, like)
    for bad in (-1.0, float("nan"), float("inf")):
        with pytest.raises(MessageError, match="stamp"):
            seconds_to_stamp(bad, like)


def test_rotation_arithmetic_agrees_with_geometry_se3_bit_for_bit() -> None:
    """msg_adapters keeps its own copy of the quaternion formulas (it imports nothing of panoimager_ros)."""
    from msg_adapters import _rotation as rot

    rng = np.random.default_rng(3)
    quats = [rng.normal(size=4) for _ in range(200)] + [np.array(q, float) for q in
                                                        ([0, 0, 0, 1], [1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0])]
    for q_xyzw in quats:
        r = rot.quat_xyzw_to_matrix(q_xyzw)
        assert np.array_equal(r, se3.quat_wxyz_to_matrix(se3.quat_xyzw_to_wxyz(q_xyzw)))
        assert np.array_equal(rot.matrix_to_quat_xyzw(r), se3.quat_wxyz_to_xyzw(se3.matrix_to_quat_wxyz(r)))
        m = se3.make_pose(r, rng.normal(size=3))
        assert np.array_equal(rot.optical_to_body_pose(m), se3.optical_to_body_pose(m))
        assert np.array_equal(rot.body_to_optical_pose(m), se3.body_to_optical_pose(m))


def test_msg_adapters_import_nothing_of_panoimager_ros() -> None:
    import subprocess
    import sys

    code = ("import sys, msg_adapters.image, msg_adapters.pointcloud, msg_adapters.poses, msg_adapters.slam_status; "
            "print(sorted(m for m in sys.modules if m.startswith('panoimager_ros')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True)
    assert out.stdout.strip() == "[]", out.stdout
