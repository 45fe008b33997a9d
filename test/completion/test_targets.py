import numpy as np
import pytest

from panoimager_ros.completion.config import CompletionConfig, TargetLayout
from panoimager_ros.completion.targets import COINCIDENT_TOL, position_frames, sample_targets
from panoimager_ros.core.errors import InputError
from panoimager_ros.geometry.pinhole import intrinsics_from_fov
from panoimager_ros.geometry.se3 import axis_angle_to_matrix, camera_center, invert_pose, make_pose, rotation_error_deg


def _poses(centres, yaws=None):
    yaws = np.zeros(len(centres)) if yaws is None else yaws
    return [make_pose(axis_angle_to_matrix([0.0, y, 0.0]), c) for c, y in zip(centres, yaws)]


def _centres(targets):
    return np.array([camera_center(t.cam_from_world) for t in targets])


def test_shapes_and_intrinsics():
    cfg = CompletionConfig(size=64)
    ts = sample_targets(_poses([[0, 0, 0], [1, 0, 0], [1, 0, 1], [0, 0, 2]]), cfg)
    assert len(ts) == 16
    np.testing.assert_allclose(ts[0].K, intrinsics_from_fov(90.0, 64, 64))
    for t in ts:
        assert t.cam_from_world.shape == (4, 4) and (t.height, t.width) == (64, 64)
        np.testing.assert_allclose(t.cam_from_world[:3, :3] @ t.cam_from_world[:3, :3].T, np.eye(3), atol=1e-9)
    assert [t.spline_index for t in ts] == [i // 4 for i in range(16)]


def test_collinear_uneven_inputs_give_equal_spacing_on_the_line():
    xs = [0.0, 0.1, 0.7, 1.0]
    cfg = CompletionConfig(num_targets=5, layout=TargetLayout.FORWARD, include_endpoints=True)
    c = _centres(sample_targets(_poses([[x, 0, 0] for x in xs]), cfg))
    np.testing.assert_allclose(c[:, 1:], 0.0, atol=1e-9)
    np.testing.assert_allclose(c[:, 0], np.linspace(0.0, 1.0, 5), atol=1e-4)


def test_curved_spline_equal_arc_length_and_endpoints():
    ang = np.linspace(0, np.pi, 5)
    centres = np.stack([np.cos(ang), np.zeros(5), np.sin(ang)], 1)
    poses = _poses(centres, yaws=ang)
    cfg = CompletionConfig(num_targets=33, layout=TargetLayout.FORWARD, include_endpoints=True)
    frames, arcs = position_frames(poses, cfg)
    c = np.array([f[:3, 3] for f in frames])
    np.testing.assert_allclose(c[0], centres[0], atol=1e-9)
    np.testing.assert_allclose(c[-1], centres[-1], atol=1e-9)
    assert rotation_error_deg(frames[0][:3, :3], poses[0][:3, :3]) < 1e-6
    assert rotation_error_deg(frames[-1][:3, :3], poses[-1][:3, :3]) < 1e-6
    step = np.linalg.norm(np.diff(c, axis=0), axis=1)
    assert step.std() / step.mean() < 0.01  # dense positions: chords ~ equal arcs
    assert abs(arcs[-1] - np.pi) < 0.05  # the spline through a half circle is ~ a half circle
    np.testing.assert_allclose(np.diff(arcs), arcs[-1] / 32, rtol=1e-9)


def test_rotation_is_slerped_between_inputs():
    poses = _poses([[0, 0, 0], [1, 0, 0]], yaws=[0.0, np.pi / 2])
    cfg = CompletionConfig(num_targets=1, layout=TargetLayout.FORWARD)
    (frame,), _ = position_frames(poses, cfg)
    np.testing.assert_allclose(frame[:3, 3], [0.5, 0, 0], atol=1e-9)
    assert abs(rotation_error_deg(frame[:3, :3], poses[0][:3, :3]) - 45.0) < 1e-6


def test_two_inputs_give_a_segment():
    ts = sample_targets(_poses([[0, 0, 0], [0, 2, 0]]), CompletionConfig(num_targets=8, views_per_position=2))
    c = _centres(ts)
    np.testing.assert_allclose(c[:, [0, 2]], 0.0, atol=1e-9)
    assert np.all((c[:, 1] > 0) & (c[:, 1] < 2))
    assert len({round(y, 9) for y in c[:, 1]}) == 4


def test_coincident_centres_are_pure_rotation():
    poses = _poses([[1, 2, 3]] * 3, yaws=[0.0, 1.0, 2.0])
    poses[1][:3, 3] += COINCIDENT_TOL / 10
    ts = sample_targets(poses, CompletionConfig(num_targets=16))
    np.testing.assert_allclose(_centres(ts), np.tile([1, 2, 3], (16, 1)), atol=1e-6)
    assert {t.spline_index for t in ts} == {0}
    axes = np.array([invert_pose(t.cam_from_world)[:3, 2] for t in ts])
    assert np.abs(axes @ axes.T - np.eye(16)).max() < 0.99  # all directions distinct


def test_single_panorama_and_forward_layout_fall_back_to_directions():
    ts = sample_targets(_poses([[0, 0, 0]]), CompletionConfig(num_targets=6, layout=TargetLayout.FORWARD))
    axes = np.array([invert_pose(t.cam_from_world)[:3, 2] for t in ts])
    assert len(ts) == 6 and np.abs(axes @ axes.T - np.eye(6)).max() < 0.99


def test_directions_cover_the_sphere():
    ts = sample_targets(_poses([[0, 0, 0]]), CompletionConfig(num_targets=16, size=16))
    dirs = np.random.default_rng(0).normal(size=(4000, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    seen = np.zeros(len(dirs), bool)
    for t in ts:
        cam = dirs @ t.cam_from_world[:3, :3].T
        z = cam[:, 2]
        seen |= (z > 0) & (np.abs(cam[:, 0]) <= z) & (np.abs(cam[:, 1]) <= z)  # FoV 90 square
    assert seen.all()


def test_duplicate_consecutive_centres_are_merged():
    ts = sample_targets(_poses([[0, 0, 0], [0, 0, 0], [1, 0, 0], [2, 0, 0]]), CompletionConfig(num_targets=4))
    assert np.all(np.isfinite(_centres(ts)))


def test_bad_poses_raise():
    with pytest.raises(InputError, match="^pano_world_from_cam: expected at least one"):
        sample_targets([], CompletionConfig())
    with pytest.raises(InputError, match="^pano_world_from_cam: expected finite"):
        sample_targets([np.eye(3)], CompletionConfig())
