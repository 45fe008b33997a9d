"""Tests of the ERP renderer (charts -> rasterizer -> spherical blend)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from panoimager_ros.core.errors import InputError
from panoimager_ros.geometry.charts import ChartConfig
from panoimager_ros.geometry.erp import pixel_to_dir
from panoimager_ros.geometry.se3 import axis_angle_to_matrix, make_pose
from panoimager_ros.splat.erp_render import default_chart_config, render_erp
from panoimager_ros.splat.rasterize import RasterBackend

H, W = 32, 64
PIXELS = [(5, 16), (40, 12), (60, 20), (20, 3), (33, 28)]  # (u, v), including near the poles
COLORS = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 1.0, 0.0], [0.0, 1.0, 1.0]]
DIST = 3.0
CFG = dataclasses.replace(ChartConfig(), size=64)  # chart pixels 4x finer than the ERP's



def _scene(world_from_cam: np.ndarray):
    dirs = np.stack([pixel_to_dir(np.array(u + 0.0), np.array(v + 0.0), W, H) for u, v in PIXELS])
    pts_cam = DIST * dirs
    pts = pts_cam @ world_from_cam[:3, :3].T + world_from_cam[:3, 3]
    n = len(PIXELS)
    return (torch.tensor(pts, dtype=torch.float32), torch.tensor([[1.0, 0.0, 0.0, 0.0]]).repeat(n, 1),
            torch.full((n, 3), 0.15), torch.full((n,), 0.99), torch.tensor(COLORS))


@pytest.mark.parametrize("moved", [False, True])
def test_gaussians_at_known_directions(moved):
    pose = np.eye(4)
    if moved:
        pose = make_pose(axis_angle_to_matrix(np.array([0.3, -0.5, 0.2])), np.array([1.0, -2.0, 0.5]))
    rgb, depth, alpha = render_erp(*_scene(pose), pose, H, W, chart_cfg=CFG, backend=RasterBackend.REFERENCE)
    assert rgb.shape == (H, W, 3) and depth.shape == (H, W) and alpha.shape == (H, W)
    assert rgb.dtype == np.float32
    for (u, v), c in zip(PIXELS, COLORS):
        assert alpha[v, u] > 0.9  # peak 0.99, lowered by sub-pixel offsets of the chart sampling
        np.testing.assert_allclose(rgb[v, u] / alpha[v, u], np.array(c), atol=0.02)
        assert abs(depth[v, u] - DIST) < 0.02 * DIST  # ray depth, not chart z-depth
    far = alpha <= 1e-6  # documented: depth 0 where nothing was drawn
    assert far.mean() > 0.5 and np.all(depth[far] == 0)


def test_ray_depth_of_a_wall_grows_off_axis():
    # a fronto-parallel wall z = 2 of small Gaussians: ray depth is 2 / cos(angle to +z)
    g = torch.linspace(-1.5, 1.5, 31)
    yy, xx = torch.meshgrid(g, g, indexing="ij")
    means = torch.stack([xx.flatten(), yy.flatten(), torch.full_like(xx.flatten(), 2.0)], -1)
    n = means.shape[0]
    quats = torch.tensor([[1.0, 0.0, 0.0, 0.0]]).repeat(n, 1)
    rgb, depth, alpha = render_erp(means, quats, torch.full((n, 3), 0.06), torch.full((n,), 0.9),
                                   torch.full((n, 3), 0.5), np.eye(4), H, W, chart_cfg=CFG,
                                   backend=RasterBackend.REFERENCE)
    v = H // 2
    us = np.array([W // 2, W // 2 + 3, W // 2 - 5])  # along +z, then about 20 and 25 deg to the sides
    dirs = pixel_to_dir(us.astype(float), np.full(3, float(v)), W, H)
    expected = 2.0 / dirs[:, 2]
    assert np.all(alpha[v, us] > 0.95)
    np.testing.assert_allclose(depth[v, us], expected, rtol=0.02)
    assert depth[v, us[2]] > depth[v, us[0]] + 0.15


def test_default_chart_size_tracks_erp_resolution():
    assert default_chart_config(512).size == 256
    assert default_chart_config(8).size == 16


def test_bad_inputs():
    scene = _scene(np.eye(4))
    with pytest.raises(InputError, match="world_from_cam"):
        render_erp(*scene, np.eye(3), H, W)
    with pytest.raises(InputError, match="width"):
        render_erp(*scene, np.eye(4), H, H)
