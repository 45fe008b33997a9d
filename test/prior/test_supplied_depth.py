"""Tests of panoimager_ros/prior/supplied_depth.py and its use by the classical prior."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from panoimager_ros.core.errors import InputError
from panoimager_ros.core.types import Panorama, ScaleKind
from panoimager_ros.geometry.charts import ChartConfig, decompose
from panoimager_ros.prior.classical import ClassicalConfig, ClassicalPrior
from panoimager_ros.prior.supplied_depth import scale_from_overlap, supplied_depths
from panoimager_ros.synthetic.scenes import make_capture
from panoimager_ros.synthetic.trajectories import TrajectoryKind


def test_supplied_depths_resample_and_validate() -> None:
    img = np.zeros((8, 16, 3), np.uint8)
    d = np.full((8, 16), 2.0, np.float32)
    d[0, 0] = np.nan
    out = supplied_depths([Panorama(img, depth=d), Panorama(img, depth=d)], 4)
    assert out[0].shape == (4, 8) and np.isfinite(out[0]).all() and out[0].max() == 2.0
    assert supplied_depths([Panorama(img, depth=d), Panorama(img)], 4) is None
    with pytest.raises(InputError, match="depth of panorama 0"):
        supplied_depths([Panorama(img, depth=np.ones((8, 8)))], 4)


def test_scale_from_overlap_known_value() -> None:
    swept = [np.full((10, 20), 0.5, np.float32)]
    conf = [np.ones((10, 20), np.float32)]
    assert scale_from_overlap([np.full((10, 20), 2.0, np.float32)], swept, conf) == pytest.approx(4.0)
    assert scale_from_overlap([np.zeros((10, 20), np.float32)], swept, conf) is None


@pytest.mark.parametrize("kind", [TrajectoryKind.ROTATION, TrajectoryKind.ORBIT])
def test_classical_uses_supplied_depth_and_becomes_metric(kind) -> None:
    cap = make_capture(kind, num_panos=3, height=128, seed=0)
    panos = [dataclasses.replace(p, depth=p.depth_gt) for p in cap.panoramas]
    cfg = ChartConfig(size=96)
    charts = [c for p in panos for c in decompose(p.image, p.index, cfg)]
    res = ClassicalPrior(ClassicalConfig(depth_height=64)).estimate(panos, charts)
    assert res.scale is ScaleKind.METRIC
    assert all(c.mean() > 0.9 for c in res.pano_confidence)
    gt_c = [p.world_from_cam_gt[:3, 3] for p in cap.panoramas]
    est_c = [m[:3, 3] for m in res.pano_world_from_cam]
    gt_base = np.linalg.norm(gt_c[1] - gt_c[0])
    est_base = np.linalg.norm(est_c[1] - est_c[0])
    if kind is TrajectoryKind.ROTATION:
        assert est_base == 0.0 and "supplied depth" in res.diagnostics.degenerate
    else:
        assert est_base == pytest.approx(gt_base, rel=0.05)  # metric from the supplied depth
