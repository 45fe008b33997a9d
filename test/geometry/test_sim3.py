"""panoimager_ros.geometry.sim3: similarities and trajectory alignment against known transforms."""

from __future__ import annotations

import numpy as np
import pytest

from panoimager_ros.geometry.se3 import axis_angle_to_matrix, make_pose, rotation_error_deg
from panoimager_ros.geometry.sim3 import AlignmentError, Sim3, align_trajectories


def _random_poses(rng: np.random.Generator, centres: np.ndarray) -> list[np.ndarray]:
    return [make_pose(axis_angle_to_matrix(rng.normal(0, 1, 3)), c) for c in centres]


def _known_sim3(rng: np.random.Generator) -> Sim3:
    return Sim3(2.7, axis_angle_to_matrix(rng.normal(0, 1, 3)), rng.normal(0, 3, 3))


def _apply_by_hand(sim: Sim3, pose: np.ndarray) -> np.ndarray:
    """Independent oracle: the similarity's matrix on the centre, its rotation on the axes."""
    out = np.eye(4)
    out[:3, :3] = sim.rotation @ pose[:3, :3]
    out[:3, 3] = (sim.matrix @ np.append(pose[:3, 3], 1.0))[:3]
    return out


def test_compose_inverse_and_matrix_agree() -> None:
    rng = np.random.default_rng(0)
    a, b = _known_sim3(rng), _known_sim3(rng)
    x = rng.normal(0, 1, (5, 3))
    np.testing.assert_allclose(a.compose(b).apply_points(x), a.apply_points(b.apply_points(x)), atol=1e-12)
    np.testing.assert_allclose(a.inverse().apply_points(a.apply_points(x)), x, atol=1e-12)
    np.testing.assert_allclose(a.compose(b).matrix, a.matrix @ b.matrix, atol=1e-12)
    pose = _random_poses(rng, x[:1])[0]
    np.testing.assert_allclose(a.apply_pose(pose), _apply_by_hand(a, pose), atol=1e-12)


@pytest.mark.parametrize("n", [4, 8])
def test_a_known_sim3_is_recovered_from_spread_centres(n: int) -> None:
    rng = np.random.default_rng(n)
    truth = _known_sim3(rng)
    src = _random_poses(rng, rng.normal(0, 1, (n, 3)))
    dst = [_apply_by_hand(truth, p) for p in src]
    al = align_trajectories(src, dst)
    assert al.method == "umeyama"
    assert al.dst_from_src.scale == pytest.approx(truth.scale, rel=1e-9)
    np.testing.assert_allclose(al.dst_from_src.rotation, truth.rotation, atol=1e-9)
    np.testing.assert_allclose(al.dst_from_src.translation, truth.translation, atol=1e-9)
    assert al.rms < 1e-9 and al.rotation_rms_deg < 1e-5


def test_rotations_method_keeps_a_short_noisy_baseline_level() -> None:
    rng = np.random.default_rng(3)
    truth = _known_sim3(rng)
    src = _random_poses(rng, rng.normal(0, 0.02, (4, 3)))  # a 4 cm scan (a rotation scan's wobble)
    dst = [_apply_by_hand(truth, p) for p in src]
    for d in dst:  # 5 mm of noise on the target centres, exact orientations
        d[:3, 3] += rng.normal(0, 0.005 * truth.scale, 3)
    auto, rot = align_trajectories(src, dst), align_trajectories(src, dst, method="rotations")
    assert (auto.method, rot.method) == ("umeyama", "rotations")
    err = [rotation_error_deg(a.dst_from_src.rotation, truth.rotation) for a in (auto, rot)]
    assert err[1] < 1e-6 and err[0] > 1.0  # the centres alone tilt the rotation by degrees
    with pytest.raises(AlignmentError, match="auto or rotations"):
        align_trajectories(src, dst, method="icp")


@pytest.mark.parametrize("n", [2, 3])
def test_two_or_three_collinear_cameras_use_their_rotations(n: int) -> None:
    rng = np.random.default_rng(10 + n)
    truth = _known_sim3(rng)
    line = np.outer(np.linspace(0, 1, n), [0.3, -0.2, 0.1])  # collinear centres: roll about the line is free
    src = _random_poses(rng, line)
    dst = [_apply_by_hand(truth, p) for p in src]
    al = align_trajectories(src, dst)
    assert al.method == "rotations"
    assert al.dst_from_src.scale == pytest.approx(truth.scale, rel=1e-9)
    np.testing.assert_allclose(al.dst_from_src.rotation, truth.rotation, atol=1e-9)
    assert al.rms < 1e-9


def test_noise_gives_a_residual_relative_to_the_extent() -> None:
    rng = np.random.default_rng(3)
    src = _random_poses(rng, rng.normal(0, 1, (6, 3)))
    dst = [_apply_by_hand(Sim3.identity(), p) for p in src]
    for p in dst:
        p[:3, 3] += rng.normal(0, 0.05, 3)
    al = align_trajectories(src, dst)
    extent = max(np.linalg.norm(p[:3, 3] - np.mean([q[:3, 3] for q in dst], 0)) for p in dst)
    assert 0.0 < al.rms < 0.2 and al.relative == pytest.approx(al.rms / extent)


def test_se3_keeps_unit_scale() -> None:
    rng = np.random.default_rng(4)
    src = _random_poses(rng, rng.normal(0, 1, (5, 3)))
    dst = [_apply_by_hand(Sim3(3.0, np.eye(3), np.zeros(3)), p) for p in src]
    assert align_trajectories(src, dst, with_scale=False).dst_from_src.scale == 1.0


