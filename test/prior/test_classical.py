"""Tests of the classical geometry prior (panoimager_ros/prior/classical.py) on ground-truth scenes."""

from __future__ import annotations

import re

import numpy as np
import pytest

from panoimager_ros.core.errors import ConfigError, InputError
from panoimager_ros.core.types import Panorama, ScaleKind
from panoimager_ros.eval.bench_prior import downsample_depth
from panoimager_ros.eval.metrics import ate, rotation_error_deg
from panoimager_ros.geometry.charts import ChartConfig, decompose, erp_ray_depth_to_pinhole_z
from panoimager_ros.geometry.se3 import invert_pose, make_pose
from panoimager_ros.prior.classical import ClassicalConfig, ClassicalPrior, _nadir_height
from panoimager_ros.synthetic.scenes import TrajectoryKind, make_capture

CHARTS = ChartConfig(size=128)
FAST = dict(depth_height=64, num_depth_planes=48)


def charts_of(panos: list[Panorama]):
    return [c for p in panos for c in decompose(p.image, p.index, CHARTS)]


@pytest.fixture(scope="module")
def orbit():
    cap = make_capture(TrajectoryKind.ORBIT, num_panos=4, height=128, seed=0)
    return cap.panoramas, ClassicalPrior(ClassicalConfig(**FAST)).estimate(cap.panoramas, charts_of(cap.panoramas))


def test_orbit_poses_and_depth(orbit) -> None:
    panos, res = orbit
    gt = [p.world_from_cam_gt for p in panos]
    assert res.diagnostics.degenerate is None and res.scale is ScaleKind.UP_TO_SCALE
    assert res.diagnostics.model_selection == ["essential"] * 6
    np.testing.assert_allclose(res.pano_world_from_cam[0], np.eye(4), atol=1e-12)  # world = pano 0
    assert np.linalg.norm(res.pano_world_from_cam[1][:3, 3]) == pytest.approx(1.0)  # first baseline = 1
    assert rotation_error_deg(res.pano_world_from_cam, gt).max() < 0.5
    extent = max(np.linalg.norm(a[:3, 3] - b[:3, 3]) for a in gt for b in gt)
    a = ate(res.pano_world_from_cam, gt)
    assert a.rmse < 0.03 * extent
    for p, d, c in zip(panos, res.pano_depth, res.pano_confidence):
        g = downsample_depth(p.depth_gt, d.shape[0])
        m = c >= 0.5
        assert m.mean() > 0.6
        assert np.mean(np.abs(d[m] * a.scale - g[m]) / g[m]) < 0.1
    for d, c, t in zip(res.pano_depth, res.pano_confidence, res.pano_triangulated_depth):
        m = c >= 0.5  # confident pixels are triangulated, with the same depth; the filling is not
        assert t.shape == d.shape and np.all(t[m] == d[m]) and np.all(t[m] > 0) and np.all((t[~m] == 0) | (t[~m] != d[~m]))


def test_nadir_height_measures_camera_height(orbit) -> None:
    """camera_height scaling relies on it: the floor below pano 0 (level camera, +y down)."""
    panos, res = orbit
    scale = ate(res.pano_world_from_cam, [p.world_from_cam_gt for p in panos]).scale
    h = _nadir_height(res.pano_depth[0], res.pano_confidence[0])
    assert h is not None and h * scale == pytest.approx(panos[0].world_from_cam_gt[2, 3], rel=0.05)
    assert _nadir_height(res.pano_depth[0], np.zeros_like(res.pano_confidence[0])) is None


def test_chart_geometry_is_consistent(orbit) -> None:
    panos, res = orbit
    charts = charts_of(panos)
    assert len(res.charts) == len(charts) == 4 * CHARTS.num_charts
    for k in (0, 25, 71):
        c, g = charts[k], res.charts[k]
        world_from_chart = res.pano_world_from_cam[c.pano_index] @ make_pose(c.pano_from_chart, np.zeros(3))
        np.testing.assert_allclose(g.cam_from_world, invert_pose(world_from_chart), atol=1e-12)
        assert g.depth.shape == g.confidence.shape == (CHARTS.size, CHARTS.size)
        z = erp_ray_depth_to_pinhole_z(res.pano_depth[c.pano_index], c.K, c.pano_from_chart, 128, 128)
        np.testing.assert_allclose(g.depth, z, rtol=1e-5)
        assert np.all(g.confidence[g.depth == 0] == 0)


def test_metric_scale_sets_first_baseline() -> None:
    cap = make_capture(TrajectoryKind.LINE, num_panos=3, height=128, seed=1)
    res = ClassicalPrior(ClassicalConfig(metric_scale=0.25, **FAST)).estimate(cap.panoramas, charts_of(cap.panoramas))
    assert res.scale is ScaleKind.METRIC and res.diagnostics.degenerate is None
    assert np.linalg.norm(res.pano_world_from_cam[1][:3, 3]) == pytest.approx(0.25)
    gt = [p.world_from_cam_gt for p in cap.panoramas]
    assert rotation_error_deg(res.pano_world_from_cam, gt).max() < 0.5


