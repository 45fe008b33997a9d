"""Tests of panoimager_ros/prior/oracle.py: ground-truth prior."""

from __future__ import annotations

import numpy as np
import pytest

from panoimager_ros.core.errors import InputError
from panoimager_ros.core.types import Panorama, ScaleKind
from panoimager_ros.geometry.charts import ChartConfig, decompose, erp_ray_depth_to_pinhole_z
from panoimager_ros.geometry.erp import erp_directions
from panoimager_ros.geometry.pinhole import backproject
from panoimager_ros.geometry.se3 import axis_angle_to_matrix, invert_pose, make_pose, transform_points
from panoimager_ros.prior.oracle import OracleConfig, OraclePrior

H = 64
CFG = ChartConfig(size=12)
PLANE_Z = 2.0  # the scene: plane z = PLANE_Z in panorama 0's frame, seen by both panoramas


def plane_depth(world_from_cam: np.ndarray, plane_n: np.ndarray, plane_d: float) -> np.ndarray:
    """ERP ray depth of the world plane n.X = d seen from world_from_cam (0 where the plane is behind)."""
    dirs = erp_directions(H, 2 * H) @ world_from_cam[:3, :3].T
    denom = dirs @ plane_n
    t = (plane_d - plane_n @ world_from_cam[:3, 3]) / np.where(np.abs(denom) > 1e-9, denom, np.nan)
    return np.where(np.isfinite(t) & (t > 0), t, 0.0).astype(np.float32)


def make_scene() -> tuple[list[Panorama], list]:
    poses = [np.eye(4), make_pose(axis_angle_to_matrix([0.1, 0.4, -0.2]), [0.5, -0.2, 0.3])]
    n = np.array([0.0, 0.0, 1.0])
    panos, charts = [], []
    for p, w in enumerate(poses):
        img = np.zeros((H, 2 * H, 3), np.uint8)
        panos.append(Panorama(img, index=p, world_from_cam_gt=w, depth_gt=plane_depth(w, n, PLANE_Z)))
        charts += decompose(img, p, CFG)
    return panos, charts


def test_shapes_scale_and_poses():
    panos, charts = make_scene()
    res = OraclePrior().estimate(panos, charts)
    assert OraclePrior.name == "oracle" and res.scale is ScaleKind.METRIC
    assert len(res.charts) == len(charts) == 2 * CFG.num_charts
    for p, pano in zip(res.pano_world_from_cam, panos):
        np.testing.assert_array_equal(p, pano.world_from_cam_gt)
    for c, g in zip(charts, res.charts):
        assert g.depth.shape == (CFG.size, CFG.size) and g.depth.dtype == np.float32
        expected = invert_pose(panos[c.pano_index].world_from_cam_gt @ make_pose(c.pano_from_chart, np.zeros(3)))
        np.testing.assert_allclose(g.cam_from_world, expected, atol=1e-12)
        np.testing.assert_array_equal(g.confidence, (g.depth > 0).astype(np.float32))
    assert res.pano_depth is not None and res.pano_depth[1].shape == (H, 2 * H)


def test_depth_is_the_resampled_ray_depth():
    panos, charts = make_scene()
    res = OraclePrior().estimate(panos, charts)
    for c, g in zip(charts[:5], res.charts[:5]):
        z = erp_ray_depth_to_pinhole_z(panos[c.pano_index].depth_gt, c.K, c.pano_from_chart, CFG.size, CFG.size)
        np.testing.assert_allclose(g.depth, z, rtol=1e-6)


def test_backprojected_points_lie_on_the_world_plane():
    panos, charts = make_scene()
    res = OraclePrior().estimate(panos, charts)
    zs = []
    for g in res.charts:
        pts = backproject(g.depth.astype(np.float64), g.K)[g.depth > 0]
        pts = pts[np.linalg.norm(pts, axis=1) < 1.5 * PLANE_Z]  # away from grazing rays (depth blows up)
        pts_world = transform_points(invert_pose(g.cam_from_world), pts)
        zs.append(pts_world[:, 2])
    zs = np.concatenate(zs)
    assert zs.size > 300  # both panoramas see the plane through many charts
    # nearest ERP sampling: a chart ray reads the depth of a ray up to half an ERP pixel away
    assert np.median(np.abs(zs - PLANE_Z)) < 0.02 * PLANE_Z
    assert np.percentile(np.abs(zs - PLANE_Z), 90) < 0.1 * PLANE_Z


def test_missing_ground_truth_names_the_panorama():
    panos, charts = make_scene()
    panos[1].world_from_cam_gt = None
    with pytest.raises(InputError, match="panorama 1.*world_from_cam_gt"):
        OraclePrior().estimate(panos, charts)
    panos, charts = make_scene()
    panos[1].depth_gt = None
    with pytest.raises(InputError, match="panorama 1.*depth_gt"):
        OraclePrior().estimate(panos, charts)


def test_poses_only_when_depth_not_required():
    panos, charts = make_scene()
    panos[0].depth_gt = None
    res = OraclePrior(OracleConfig(require_depth=False)).estimate(panos, charts)
    assert res.pano_depth is None and res.diagnostics.warnings
    assert all(g.depth.max() == 0 and g.confidence.max() == 0 for g in res.charts[: CFG.num_charts])
    assert max(g.depth.max() for g in res.charts[CFG.num_charts:]) > 0


def test_chart_panorama_mismatch_raises():
    panos, charts = make_scene()
    with pytest.raises(InputError, match="2 panoramas"):
        OraclePrior().estimate(panos, charts[: CFG.num_charts])