def test_degenerate_inputs_are_refused() -> None:
    rng = np.random.default_rng(5)
    poses = _random_poses(rng, rng.normal(0, 1, (3, 3)))
    with pytest.raises(AlignmentError, match="one target pose per source pose"):
        align_trajectories(poses, poses[:2])
    with pytest.raises(AlignmentError, match="at least 2 cameras"):
        align_trajectories(poses[:1], poses[:1])
    still = _random_poses(rng, np.zeros((3, 3)))  # a pure rotation: all centres in one place
    with pytest.raises(AlignmentError, match="cameras that move"):
        align_trajectories(still, poses)
    with pytest.raises(AlignmentError, match="finite"):
        align_trajectories([np.full((4, 4), np.nan)] * 3, poses)


def test_refusals_name_the_input_and_what_was_expected() -> None:
    rng = np.random.default_rng(6)
    poses = _random_poses(rng, rng.normal(0, 1, (3, 3)))
    cases = [
        ((poses, poses[:2]), r"^trajectory alignment: expected one target pose per source pose, got 2 for 3$"),
        ((poses[:1], poses[:1]), r"^trajectory alignment: expected at least 2 cameras, got 1$"),
        (([p[:3] for p in poses], poses), r"^source poses: expected finite \(4, 4\) world_from_cam poses, got shape "
                                          r"\(3, 3, 4\)$"),
        ((poses, [np.full((4, 4), np.inf)] * 3), r"^target poses: expected finite \(4, 4\)"),
        ((_random_poses(rng, np.zeros((3, 3))), poses), r"^trajectory alignment: expected cameras that move "
                                                        r"\(baselines: source extent 0, .*a pure rotation has no scale$"),
    ]
    for (src, dst), message in cases:
        with pytest.raises(AlignmentError, match=message):
            align_trajectories(src, dst)
    with pytest.raises(AlignmentError, match=r"^trajectory alignment method: expected auto or rotations, got 'x'$"):
        align_trajectories(poses, poses, method="x")
    backwards = [make_pose(p[:3, :3], -p[:3, 3]) for p in poses]  # centres mirrored, orientations kept
    with pytest.raises(AlignmentError, match=r"^trajectory alignment: the two trajectories run in opposite "
                                             r"directions \(negative scale\): expected the same cameras in both$"):
        align_trajectories(poses, backwards, method="rotations")


def test_three_spread_cameras_are_enough_for_umeyama() -> None:
    rng = np.random.default_rng(7)
    src = _random_poses(rng, np.array([[0.0, 0, 0], [1.0, 0, 0], [0.0, 1.0, 0.3]]))
    sim = _known_sim3(rng)
    al = align_trajectories(src, [_apply_by_hand(sim, p) for p in src])
    assert al.method == "umeyama" and al.dst_from_src.scale == pytest.approx(2.7)


def test_rotations_method_scale_and_offset_on_a_line() -> None:
    # collinear centres far from the origin, shrunk by 0.5 (a scale under 1 is a scale)
    rng = np.random.default_rng(8)
    src = _random_poses(rng, np.array([[5.0, 5, 5], [6.0, 5, 5], [7.0, 5, 5]]))
    sim = Sim3(0.5, axis_angle_to_matrix(np.array([0.1, 0.4, -0.2])), np.array([3.0, -1.0, 2.0]))
    dst = [_apply_by_hand(sim, p) for p in src]
    al = align_trajectories(src, dst)
    assert al.method == "rotations" and al.dst_from_src.scale == pytest.approx(0.5)
    np.testing.assert_allclose(al.dst_from_src.translation, sim.translation, atol=1e-9)
    rigid = align_trajectories(src, dst, with_scale=False)
    assert rigid.dst_from_src.scale == 1.0 and rigid.method == "rotations"
    np.testing.assert_allclose(rigid.dst_from_src.apply_points(np.array([6.0, 5, 5])), dst[1][:3, 3], atol=1e-9)


@pytest.mark.parametrize("deg", [3.0, 179.0])
def test_residuals_are_the_rms_of_centres_and_orientations(deg: float) -> None:
    # every target orientation turned by deg about its own axis, the centres kept: the alignment (on
    # the centres) stays the identity, the orientation residual is deg; one centre moved by 0.3
    rng = np.random.default_rng(9)
    src = _random_poses(rng, rng.normal(0, 1, (5, 3)))
    dst = []
    for p in src:
        q = p.copy()
        q[:3, :3] = p[:3, :3] @ axis_angle_to_matrix(np.radians(deg) * np.array([0.0, 0.0, 1.0]))
        dst.append(q)
    al = align_trajectories(src, dst)
    assert al.rotation_rms_deg == pytest.approx(deg, abs=1e-6) and al.rms < 1e-9
    dst[0][:3, 3] += np.array([0.3, 0.0, 0.0])
    al = align_trajectories(src, dst)
    mapped = al.dst_from_src.apply_points(np.array([p[:3, 3] for p in src]))
    c_dst = np.array([p[:3, 3] for p in dst])
    want = np.sqrt(np.mean(np.sum((mapped - c_dst) ** 2, axis=1)))  # root of the mean squared distance
    assert al.rms == pytest.approx(want, rel=1e-12) and 0.0 < al.rms < 0.3
