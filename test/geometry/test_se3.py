"""Tests of SE(3) / Sim(3) tools (panoimager_ros/geometry/se3.py)."""

from __future__ import annotations

import numpy as np
import pytest

from panoimager_ros.core.errors import InputError
from panoimager_ros.geometry import se3


def _random_rotation(rng: np.random.Generator, max_angle: float = np.pi) -> np.ndarray:
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    return se3.axis_angle_to_matrix(axis * rng.uniform(0.0, max_angle))


def _random_pose(rng: np.random.Generator) -> np.ndarray:
    return se3.make_pose(_random_rotation(rng), rng.normal(size=3))


def test_make_pose_shape_and_transform_points() -> None:
    r = se3.axis_angle_to_matrix(np.array([0.0, 0.0, np.pi / 2]))
    p = se3.make_pose(r, [1.0, 2.0, 3.0])
    assert p.shape == (4, 4)
    np.testing.assert_allclose(p[3], [0, 0, 0, 1])
    # Rz(90) maps x -> y, then translate.
    np.testing.assert_allclose(se3.transform_points(p, np.array([[1.0, 0.0, 0.0]])), [[1.0, 3.0, 3.0]], atol=1e-12)
    assert se3.transform_points(p, np.zeros((2, 5, 3))).shape == (2, 5, 3)


def test_invert_compose_round_trip() -> None:
    rng = np.random.default_rng(0)
    a, b = _random_pose(rng), _random_pose(rng)
    np.testing.assert_allclose(se3.compose(a, se3.invert_pose(a)), np.eye(4), atol=1e-12)
    np.testing.assert_allclose(se3.invert_pose(se3.compose(a, b)), se3.compose(se3.invert_pose(b), se3.invert_pose(a)),
                               atol=1e-12)
    np.testing.assert_allclose(se3.compose(a, b), a @ b, atol=1e-12)
    pts = rng.normal(size=(10, 3))
    back = se3.transform_points(se3.invert_pose(a), se3.transform_points(a, pts))
    np.testing.assert_allclose(back, pts, atol=1e-12)


def test_camera_center() -> None:
    rng = np.random.default_rng(1)
    cam_from_world = _random_pose(rng)
    c = se3.camera_center(cam_from_world)
    np.testing.assert_allclose(se3.transform_points(cam_from_world, c), np.zeros(3), atol=1e-12)
    np.testing.assert_allclose(c, se3.invert_pose(cam_from_world)[:3, 3], atol=1e-12)


