"""Tests of relative pose on bearings and pose averaging (panoimager_ros/prior/relpose.py)."""

from __future__ import annotations

import numpy as np
import pytest

from panoimager_ros.geometry.se3 import axis_angle_to_matrix, make_pose, rotation_error_deg
from panoimager_ros.prior import registration
from panoimager_ros.prior import relpose as rp

P = rp.RansacParams(threshold_deg=0.3, iterations=1000, seed=0)


def _unit(x: np.ndarray) -> np.ndarray:
    return x / np.linalg.norm(x, axis=-1, keepdims=True)


def room_points(n: int = 500, seed: int = 0) -> np.ndarray:
    """World points (n, 3) on the walls of a 6 x 3 x 5 box around the origin."""
    rng = np.random.default_rng(seed)
    d = _unit(rng.normal(size=(n, 3)))
    half = np.array([3.0, 1.5, 2.5])
    return d * np.min(half / np.maximum(np.abs(d), 1e-9), axis=1, keepdims=True)


def bearings(points: np.ndarray, world_from_cam: np.ndarray, noise_deg: float = 0.0, seed: int = 0) -> np.ndarray:
    local = (points - world_from_cam[:3, 3]) @ world_from_cam[:3, :3]
    f = _unit(local)
    if noise_deg > 0:
        f = _unit(f + np.random.default_rng(seed + 1000).normal(0, np.radians(noise_deg) / np.sqrt(2), f.shape))
    return f


def pair_data(t: np.ndarray, outliers: int = 0, noise_deg: float = 0.03, seed: int = 0):
    """Bearings of room points in cam i = world and cam j, and the true cam_j_from_cam_i (R, t)."""
    x = room_points(500, seed)
    world_from_j = make_pose(axis_angle_to_matrix([0.1, 0.7, -0.05]), t)
    f_i, f_j = bearings(x, np.eye(4)), bearings(x, world_from_j, noise_deg, seed)
    if outliers:
        f_j[:outliers] = _unit(np.random.default_rng(seed + 9).normal(size=(outliers, 3)))
    j_from_i = np.linalg.inv(world_from_j)
    return f_i, f_j, j_from_i[:3, :3], j_from_i[:3, 3]


def test_angle_and_kabsch_known_values() -> None:
    a, b = np.array([1.0, 0, 0]), np.array([0, 1.0, 0])
    assert rp.angle_deg(a, b) == pytest.approx(90.0)
    assert rp.angle_deg(a, a) == pytest.approx(0.0, abs=1e-12)
    r = axis_angle_to_matrix([0.3, -0.2, 0.9])
    src = _unit(np.random.default_rng(0).normal(size=(20, 3)))
    np.testing.assert_allclose(rp.kabsch_rotation(src, src @ r.T), r, atol=1e-12)


def test_ransac_rotation_with_outliers() -> None:
    f_i, f_j, r, _ = pair_data(np.zeros(3), outliers=150)
    r_est, inl = rp.ransac_rotation(f_i, f_j, P)
    assert rotation_error_deg(r_est, r) < 0.02
    assert inl[150:].mean() > 0.95 and inl[:150].mean() < 0.05


def test_eight_point_and_epipolar_error_noiseless() -> None:
    f_i, f_j, r, t = pair_data(np.array([0.4, 0.1, -0.2]), noise_deg=0.0)
    e = rp.eight_point(f_i[:40], f_j[:40])
    true_e = rp.skew(t) @ r
    e, true_e = e / np.linalg.norm(e), true_e / np.linalg.norm(true_e)
    assert min(np.abs(e - true_e).max(), np.abs(e + true_e).max()) < 1e-8
    assert rp.epipolar_error(true_e, f_i, f_j).max() < 1e-9
    batched = rp.eight_point(np.stack([f_i[:8], f_i[8:16]]), np.stack([f_j[:8], f_j[8:16]]))
    assert batched.shape == (2, 3, 3)


