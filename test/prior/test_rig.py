"""Tests of panoimager_ros/prior/rig.py: rig snapping, gauge and scale alignment."""

from __future__ import annotations

import numpy as np
import pytest

from panoimager_ros.core.errors import InputError
from panoimager_ros.core.types import Chart, ScaleKind
from panoimager_ros.geometry.charts import ChartConfig, chart_intrinsics, chart_rotations
from panoimager_ros.geometry.se3 import (
    axis_angle_to_matrix,
    camera_center,
    invert_pose,
    make_pose,
    rotation_error_deg,
    transform_points,
)
from panoimager_ros.prior.rig import (
    Sim3,
    align_scale,
    apply_world_sim3,
    apply_world_sim3_to_world_from_cam,
    assemble_learned_result,
    chart_cam_from_world,
    depth_scale,
    gauge_first_pano,
    snap_to_rig,
)

SIZE = 8


def make_charts(num_panos: int, size: int = SIZE) -> list[Chart]:
    cfg = ChartConfig(size=size)
    rots, K = chart_rotations(cfg), chart_intrinsics(cfg)
    img = np.zeros((size, size, 3), np.uint8)
    return [Chart(p, i, img, K, r) for p in range(num_panos) for i, r in enumerate(rots)]


def random_pose(rng: np.random.Generator, t_scale: float = 2.0) -> np.ndarray:
    return make_pose(axis_angle_to_matrix(rng.normal(size=3)), rng.normal(size=3) * t_scale)


def rig_poses(world_from_panos: list[np.ndarray], charts: list[Chart]) -> list[np.ndarray]:
    return [chart_cam_from_world(world_from_panos[c.pano_index], c.pano_from_chart) for c in charts]


def perturb(pose: np.ndarray, rng: np.random.Generator, rot_deg: float, t_sigma: float) -> np.ndarray:
    d = make_pose(axis_angle_to_matrix(rng.normal(size=3) * np.radians(rot_deg)), rng.normal(size=3) * t_sigma)
    return d @ pose


def test_exact_rig_is_a_fixed_point():
    rng = np.random.default_rng(0)
    charts = make_charts(2)
    gt = [random_pose(rng) for _ in range(2)]
    panos, snapped, res = snap_to_rig(rig_poses(gt, charts), charts)
    assert len(panos) == 2 and len(snapped) == len(charts)
    for p, g in zip(panos, gt):
        np.testing.assert_allclose(p, g, atol=1e-9)
    np.testing.assert_allclose(np.stack(snapped), np.stack(rig_poses(gt, charts)), atol=1e-9)
    assert res.rotation_deg.shape == (len(charts),) and res.rotation_deg.max() < 1e-5
    assert res.centre_offset.max() < 1e-9


def test_noisy_charts_snap_to_a_rigid_rig():
    rng = np.random.default_rng(1)
    charts = make_charts(1)
    gt = [random_pose(rng)]
    noisy = [perturb(p, rng, 3.0, 0.05) for p in rig_poses(gt, charts)]
    panos, snapped, res = snap_to_rig(noisy, charts)
    # the mean of 18 noisy votes is much closer than one vote
    assert rotation_error_deg(panos[0][:3, :3], gt[0][:3, :3]) < 1.5
    assert np.linalg.norm(panos[0][:3, 3] - gt[0][:3, 3]) < 0.05
    centres = np.stack([camera_center(s) for s in snapped])
    np.testing.assert_allclose(centres, np.repeat(panos[0][None, :3, 3], len(charts), 0), atol=1e-9)
    for c, s in zip(charts, snapped):  # relative rotations are exactly the known pano_from_chart
        np.testing.assert_allclose(invert_pose(s)[:3, :3], panos[0][:3, :3] @ c.pano_from_chart, atol=1e-9)
    assert res.rotation_deg.mean() > 0.5  # the residuals report the noise


def test_robust_mean_resists_an_outlier_chart():
    rng = np.random.default_rng(2)
    charts = make_charts(1)
    gt = [random_pose(rng)]
    poses = rig_poses(gt, charts)
    poses[3] = make_pose(axis_angle_to_matrix(np.array([0.0, np.pi / 2, 0.0])), np.zeros(3)) @ poses[3]
    poses[7] = make_pose(axis_angle_to_matrix(np.array([np.pi / 2, 0.0, 0.0])), np.zeros(3)) @ poses[7]
    plain = snap_to_rig(poses, charts, robust_iters=0)[0][0]
    robust = snap_to_rig(poses, charts, robust_iters=5)[0][0]
    e_plain = rotation_error_deg(plain[:3, :3], gt[0][:3, :3])
    e_robust = rotation_error_deg(robust[:3, :3], gt[0][:3, :3])
    assert e_robust < 0.1 < e_plain


def test_zero_weight_chart_is_ignored():
    rng = np.random.default_rng(3)
    charts = make_charts(1)
    gt = [random_pose(rng)]
    poses = rig_poses(gt, charts)
    poses[0] = random_pose(rng)  # garbage
    w = np.ones(len(charts))
    w[0] = 0.0
    panos, _, _ = snap_to_rig(poses, charts, weights=w, robust_iters=0)
    np.testing.assert_allclose(panos[0], gt[0], atol=1e-9)


