"""Known-value tests of the benchmark metrics."""

from __future__ import annotations

import numpy as np
import pytest

from panoimager_ros.core.errors import InputError
from panoimager_ros.eval.metrics import ate, depth_metrics, psnr, rotation_error_deg, rpe, ssim
from panoimager_ros.geometry.se3 import apply_sim3_to_world_from_cam, axis_angle_to_matrix, make_pose
from panoimager_ros.synthetic.scenes import TrajectoryKind, make_trajectory


def _image(seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (24, 32, 3)).astype(np.uint8)


def test_psnr_known_values() -> None:
    a = _image()
    assert psnr(a, a) == float("inf")
    z = np.zeros((4, 4), np.uint8)
    assert psnr(z, z + 10) == pytest.approx(10 * np.log10(255.0**2 / 100.0))
    assert psnr(z.astype(float), z + 0.1) == pytest.approx(20.0)  # float images: range 1
    b = z.copy()
    b[0, 0] = 50
    mask = np.ones((4, 4), bool)
    mask[0, 0] = False
    assert psnr(z, b, mask=mask) == float("inf")
    with pytest.raises(InputError, match="^images:"):
        psnr(z, np.zeros((3, 4), np.uint8))


def test_ssim_known_values() -> None:
    a = _image()
    assert ssim(a, a) == pytest.approx(1.0)
    noisy = np.clip(a.astype(int) + np.random.default_rng(1).integers(-40, 40, a.shape), 0, 255).astype(np.uint8)
    s = ssim(a, noisy)
    assert 0.0 < s < 0.999
    assert ssim(noisy, a) == pytest.approx(s)
    assert ssim(a, _image(2)) < s  # unrelated images score lower than a noisy copy
    # flat images: only the luminance term is left, (2 ma mb + C1) / (ma^2 + mb^2 + C1)
    c1 = 0.01**2
    assert ssim(np.full((16, 16), 0.5), np.full((16, 16), 0.3)) == pytest.approx((2 * 0.15 + c1) / (0.34 + c1))


def test_depth_metrics_known_values() -> None:
    gt = np.linspace(1.0, 5.0, 100).reshape(10, 10).astype(np.float32)
    m = depth_metrics(gt * 1.1, gt)
    assert m.abs_rel == pytest.approx(0.1, rel=1e-5) and m.delta_1 == 1.0 and m.count == 100
    m2 = depth_metrics(gt * 2.0, gt)
    assert m2.delta_1 == 0.0 and m2.abs_rel == pytest.approx(1.0, rel=1e-6)
    pred = gt.copy()
    pred[:5] = 0.0  # unknown predictions are skipped
    assert depth_metrics(pred, gt).count == 50 and depth_metrics(pred, gt).abs_rel == 0.0
    with pytest.raises(InputError, match="^depth:"):
        depth_metrics(np.zeros((2, 2)), np.ones((2, 2)))


def _sim3(traj: list[np.ndarray], s: float = 2.5) -> list[np.ndarray]:
    r = axis_angle_to_matrix(np.array([0.3, -0.2, 1.0]))
    t = np.array([1.0, -2.0, 0.5])
    return [apply_sim3_to_world_from_cam(s, r, t, p) for p in traj]


def test_ate_of_sim3_transformed_trajectory_is_zero() -> None:
    gt = make_trajectory(TrajectoryKind.ORBIT, num=6, seed=1)
    est = _sim3(gt)
    res = ate(est, gt)
    assert res.rmse < 1e-9 and res.rotation_rmse_deg < 1e-5 and res.degenerate is None
    assert res.scale == pytest.approx(1 / 2.5)
    assert ate(est, gt, with_scale=False).rmse > 0.1  # without scale the 2.5x trajectory cannot fit


def test_ate_known_error() -> None:
    gt = make_trajectory(TrajectoryKind.ORBIT, num=4, seed=1)
    est = [p.copy() for p in gt]
    # +-0.1 m along z on alternating poses: the mean cancels, SE(3) alignment cannot remove it
    for i, p in enumerate(est):
        p[2, 3] += 0.1 if i % 2 else -0.1
    res = ate(est, gt, with_scale=False)
    assert 0.0 < res.rmse <= 0.1 + 1e-9


def test_ate_coincident_centres_rotation_only() -> None:
    gt = make_trajectory(TrajectoryKind.ROTATION, num=4, seed=0)
    for p in gt:
        p[:3, 3] = [0.0, 0.0, 1.4]  # pure rotation: centres coincide
    r = axis_angle_to_matrix(np.array([0.0, 0.0, 0.7]))
    est = [make_pose(r @ p[:3, :3], [3.0, 0.0, 0.0]) for p in gt]  # gauge-rotated, shifted
    res = ate(est, gt)
    assert res.degenerate is not None and "rotation" in res.degenerate
    assert res.rmse < 1e-9 and res.rotation_rmse_deg < 1e-6 and res.scale == 1.0
    np.testing.assert_allclose(res.rotation, r.T, atol=1e-9)


def test_rpe_and_relative_rotation_errors() -> None:
    gt = make_trajectory(TrajectoryKind.LINE, num=5, seed=3)
    est = _sim3(gt, s=1.0)  # a rigid change of world frame leaves relative motion unchanged
    res = rpe(est, gt)
    assert res.trans_rmse < 1e-9 and res.rot_rmse_deg < 1e-5 and res.count == 4
    assert np.all(rotation_error_deg(est, gt) < 1e-5) and len(rotation_error_deg(est, gt)) == 10
    half = _sim3(gt, s=0.5)
    assert rpe(half, gt, scale=2.0).trans_rmse < 1e-9
    bad = [p.copy() for p in gt]
    bad[4] = bad[4] @ make_pose(axis_angle_to_matrix(np.array([0.0, np.radians(10.0), 0.0])), np.zeros(3))
    errs = rotation_error_deg(bad, gt)  # pairs (0,4), (1,4), (2,4), (3,4) are off by 10 deg
    np.testing.assert_allclose(errs[[3, 6, 8, 9]], 10.0, atol=1e-6)
    np.testing.assert_allclose(np.delete(errs, [3, 6, 8, 9]), 0.0, atol=1e-5)
    assert rpe(bad, gt, delta=2).rot_mean_deg == pytest.approx(10.0 / 3.0, abs=1e-6)
    with pytest.raises(InputError, match="^delta:"):
        rpe(est, gt, delta=5)
    with pytest.raises(InputError, match="^trajectories:"):
        ate(est[:3], gt)