def _rotate_about(v: np.ndarray, axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rodrigues, written here: each row of v (N, 3) turned by angle (N,) about the unit axis (3,)."""
    c, s = np.cos(angle)[:, None], np.sin(angle)[:, None]
    return v * c + np.cross(axis, v) * s + np.outer(v @ axis, axis) * (1 - c)


@pytest.mark.parametrize("thr_deg", [0.3, 2.0])
def test_epipolar_inliers_at_a_known_angular_error(thr_deg: float) -> None:
    # Turning f_j by alpha about the baseline t (in j) moves it off its epipolar plane span(t, R f_i)
    # by an angle whose sine is sin(alpha) |f_j x t|, and turns the plane seen from i, span(R^T t,
    # R^T f_j), by alpha about R^T t, so f_i is off it by sin(alpha) |f_i x R^T t|: the mean of the
    # two sines is known exactly. Put it 3 % under / over sin(thr): inliers exactly the under ones.
    f_i, f_j, r, t = pair_data(np.array([0.4, 0.1, -0.2]), noise_deg=0.0)
    t_hat = t / np.linalg.norm(t)
    perp_j = np.linalg.norm(np.cross(f_j, t_hat), axis=1)
    perp_i = np.linalg.norm(np.cross(f_i, r.T @ t_hat), axis=1)
    keep = (perp_i > 0.3) & (perp_j > 0.3)  # away from the epipoles
    f_i, f_j, perp_i, perp_j = f_i[keep], f_j[keep], perp_i[keep], perp_j[keep]
    n = len(f_i)
    assert n > 100
    under = np.arange(n) % 2 == 0
    mean_sine = np.sin(np.radians(thr_deg)) * np.where(under, 0.97, 1.03)
    alpha = np.arcsin(mean_sine / ((perp_i + perp_j) / 2)) * np.where(np.arange(n) % 4 < 2, 1.0, -1.0)
    f_j_off = _rotate_about(f_j, t_hat, alpha)
    e = rp.skew(t) @ r
    got = rp.epipolar_inliers(np.stack([e, 5.0 * e]), f_i, f_j_off, np.radians(thr_deg))  # any scale of E
    assert got.shape == (2, n)
    np.testing.assert_array_equal(got[0], under)
    np.testing.assert_array_equal(got[1], under)
    # The exact correspondences are all inliers.
    assert rp.epipolar_inliers(e[None], f_i, f_j, np.radians(thr_deg)).all()


def test_decompose_and_triangulate() -> None:
    f_i, f_j, r, t = pair_data(np.array([0.4, 0.1, -0.2]), noise_deg=0.0)
    r_d, t_d = rp.decompose_essential(rp.skew(t) @ r, f_i, f_j)
    np.testing.assert_allclose(r_d, r, atol=1e-6)  # the matrix itself: a trace-based angle misses non-rotations
    np.testing.assert_allclose(t_d, t / np.linalg.norm(t), atol=1e-8)
    x = room_points(500, 0)
    d_i, d_j = rp.triangulate_depths(f_i, f_j, r, t)
    np.testing.assert_allclose(d_i, np.linalg.norm(x, axis=1), rtol=1e-8)
    np.testing.assert_allclose(d_i[:, None] * f_i @ r.T + t, d_j[:, None] * f_j, atol=1e-8)


def test_estimate_pair_translation_is_essential() -> None:
    f_i, f_j, r, t = pair_data(np.array([0.5, 0.05, 0.3]), outliers=100)
    pose = rp.estimate_pair(f_i, f_j, P)
    assert pose.model is rp.PairModel.ESSENTIAL
    assert rotation_error_deg(pose.R, r) < 0.1
    assert rp.angle_deg(pose.t, t / np.linalg.norm(t)) < 1.0
    assert pose.inliers[:100].mean() < 0.1 and pose.residual_deg < P.threshold_deg


def test_needed_iterations_follow_the_textbook_formula() -> None:
    # n = log(1 - confidence) / log(1 - w^s): the draws that give one all-inlier minimal set
    for frac, sample, conf in ((0.5, 8, 0.999), (0.3, 2, 0.99), (0.9, 5, 0.999)):
        want = int(np.ceil(np.log(1 - conf) / np.log(1 - frac ** sample)))
        assert rp._needed_iterations(frac, sample, 10**9, conf) == want
    assert rp._needed_iterations(0.5, 8, 10**9) == int(np.ceil(np.log(1e-3) / np.log(1 - 0.5 ** 8)))  # default 0.999
    assert rp._needed_iterations(0.5, 8, 100, 0.999) == 100  # capped
    assert rp._needed_iterations(0.0, 8, 77, 0.999) == 77  # no inlier yet: the cap
    assert rp._needed_iterations(1.0, 8, 77, 0.999) == 1  # all inliers: one draw suffices


@pytest.mark.parametrize("seed", range(4))
def test_decompose_when_the_points_are_nearer_than_one_baseline(seed: int) -> None:
    # Cheirality counts depths > 0, whatever the unit: points 0.2-0.5 from camera i, camera j 2 away.
    rng = np.random.default_rng(seed)
    x = _unit(rng.normal(size=(60, 3))) * rng.uniform(0.2, 0.5, (60, 1))
    world_from_j = make_pose(axis_angle_to_matrix(rng.normal(0, 0.6, 3)), 2.0 * _unit(rng.normal(size=3)))
    j_from_i = np.linalg.inv(world_from_j)
    r, t = j_from_i[:3, :3], j_from_i[:3, 3]
    f_i, f_j = bearings(x, np.eye(4)), bearings(x, world_from_j)
    r_d, t_d = rp.decompose_essential(rp.skew(t) @ r, f_i, f_j)
    np.testing.assert_allclose(r_d, r, atol=1e-6)
    np.testing.assert_allclose(t_d, t / np.linalg.norm(t), atol=1e-8)
    # one correspondence: the one candidate of four that puts it in front of both cameras
    r_1, t_1 = rp.decompose_essential(rp.skew(t) @ r, f_i[:1], f_j[:1])
    d_i, d_j = rp.triangulate_depths(f_i[:1], f_j[:1], r_1, t_1)
    assert d_i[0] > 0 and d_j[0] > 0 and r_1.shape == (3, 3)


def _epipolar_angles_deg(r: np.ndarray, t: np.ndarray, f_i: np.ndarray, f_j: np.ndarray) -> np.ndarray:
    """Textbook symmetric epipolar error, written here: the mean of the angles of f_j to the plane
    span(t, R f_i) and of f_i to the plane span(R^T t, R^T f_j) (deg)."""
    n_j = np.cross(t, f_i @ r.T)
    n_i = np.cross(r.T @ t, f_j @ r)
    a_j = np.arcsin(np.abs(np.sum(n_j * f_j, 1)) / np.linalg.norm(n_j, axis=1))
    a_i = np.arcsin(np.abs(np.sum(n_i * f_i, 1)) / np.linalg.norm(n_i, axis=1))
    return np.degrees(0.5 * (a_i + a_j))


def test_essential_pose_reports_its_own_residual_parallax_and_counts() -> None:
    f_i, f_j, r, t = pair_data(np.array([0.5, 0.05, 0.3]), outliers=100)
    pose = rp.estimate_pair(f_i, f_j, P)
    assert pose.model is rp.PairModel.ESSENTIAL
    assert pose.num_essential_inliers == int(pose.inliers.sum()) > 350
    assert np.linalg.norm(pose.t) == pytest.approx(1.0, abs=1e-12)  # a unit direction
    err = _epipolar_angles_deg(pose.R, pose.t, f_i[pose.inliers], f_j[pose.inliers])
    assert pose.residual_deg == pytest.approx(float(np.median(err)), rel=1e-6)
    assert err.max() < P.threshold_deg
    # parallax: median angle between R f_i and f_j over the true correspondences (R fitted, so loose)
    true_parallax = float(np.median(rp.angle_deg(f_i[100:] @ r.T, f_j[100:])))
    assert pose.parallax_deg == pytest.approx(true_parallax, rel=0.15)
    r_rot, in_rot = rp.ransac_rotation(f_i, f_j, P)  # the rotation model it was compared with
    assert pose.num_rotation_inliers == int(in_rot.sum()) < 0.5 * pose.num_essential_inliers


def test_essential_inliers_nearer_than_one_baseline_are_kept() -> None:
    # half the points 0.3-0.5 from camera i (under one baseline of 0.8), half on the room's walls:
    # the re-thresholding keeps every point in front of both cameras, whatever its depth
    rng = np.random.default_rng(3)
    near = _unit(rng.normal(size=(150, 3))) * rng.uniform(0.3, 0.5, (150, 1))
    x = np.concatenate([near, room_points(150, 3)])
    world_from_j = make_pose(axis_angle_to_matrix(np.array([0.05, 0.4, 0.0])), np.array([0.7, 0.1, 0.37]))
    f_i, f_j = bearings(x, np.eye(4)), bearings(x, world_from_j, 0.02, 3)
    j_from_i = np.linalg.inv(world_from_j).astype(np.float64)
    pose = rp.estimate_pair(f_i, f_j, P)
    assert pose.model is rp.PairModel.ESSENTIAL and rotation_error_deg(pose.R, j_from_i[:3, :3]) < 0.1
    d_i, _ = rp.triangulate_depths(f_i, f_j, pose.R, pose.t)
    assert (d_i[:150] < 1).mean() > 0.9  # the near half is under one baseline
    assert pose.inliers[:150].mean() > 0.9 and pose.inliers[150:].mean() > 0.9


@pytest.mark.parametrize("n", [1, 2, 5])
def test_too_few_matches_give_a_rotation_with_its_residual(n: int) -> None:
    f_i, f_j, r, _ = pair_data(np.zeros(3), noise_deg=0.05)
    pose = rp.estimate_pair(f_i[:n], f_j[:n], P)
    assert pose.model is rp.PairModel.ROTATION and pose.num_essential_inliers == 0
    np.testing.assert_array_equal(pose.t, np.zeros(3))
    assert pose.parallax_deg == 0.0 and pose.inliers.dtype == bool  # no essential inliers: no parallax measured
    if n == 1:  # no rotation can be fitted on one bearing: the identity, no inlier, no residual
        np.testing.assert_array_equal(pose.R, np.eye(3))
        assert not pose.inliers.any() and np.isnan(pose.residual_deg) and pose.num_rotation_inliers == 0
        return
    assert pose.num_rotation_inliers == int(pose.inliers.sum()) == n
    want = float(np.median(rp.angle_deg(f_i[:n] @ pose.R.T, f_j[:n])))
    assert pose.residual_deg == pytest.approx(want, rel=1e-9) and 0 < pose.residual_deg < P.threshold_deg
    assert rotation_error_deg(pose.R, r) < 0.2


def test_refinement_is_robust_to_a_few_outliers() -> None:
    # 20 of 400 bearings wrong: the soft-L1 refinement from the true pose stays on it
    f_i, f_j, r, t = pair_data(np.array([0.5, 0.05, 0.3]), outliers=20)
    r_x, t_x = rp.refine_relpose(r, t, f_i, f_j, 0.3)
    assert rotation_error_deg(r_x, r) < 0.1 and rp.angle_deg(t_x, t / np.linalg.norm(t)) < 0.5  # least squares: 0.75, 2.9
    assert np.linalg.norm(t_x) == pytest.approx(1.0, abs=1e-12)


def test_eight_matches_suffice_for_an_essential_model() -> None:
    f_i, f_j, r, t = pair_data(np.array([0.5, 0.05, 0.3]), noise_deg=0.0)
    pose = rp.estimate_pair(f_i[:8], f_j[:8], P)
    assert pose.model is rp.PairModel.ESSENTIAL and rotation_error_deg(pose.R, r) < 1e-3
    assert rp.angle_deg(pose.t, t / np.linalg.norm(t)) < 1e-2


def test_rotation_ransac_finds_ten_percent_inliers() -> None:
    # 50 true correspondences among 500: one all-inlier pair in ~690 draws, within the cap of 1000
    f_i, f_j, r, _ = pair_data(np.zeros(3), outliers=450)
    r_est, inl = rp.ransac_rotation(f_i, f_j, rp.RansacParams(threshold_deg=0.3, iterations=20000, seed=0))
    assert rotation_error_deg(r_est, r) < 0.05 and inl[450:].all() and inl[:450].mean() < 0.01


def test_weighted_kabsch_ignores_zero_weights() -> None:
    r = axis_angle_to_matrix(np.array([0.3, -0.2, 0.9]))
    src = _unit(np.random.default_rng(0).normal(size=(20, 3)))
    dst = src @ r.T
    dst[:5] = _unit(np.random.default_rng(1).normal(size=(5, 3)))  # corrupted, weight 0
    w = np.array([0.0] * 5 + [1.0] * 15)
    np.testing.assert_allclose(rp.kabsch_rotation(src, dst, w), r, atol=1e-12)
    assert rotation_error_deg(rp.kabsch_rotation(src, dst), r) > 1.0  # unweighted, they pull it off


def test_small_parallax_gives_the_rotation_of_the_essential_inliers() -> None:
    # a 3 cm baseline: 0.6 deg of parallax, more than the 0.3 deg rotation threshold keeps but under
    # min_parallax: a rotation, fitted on the essential inliers (all the true correspondences)
    f_i, f_j, r, _ = pair_data(np.array([0.03, 0.0, 0.0]), outliers=100)
    pose = rp.estimate_pair(f_i, f_j, P)
    _, in_rot = rp.ransac_rotation(f_i, f_j, P)
    assert pose.model is rp.PairModel.ROTATION and np.all(pose.t == 0)
    assert pose.inliers[100:].all() and pose.inliers[:100].mean() < 0.05 and in_rot.sum() < 0.5 * 400
    assert pose.num_rotation_inliers == pose.num_essential_inliers == int(pose.inliers.sum())
    assert 0.3 < pose.parallax_deg < P.min_parallax_deg and rotation_error_deg(pose.R, r) < 0.1
    want = float(np.median(rp.angle_deg(f_i[pose.inliers] @ pose.R.T, f_j[pose.inliers])))
    assert pose.residual_deg == pytest.approx(want, rel=1e-9)


def test_a_hint_lets_a_short_ransac_find_the_model() -> None:
    # 60 % outliers: one chunk of 8-point draws (iterations=128) holds an all-inlier sample with
    # ~8 % probability, so alone it fails; started from a hint's inliers it finds the pose.
    f_i, f_j, r, t = pair_data(np.array([0.5, 0.05, 0.3]), outliers=300)
    p = rp.RansacParams(threshold_deg=0.3, iterations=128, seed=0)
    alone = rp.estimate_pair(f_i, f_j, p)
    assert rotation_error_deg(alone.R, r) > 1.0 or alone.inliers[300:].mean() < 0.5
    hint = rp.PairPose(rp.PairModel.ESSENTIAL, r, t / np.linalg.norm(t), np.ones(1, bool), 0.0, 5.0, 0, 1)
    pose = rp.estimate_pair(f_i, f_j, p, hint=hint)
    assert pose.model is rp.PairModel.ESSENTIAL and rotation_error_deg(pose.R, r) < 0.05
    assert pose.inliers[300:].mean() > 0.95 and pose.inliers[:300].mean() < 0.02
    rot_hint = rp.PairPose(rp.PairModel.ROTATION, r, np.zeros(3), np.ones(1, bool), 0.0, 0.0, 1, 0)
    assert rp._hint_init(rot_hint, f_i, f_j, p)[0] is None  # a rotation hint has no epipolar inliers to give


@pytest.mark.parametrize("baseline", [0.0, 0.005])
def test_estimate_pair_rotation_never_invents_translation(baseline: float) -> None:
    f_i, f_j, r, _ = pair_data(np.array([baseline, 0.0, 0.0]), outliers=100)
    pose = rp.estimate_pair(f_i, f_j, P)
    assert pose.model is rp.PairModel.ROTATION
    np.testing.assert_array_equal(pose.t, np.zeros(3))
    assert rotation_error_deg(pose.R, r) < 0.1
    assert 0.0 <= pose.parallax_deg < 0.5 * P.min_parallax_deg  # measured, not a placeholder
    assert pose.num_rotation_inliers == int(pose.inliers.sum()) >= 0.9 * pose.num_essential_inliers > 300


def test_identical_bearings_are_identity_rotation() -> None:
    f = _unit(np.random.default_rng(4).normal(size=(200, 3)))
    pose = rp.estimate_pair(f, f.copy(), P)
    assert pose.model is rp.PairModel.ROTATION and rotation_error_deg(pose.R, np.eye(3)) < 1e-4


def _graph(centres: np.ndarray, seed: int = 0):
    """Exact pairwise edges (all pairs) of cameras at ``centres`` seeing shared room points."""
    rng = np.random.default_rng(seed)
    x = room_points(300, seed)
    poses = [np.eye(4)] + [make_pose(axis_angle_to_matrix(rng.normal(0, 0.5, 3)), c) for c in centres[1:]]
    f = [bearings(x, p, 0.01, seed + k) for k, p in enumerate(poses)]
    idx = np.stack([np.arange(len(x))] * 2, axis=1)
    edges = []
    for i in range(len(poses)):
        for j in range(i + 1, len(poses)):
            edges.append(rp.PairEdge(i, j, rp.estimate_pair(f[i], f[j], P), idx))
    return poses, f, edges


@pytest.mark.parametrize("kind", ["orbit", "collinear"])
def test_global_poses_recover_trajectory(kind: str) -> None:
    if kind == "orbit":
        centres = np.array([[0, 0, 0], [0.6, 0.1, 0.2], [0.9, -0.1, 0.9], [0.1, 0.05, 0.8]])
    else:  # collinear: directions alone cannot fix the spacing, shared points must
        centres = np.array([[0, 0, 0], [0.2, 0, 0.1], [0.6, 0, 0.3], [0.8, 0, 0.4]])
    poses, f, edges = _graph(centres)
    assert all(e.pose.model is rp.PairModel.ESSENTIAL for e in edges)
    rots = registration.global_rotations(len(poses), edges)
    for r, p in zip(rots, poses):
        assert rotation_error_deg(r, p[:3, :3]) < 0.05
    depths = [rp.edge_depths(e, f[e.i], f[e.j]) for e in edges]
    scales = rp.relative_scales(edges, depths)
    assert scales[0] == pytest.approx(1.0) and np.isfinite(scales).all()
    c = rp.global_centres(len(poses), edges, rots, scales)
    c = c / np.linalg.norm(c[1])
    np.testing.assert_allclose(c, centres / np.linalg.norm(centres[1]), atol=0.01)


def test_rotation_edges_pin_centres_together() -> None:
    centres = np.zeros((3, 3))
    poses, _, edges = _graph(centres, seed=2)
    assert all(e.pose.model is rp.PairModel.ROTATION for e in edges)
    c = rp.global_centres(3, edges, registration.global_rotations(3, edges), np.full(len(edges), np.nan))
    np.testing.assert_allclose(c, 0.0, atol=1e-12)
    assert rp.connected_to_first(3, [(0, 1)]).tolist() == [True, True, False]


# ------------------------------------------------------------ guided matching

def test_guided_matching_finds_what_the_ratio_test_rejects() -> None:
    from panoimager_ros.prior.features import Detector, PanoFeatures
    from panoimager_ros.prior.guided import guided_matches

    f_i, f_j, r, t = pair_data(np.array([1.0, 0.2, 0.4]), noise_deg=0.02)
    rng = np.random.default_rng(0)
    base = rng.normal(size=(len(f_i) // 2, 16)).astype(np.float32)
    desc = np.concatenate([base, base + 0.004 * rng.normal(size=base.shape).astype(np.float32)])  # twins
    a = PanoFeatures(f_i, desc, np.zeros(len(f_i), np.int64), Detector.SIFT)
    b = PanoFeatures(f_j, desc + 0.01 * rng.normal(size=desc.shape).astype(np.float32), np.zeros(len(f_j), np.int64),
                     Detector.SIFT)
    pose = rp.PairPose(rp.PairModel.ESSENTIAL, r, t / np.linalg.norm(t), np.ones(1, bool), 0.0, 5.0, 0, 1)
    m = guided_matches(a, b, pose, np.radians(0.2), 0.8)
    assert len(m) > 0.8 * len(f_i)
    assert np.mean(m[:, 0] == m[:, 1]) > 0.99
    from panoimager_ros.prior.features import match_features
    assert len(match_features(a, b)) < 0.4 * len(f_i)  # unguided, the twins fail the ratio test


def test_guided_candidates_equal_the_dense_symmetric_rule() -> None:
    """The pruned candidate search (first half dense, second half on survivors) against the dense
    symmetric epipolar rule it replaces (the oracle), and the distances against plain gathers."""
    from panoimager_ros.prior.features import Detector, PanoFeatures
    from panoimager_ros.prior.guided import _candidates, _normals_in_i, guided_matches

    f_i, f_j, r, t = pair_data(np.array([0.7, -0.2, 0.3]), noise_deg=0.3)
    pose = rp.PairPose(rp.PairModel.ESSENTIAL, r, t / np.linalg.norm(t), np.ones(1, bool), 0.0, 5.0, 0, 1)
    thr = np.radians(0.5)
    rows, cols = _candidates(pose, f_i, f_j, _normals_in_i(pose, f_j), thr)
    e = (rp.skew(pose.t) @ pose.R).astype(np.float32)
    fi, fj = f_i.astype(np.float32), f_j.astype(np.float32)
    n_j = fi @ e.T
    n_j /= np.linalg.norm(n_j, axis=1, keepdims=True)
    n_i = fj @ e
    n_i /= np.linalg.norm(n_i, axis=1, keepdims=True)
    want = set(zip(*np.nonzero(np.abs(n_j @ fj.T) + np.abs(fi @ n_i.T) < 2 * np.sin(thr))))
    got = set(zip(rows.tolist(), cols.tolist()))
    assert len(got ^ want) <= max(1, len(want) // 1000) and len(want) > len(f_i)  # rounding at the bound only
    rng = np.random.default_rng(3)
    desc = rng.normal(size=(len(f_i), 32)).astype(np.float32)
    a = PanoFeatures(f_i, desc, np.zeros(len(f_i), np.int64), Detector.SIFT)
    b = PanoFeatures(f_j, desc + 0.05 * rng.normal(size=desc.shape).astype(np.float32),
                     np.zeros(len(f_j), np.int64), Detector.SIFT)
    m = guided_matches(a, b, pose, thr, 0.8)
    assert len(m) > 0.9 * len(f_i) and np.mean(m[:, 0] == m[:, 1]) > 0.99


def test_pair_models_in_lists_compare_by_identity() -> None:
    """``in`` / ``index`` / ``remove`` / ``count`` on lists of models: identity, never a field-wise array ==
    (which raises 'truth value of an array ... is ambiguous', issue 28); equal contents are still two models."""
    f_i, f_j, r, t = pair_data(np.array([0.7, -0.2, 0.3]))
    poses = [rp.PairPose(rp.PairModel.ESSENTIAL, r, t, np.ones(len(f_i), bool), 0.1, 5.0, 0, len(f_i))
             for _ in range(3)]
    edges = [rp.PairEdge(0, k, p, np.zeros((len(f_i), 2), np.int64)) for k, p in enumerate(poses)]
    for items in (poses, edges):
        assert items.index(items[2]) == 2 and items[1] in items and items.count(items[0]) == 1
        assert items[0] != items[1]  # the same numbers, two distinct models
        items.remove(items[1])
        assert len(items) == 2