def test_bad_inputs_raise():
    charts = make_charts(1)
    with pytest.raises(InputError, match="one pose per chart"):
        snap_to_rig([np.eye(4)] * 3, charts)
    gap = [Chart(2 * c.pano_index, c.chart_index, c.image, c.K, c.pano_from_chart) for c in make_charts(2)]
    with pytest.raises(InputError, match="0..P-1"):
        snap_to_rig([np.eye(4)] * len(gap), gap)
    with pytest.raises(InputError, match="weights"):
        snap_to_rig([np.eye(4)] * len(charts), charts, weights=-np.ones(len(charts)))


def test_apply_world_sim3_scales_observations():
    rng = np.random.default_rng(4)
    cam_from_world = random_pose(rng)
    sim = Sim3(2.5, axis_angle_to_matrix(rng.normal(size=3)), rng.normal(size=3))
    x = rng.normal(size=(5, 3))
    x_new = sim.scale * x @ sim.rotation.T + sim.translation
    new = apply_world_sim3(sim, cam_from_world)
    np.testing.assert_allclose(transform_points(new, x_new), sim.scale * transform_points(cam_from_world, x),
                               atol=1e-9)
    wfc = invert_pose(cam_from_world)
    np.testing.assert_allclose(apply_world_sim3_to_world_from_cam(sim, wfc), invert_pose(new), atol=1e-9)


def test_gauge_first_pano_unit_baseline():
    rng = np.random.default_rng(5)
    panos = [random_pose(rng) for _ in range(3)]
    sim, scaled = gauge_first_pano(panos, unit_baseline=True)
    assert scaled
    new = [apply_world_sim3_to_world_from_cam(sim, p) for p in panos]
    np.testing.assert_allclose(new[0], np.eye(4), atol=1e-9)
    assert np.linalg.norm(new[1][:3, 3]) == pytest.approx(1.0)
    sim1, scaled1 = gauge_first_pano(panos[:1], unit_baseline=True)
    assert not scaled1 and sim1.scale == 1.0


def test_align_scale_recovers_a_similarity():
    rng = np.random.default_rng(6)
    src = rng.normal(size=(6, 3))
    truth = Sim3(0.7, axis_angle_to_matrix(rng.normal(size=3)), rng.normal(size=3))
    dst = truth.scale * src @ truth.rotation.T + truth.translation
    est = align_scale(src, dst)
    assert est.scale == pytest.approx(truth.scale)
    np.testing.assert_allclose(est.rotation, truth.rotation, atol=1e-9)
    np.testing.assert_allclose(est.translation, truth.translation, atol=1e-9)
    two = align_scale(src[:2], 3.0 * src[:2] + 1.0)  # two centres: scale + translation only
    assert two.scale == pytest.approx(3.0)
    np.testing.assert_allclose(two.translation + two.scale * src[0], 3.0 * src[0] + 1.0, atol=1e-9)


def test_depth_scale_median_ratio():
    rng = np.random.default_rng(7)
    pred = rng.uniform(1, 5, size=(10, 10))
    ref = 2.0 * pred
    ref[0, :3] = 100.0  # a few outliers do not move the median
    pred[1, 0] = 0.0  # unknown
    assert depth_scale(pred, ref) == pytest.approx(2.0)
    with pytest.raises(InputError, match="^depth_scale:"):
        depth_scale(np.zeros(3), np.ones(3))


def test_assemble_learned_result_fixes_gauge_and_scales_depth():
    rng = np.random.default_rng(8)
    charts = make_charts(2)
    gt = [make_pose(np.eye(3), np.zeros(3)), make_pose(axis_angle_to_matrix([0, 0.3, 0]), [1.0, 0, 0])]
    world = Sim3(4.0, axis_angle_to_matrix(rng.normal(size=3)), rng.normal(size=3))  # the model's arbitrary world
    pred = [apply_world_sim3(world, p) for p in rig_poses(gt, charts)]
    depths = [np.full((SIZE, SIZE), 4.0, np.float32) for _ in charts]
    depths[0][0, 0] = 0.0
    confs = [np.full((SIZE, SIZE), 1.5, np.float32) for _ in charts]  # clipped to 1
    res = assemble_learned_result(charts, pred, depths, confs, ScaleKind.UP_TO_SCALE, "test")
    assert res.scale is ScaleKind.UP_TO_SCALE and len(res.charts) == len(charts)
    for p, g in zip(res.pano_world_from_cam, gt):
        np.testing.assert_allclose(p, g, atol=1e-9)
    np.testing.assert_allclose(res.charts[5].cam_from_world, rig_poses(gt, charts)[5], atol=1e-9)
    assert res.charts[1].depth.dtype == np.float32
    np.testing.assert_allclose(res.charts[1].depth, 1.0, rtol=1e-6)  # model units / 4 -> baseline units
    assert res.charts[0].depth[0, 0] == 0 and res.charts[0].confidence[0, 0] == 0
    assert res.charts[1].confidence.max() == 1.0
    summary = res.diagnostics.extra["rig_summary"]
    assert len(summary) == 2 and summary[1].startswith("pano 1")
    metric = assemble_learned_result(charts, pred, depths, confs, ScaleKind.METRIC, "test")
    np.testing.assert_allclose(metric.charts[1].depth, 4.0, rtol=1e-6)  # metric: units kept
    with pytest.raises(InputError, match="depth of chart 0"):
        assemble_learned_result(charts, pred, [np.ones((2, 2))] * len(charts), confs, ScaleKind.METRIC, "t")
