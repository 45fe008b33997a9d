"""prior/remeasure.py: the classical prior's depth swept again under corrected poses, and when it is not."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from panoimager_ros.eval.bench_prior import downsample_depth
from panoimager_ros.eval.metrics import ate
from panoimager_ros.geometry.charts import ChartConfig, decompose, erp_ray_depth_to_pinhole_z
from panoimager_ros.prior.classical import ClassicalConfig, ClassicalPrior
from panoimager_ros.prior.remeasure import depth_range, measured_by_sweep, remeasure_depth
from panoimager_ros.synthetic.scenes import TrajectoryKind, make_capture

CFG = ClassicalConfig(depth_height=64, num_depth_planes=48)


@pytest.fixture(scope="module")
def orbit():
    cap = make_capture(TrajectoryKind.ORBIT, num_panos=4, height=128, seed=0)
    charts = [c for p in cap.panoramas for c in decompose(p.image, p.index, ChartConfig(size=96))]
    return cap.panoramas, charts, ClassicalPrior(CFG).estimate(cap.panoramas, charts)


def _depth_error(panos, prior, scale: float) -> tuple[float, float]:
    """(mean relative error of the confident depth against GT, confident fraction) over the panoramas."""
    errs, frac = [], []
    for p, d, c in zip(panos, prior.pano_depth, prior.pano_confidence):
        g = downsample_depth(p.depth_gt, d.shape[0])
        m = (c >= 0.5) & (g > 0)
        errs.append(np.mean(np.abs(d[m] * scale - g[m]) / g[m]) if m.any() else 1.0)
        frac.append(m.mean())
    return float(np.mean(errs)), float(np.mean(frac))


def _moved(prior, k: int, shift: np.ndarray):
    poses = [np.array(p, np.float64) for p in prior.pano_world_from_cam]
    poses[k][:3, 3] += shift
    return dataclasses.replace(prior, pano_world_from_cam=poses)


def test_depth_follows_the_poses_it_is_swept_with(orbit) -> None:
    """Swept under a wrong pose, panorama 2's depth gets worse; swept again under the right poses
    (what the pose pass hands back), it is as good as the prior's own."""
    panos, charts, prior = orbit
    scale = ate(prior.pano_world_from_cam, [p.world_from_cam_gt for p in panos]).scale
    err0, frac0 = _depth_error(panos, prior, scale)
    assert err0 < 0.1 and frac0 > 0.5
    wrong = remeasure_depth(_moved(prior, 2, np.array([0.3, 0.0, -0.2])), panos, charts, CFG)
    assert wrong is not None
    err_w, frac_w = _depth_error(panos, wrong, scale)
    assert err_w > 1.5 * err0 or frac_w < 0.8 * frac0  # a wrong baseline: wrong or unconfirmed depth
    fixed = remeasure_depth(dataclasses.replace(wrong, pano_world_from_cam=prior.pano_world_from_cam), panos, charts,
                            CFG)
    assert fixed is not None
    err_f, frac_f = _depth_error(panos, fixed, scale)
    assert err_f < 0.1 and frac_f > 0.9 * frac0
    report = fixed.diagnostics.extra["remeasured_depth"]
    assert report["confident_after"] == pytest.approx(
        float(np.mean([np.mean(c >= 0.5) for c in fixed.pano_confidence])), abs=1e-4)
    assert report["range"][0] < report["range"][1]
    assert prior.diagnostics.extra.get("remeasured_depth") is None  # the input prior is left as it was


def test_charts_are_rebuilt_from_the_new_depth_and_poses(orbit) -> None:
    panos, charts, prior = orbit
    moved = _moved(prior, 1, np.array([0.05, 0.0, 0.0]))
    again = remeasure_depth(moved, panos, charts, CFG)
    assert again is not None and len(again.charts) == len(charts)
    for c, geo in zip(charts, again.charts):
        world_from_pano = moved.pano_world_from_cam[c.pano_index]
        assert np.allclose(np.linalg.inv(geo.cam_from_world)[:3, 3], world_from_pano[:3, 3], atol=1e-9)
        z = erp_ray_depth_to_pinhole_z(again.pano_depth[c.pano_index], c.K, c.pano_from_chart, *c.image.shape[:2])
        assert np.allclose(geo.depth, z, atol=1e-5)


def test_depth_the_prior_did_not_triangulate_is_left_alone(orbit) -> None:
    panos, charts, prior = orbit
    assert measured_by_sweep(prior)
    diag = dataclasses.replace(prior.diagnostics, degenerate="pure rotation: every pair is explained by a rotation")
    assert remeasure_depth(dataclasses.replace(prior, diagnostics=diag), panos, charts, CFG) is None
    assert remeasure_depth(dataclasses.replace(prior, pano_triangulated_depth=None), panos, charts, CFG) is None
    none_confident = dataclasses.replace(prior, pano_confidence=[np.zeros_like(c) for c in prior.pano_confidence])
    assert depth_range(none_confident, 0.5, 1.5) is None
    assert remeasure_depth(none_confident, panos, charts, CFG) is None
    lo, hi = depth_range(prior, 0.5, 1.5)  # type: ignore[misc]
    conf = np.concatenate([d[c >= 0.5] for d, c in zip(prior.pano_depth, prior.pano_confidence)])
    assert lo == pytest.approx(np.percentile(conf, 2) / 1.5) and hi == pytest.approx(np.percentile(conf, 98) * 1.5)