def test_rotation_scene_is_degenerate() -> None:
    cap = make_capture(TrajectoryKind.ROTATION, num_panos=3, height=128, seed=0)
    res = ClassicalPrior(ClassicalConfig(**FAST)).estimate(cap.panoramas, charts_of(cap.panoramas))
    assert res.diagnostics.degenerate is not None and res.diagnostics.degenerate.startswith("pure rotation")
    assert all(np.all(m[:3, 3] == 0) for m in res.pano_world_from_cam)  # no invented translation
    assert all(not d.any() for d in res.pano_depth) and all(not c.any() for c in res.pano_confidence)
    assert res.pano_triangulated_depth is None  # nothing swept
    assert all(not g.depth.any() and not g.confidence.any() for g in res.charts)
    gt = [p.world_from_cam_gt for p in cap.panoramas]
    assert rotation_error_deg(res.pano_world_from_cam, gt).max() < 0.5


def test_identical_duplicates_are_degenerate() -> None:
    cap = make_capture(TrajectoryKind.ORBIT, num_panos=1, height=64, seed=2)
    p = cap.panoramas[0]
    panos = [p, Panorama(image=p.image.copy(), index=1)]
    res = ClassicalPrior(ClassicalConfig(**FAST)).estimate(panos, charts_of(panos))
    assert res.diagnostics.degenerate is not None and "rotation" in res.diagnostics.degenerate
    np.testing.assert_allclose(res.pano_world_from_cam[1], np.eye(4), atol=1e-6)


def test_constant_images_are_degenerate_not_a_crash() -> None:
    panos = [Panorama(image=np.full((64, 128, 3), v, np.uint8), index=i) for i, v in enumerate((0, 0, 128))]
    res = ClassicalPrior(ClassicalConfig(**FAST)).estimate(panos, charts_of(panos))
    assert res.diagnostics.degenerate is not None and res.diagnostics.degenerate.startswith("no features")
    assert len(res.pano_world_from_cam) == 3 and len(res.charts) == 3 * CHARTS.num_charts
    assert all(not g.confidence.any() for g in res.charts)


def test_bad_inputs_raise_input_error() -> None:
    img = np.zeros((32, 64, 3), np.uint8)
    prior = ClassicalPrior()
    one = [Panorama(image=img)]
    with pytest.raises(InputError, match="at least 2"):
        prior.estimate(one, charts_of(one))
    sizes = [Panorama(image=img, index=0), Panorama(image=np.zeros((16, 32, 3), np.uint8), index=1)]
    with pytest.raises(InputError, match="panorama 1"):
        prior.estimate(sizes, charts_of(sizes[:1]))
    not_erp = [Panorama(image=img, index=0), Panorama(image=np.zeros((32, 48, 3), np.uint8), index=1)]
    with pytest.raises(InputError, match="2:1"):
        prior.estimate(not_erp, [])
    two = [Panorama(image=img, index=0), Panorama(image=img, index=1)]
    with pytest.raises(InputError, match="charts"):
        prior.estimate(two, charts_of(two[:1]))


def test_any_worker_count_gives_the_same_prior(orbit) -> None:
    """Features and pairs on 2 threads (the default on 2 cores) and on 1: the same poses, records and depth."""
    panos, res = orbit
    one = ClassicalPrior(ClassicalConfig(**FAST, workers=1)).estimate(panos, charts_of(panos))
    two = ClassicalPrior(ClassicalConfig(**FAST, workers=2)).estimate(panos, charts_of(panos))
    for a, b, c in zip(one.charts, two.charts, res.charts):
        assert np.array_equal(a.cam_from_world, b.cam_from_world) and np.array_equal(a.cam_from_world, c.cam_from_world)
        assert np.array_equal(a.depth, b.depth)
    assert one.diagnostics.inlier_counts == two.diagnostics.inlier_counts


@pytest.mark.parametrize("bad", [dict(ratio_test=1.5), dict(zncc_window=4), dict(metric_scale=-1.0),
                                 dict(inlier_threshold_px=0.0), dict(ransac_confidence=1.0), dict(feature_fov_deg=80.0),
                                 dict(detector="sift"), dict(workers=-1)])
def test_bad_config_raises(bad) -> None:
    key = "workers" if "workers" in bad else f"classical.{next(iter(bad))}"
    with pytest.raises(ConfigError, match=f"config '{re.escape(key)}'"):
        ClassicalConfig(**bad)


def test_pairs_with_too_few_model_inliers_are_not_used() -> None:
    # Real photos with large viewpoint changes give "essential" fits with a handful of inliers:
    # such pairs must be dropped, so that the unlinked panoramas are reported as degenerate.
    cap = make_capture(TrajectoryKind.ORBIT, num_panos=2, height=128)
    charts = [c for p in cap.panoramas for c in decompose(p.image, p.index, ChartConfig(size=96))]
    res = ClassicalPrior(ClassicalConfig(depth_height=32, min_inliers=100000)).estimate(cap.panoramas, charts)
    assert res.diagnostics.degenerate is not None and res.diagnostics.degenerate.startswith("no matches")
    assert any("inliers of" in w for w in res.diagnostics.warnings)
