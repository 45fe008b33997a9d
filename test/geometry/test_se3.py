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


def _axes() -> list[np.ndarray]:
    raw = [(1, 0, 0), (0, 1, 0), (0, 0, 1), (1, 1, 0), (1, 0, 1), (0, 1, 1), (1, 1, 1), (-1, 2, 0.5)]
    return [np.asarray(a, dtype=np.float64) / np.linalg.norm(a) for a in raw]


def test_quaternions_round_trip_in_every_branch() -> None:
    # half turns (trace -1) about each axis pick each diagonal pivot; the rest the trace branch
    for axis in _axes():
        for deg in (0.0, 1e-4, 90.0, 179.9, 180.0):
            r = se3.axis_angle_to_matrix(np.radians(deg) * axis)
            q = se3.matrix_to_quat_wxyz(r)
            assert np.linalg.norm(q) == pytest.approx(1.0, abs=1e-12) and q[0] >= 0.0
            np.testing.assert_allclose(se3.quat_wxyz_to_matrix(q), r, atol=1e-9)
            np.testing.assert_allclose(se3.quat_wxyz_to_matrix(3.0 * q), r, atol=1e-9)  # any length


def test_quat_to_axis_angle_takes_the_short_way_at_any_length() -> None:
    axis = _axes()[7]
    for deg in (30.0, 170.0):
        half = np.radians(deg) / 2
        q = np.concatenate([[np.cos(half)], np.sin(half) * axis])
        for sign, scale in ((1.0, 1.0), (-1.0, 1.0), (1.0, 2.5), (-1.0, 0.3)):  # -q is the same rotation
            np.testing.assert_allclose(se3.quat_wxyz_to_axis_angle(sign * scale * q), np.radians(deg) * axis,
                                       atol=1e-12)
    np.testing.assert_allclose(se3.quat_wxyz_to_axis_angle(np.array([1.0, 1e-14, 0.0, 0.0])), [2e-14, 0.0, 0.0],
                               rtol=1e-9, atol=0)  # the small-angle branch: 2 sin(a/2) ~ a


def test_quaternion_orders_convert_batches() -> None:
    q = np.array([[1.0, 2.0, 3.0, 4.0], [5.0, 6.0, 7.0, 8.0]])  # wxyz
    np.testing.assert_array_equal(se3.quat_wxyz_to_xyzw(q), [[2.0, 3.0, 4.0, 1.0], [6.0, 7.0, 8.0, 5.0]])
    np.testing.assert_array_equal(se3.quat_xyzw_to_wxyz(se3.quat_wxyz_to_xyzw(q)), q)


@pytest.mark.parametrize("deg, flip", [(100.0, False), (100.0, True), (0.02, False), (0.02, True)])
def test_slerp_follows_the_geodesic(deg: float, flip: bool) -> None:
    # oracle: R(t) = exp(t log(R1 R0^T)) R0, via the rotation vector; -q1 is the same end rotation
    r0 = se3.axis_angle_to_matrix(np.array([0.3, -0.5, 0.2]))
    r1 = se3.axis_angle_to_matrix(np.radians(deg) * _axes()[6]) @ r0
    q0, q1 = se3.matrix_to_quat_wxyz(r0), se3.matrix_to_quat_wxyz(r1)
    rel = se3.matrix_to_axis_angle(r1 @ r0.T)
    for t in (0.0, 0.25, 0.5, 1.0):
        q = se3.slerp_quat_wxyz(2.0 * q0, (-1.0 if flip else 1.0) * 0.5 * q1, t)
        assert np.linalg.norm(q) == pytest.approx(1.0, abs=1e-12)
        np.testing.assert_allclose(se3.quat_wxyz_to_matrix(q), se3.axis_angle_to_matrix(t * rel) @ r0, atol=1e-7)


def test_small_helpers_keep_their_shapes() -> None:
    np.testing.assert_array_equal(se3.axis_angle_to_matrix(np.zeros(3)), np.eye(3))
    r = se3.axis_angle_to_matrix(np.array([0.1, 0.2, 0.3]))
    p = se3.make_pose(r, np.array([[1.0], [2.0], [3.0]]))  # a column translation
    np.testing.assert_array_equal(p[:3, 3], [1.0, 2.0, 3.0])
    m = se3.sim3_matrix(2.0, r, np.array([1.0, 0, 0]))
    assert m.shape == (4, 4) and m[3].tolist() == [0.0, 0.0, 0.0, 1.0]
    out = se3.apply_sim3_to_world_from_cam(2.0, r, np.array([1.0, 0, 0]), p)
    assert out.shape == (4, 4)
    np.testing.assert_allclose(out[:3, 3], (m @ np.append(p[:3, 3], 1.0))[:3], atol=1e-12)
    assert se3.rotation_angle_deg(1.0000001 * se3.axis_angle_to_matrix(np.array([np.pi, 0, 0]))) == 180.0


def test_umeyama_recovers_scale_by_default_even_for_a_small_cloud() -> None:
    rng = np.random.default_rng(0)
    src = rng.normal(0, 0.1, (6, 3))  # variance far under 1
    r = se3.axis_angle_to_matrix(np.array([0.4, -0.1, 0.7]))
    dst = 1.7 * src @ r.T + np.array([3.0, -2.0, 0.5])
    s, r_est, t = se3.umeyama(src, dst)
    assert s == pytest.approx(1.7) and np.allclose(r_est, r, atol=1e-9) and np.allclose(t, [3.0, -2.0, 0.5])
    with pytest.raises(InputError, match=r"^umeyama src/dst: expected two \(N, 3\) arrays, got \(4, 2\) and \(4, 2\)$"):
        se3.umeyama(np.zeros((4, 2)), np.zeros((4, 2)))