def test_quaternion_known_values() -> None:
    # 90 deg about z: (w, x, y, z) = (cos 45, 0, 0, sin 45).
    q = np.array([np.cos(np.pi / 4), 0.0, 0.0, np.sin(np.pi / 4)])
    np.testing.assert_allclose(se3.quat_wxyz_to_matrix(q), [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-12)
    np.testing.assert_allclose(se3.quat_wxyz_to_xyzw(q), [0.0, 0.0, np.sin(np.pi / 4), np.cos(np.pi / 4)])


def test_quaternion_round_trips() -> None:
    rng = np.random.default_rng(2)
    for _ in range(50):
        r = _random_rotation(rng)
        q = se3.matrix_to_quat_wxyz(r)
        assert q[0] >= 0
        np.testing.assert_allclose(np.linalg.norm(q), 1.0, atol=1e-12)
        np.testing.assert_allclose(se3.quat_wxyz_to_matrix(q), r, atol=1e-10)
        xyzw = se3.quat_wxyz_to_xyzw(q)
        np.testing.assert_allclose(xyzw[3], q[0])
        np.testing.assert_allclose(se3.quat_xyzw_to_wxyz(xyzw), q)
        np.testing.assert_allclose(se3.axis_angle_to_matrix(se3.matrix_to_axis_angle(r)), r, atol=1e-9)


def test_quaternion_near_180_degrees() -> None:
    # Trace <= 0 branches of matrix_to_quat_wxyz.
    for axis in np.eye(3):
        r = se3.axis_angle_to_matrix(axis * (np.pi - 1e-3))
        np.testing.assert_allclose(se3.quat_wxyz_to_matrix(se3.matrix_to_quat_wxyz(r)), r, atol=1e-10)


def test_rotation_angle_and_error() -> None:
    r = se3.axis_angle_to_matrix(np.array([0.0, np.radians(30.0), 0.0]))
    assert se3.rotation_angle_deg(r) == pytest.approx(30.0)
    assert se3.rotation_error_deg(r, r) == pytest.approx(0.0, abs=1e-5)
    assert se3.rotation_error_deg(np.eye(3), r) == pytest.approx(30.0)


def test_slerp_endpoints_and_midpoint() -> None:
    r0 = np.eye(3)
    r1 = se3.axis_angle_to_matrix(np.array([0.0, 0.0, np.radians(80.0)]))
    np.testing.assert_allclose(se3.slerp_matrix(r0, r1, 0.0), r0, atol=1e-12)
    np.testing.assert_allclose(se3.slerp_matrix(r0, r1, 1.0), r1, atol=1e-12)
    mid = se3.axis_angle_to_matrix(np.array([0.0, 0.0, np.radians(40.0)]))
    np.testing.assert_allclose(se3.slerp_matrix(r0, r1, 0.5), mid, atol=1e-12)
    # Shortest arc: q and -q describe the same rotation.
    q1 = se3.matrix_to_quat_wxyz(r1)
    q = se3.slerp_quat_wxyz(np.array([1.0, 0, 0, 0]), -q1, 0.5)
    np.testing.assert_allclose(se3.quat_wxyz_to_matrix(q), mid, atol=1e-12)
    # Nearly equal rotations take the linear branch and stay unit.
    q_near = se3.slerp_quat_wxyz(q1, se3.matrix_to_quat_wxyz(r1 @ se3.axis_angle_to_matrix([1e-4, 0, 0])), 0.5)
    np.testing.assert_allclose(np.linalg.norm(q_near), 1.0, atol=1e-12)


def test_average_rotations_of_jittered_rotations() -> None:
    rng = np.random.default_rng(3)
    r_true = _random_rotation(rng)
    jit = [r_true @ se3.axis_angle_to_matrix(rng.normal(scale=np.radians(2.0), size=3)) for _ in range(200)]
    r_mean = se3.average_rotations(jit)
    np.testing.assert_allclose(r_mean @ r_mean.T, np.eye(3), atol=1e-12)
    # 2 deg per-axis noise over 200 samples: the mean error is ~ 2 * sqrt(3 / 200) deg.
    assert se3.rotation_error_deg(r_mean, r_true) < 0.5
    # Weights: all weight on one sample returns that sample.
    w = np.zeros(200)
    w[7] = 1.0
    np.testing.assert_allclose(se3.average_rotations(jit, w), jit[7], atol=1e-10)


def test_project_to_so3() -> None:
    rng = np.random.default_rng(4)
    r = _random_rotation(rng)
    noisy = r + 1e-3 * rng.normal(size=(3, 3))
    p = se3.project_to_so3(noisy)
    np.testing.assert_allclose(p @ p.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(p) == pytest.approx(1.0)
    assert se3.rotation_error_deg(p, r) < 0.5
    np.testing.assert_allclose(se3.project_to_so3(r), r, atol=1e-12)


@pytest.mark.parametrize("with_scale", [True, False])
def test_umeyama_recovers_known_sim3(with_scale: bool) -> None:
    rng = np.random.default_rng(5)
    src = rng.normal(size=(50, 3))
    s_true = 2.5 if with_scale else 1.0
    r_true = _random_rotation(rng)
    t_true = np.array([0.3, -1.0, 4.0])
    dst = s_true * src @ r_true.T + t_true
    s, r, t = se3.umeyama(src, dst, with_scale=with_scale)
    assert s == pytest.approx(s_true, abs=1e-6)
    np.testing.assert_allclose(r, r_true, atol=1e-6)
    np.testing.assert_allclose(t, t_true, atol=1e-6)
    m = se3.sim3_matrix(s, r, t)
    np.testing.assert_allclose(se3.transform_points(m, src), dst, atol=1e-6)


def test_umeyama_reflection_guard_and_bad_input() -> None:
    rng = np.random.default_rng(6)
    src = rng.normal(size=(20, 3))
    dst = src * np.array([1.0, 1.0, -1.0])  # a mirror: best proper rotation, det +1
    _, r, _ = se3.umeyama(src, dst)
    assert np.linalg.det(r) == pytest.approx(1.0)
    with pytest.raises(InputError, match="^umeyama src/dst:"):
        se3.umeyama(src, dst[:5])


def test_apply_sim3_to_world_from_cam() -> None:
    rng = np.random.default_rng(7)
    world_from_cam = _random_pose(rng)
    s, r, t = 2.0, _random_rotation(rng), rng.normal(size=3)
    out = se3.apply_sim3_to_world_from_cam(s, r, t, world_from_cam)
    # A point in the camera maps to the similarity of its world point (up to the camera scale).
    p_cam = rng.normal(size=3)
    p_world = se3.transform_points(world_from_cam, p_cam)
    expected = s * r @ p_world + t
    np.testing.assert_allclose(se3.transform_points(out, s * p_cam), expected, atol=1e-12)


def test_rep103_body_optical_known_values() -> None:
    b = se3.BODY_FROM_OPTICAL
    np.testing.assert_allclose(b @ [0, 0, 1], [1, 0, 0])  # optical z forward == body x forward
    np.testing.assert_allclose(b @ [0, 1, 0], [0, 0, -1])  # optical y down == body -z
    np.testing.assert_allclose(b @ [1, 0, 0], [0, -1, 0])  # optical x right == body -y
    np.testing.assert_allclose(se3.OPTICAL_FROM_BODY @ b, np.eye(3))
    assert np.linalg.det(b) == pytest.approx(1.0)


def test_rep103_pose_round_trip() -> None:
    rng = np.random.default_rng(8)
    world_from_optical = _random_pose(rng)
    world_from_body = se3.optical_to_body_pose(world_from_optical)
    np.testing.assert_allclose(se3.body_to_optical_pose(world_from_body), world_from_optical, atol=1e-12)
    # The camera's forward axis is the same world vector in both frames.
    np.testing.assert_allclose(world_from_body[:3, 0], world_from_optical[:3, 2], atol=1e-12)
    np.testing.assert_allclose(world_from_body[:3, 2], -world_from_optical[:3, 1], atol=1e-12)
    np.testing.assert_allclose(world_from_body[:3, 3], world_from_optical[:3, 3])
