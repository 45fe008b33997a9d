"""Tests of panoimager_ros/splat/scale.py: the fit is invariant to the world's units."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from panoimager_ros.splat.model import GaussianModel
from panoimager_ros.splat.scale import median_confident_depth, normalise_views, rescale_model, scale_view
from panoimager_ros.splat.views import TrainView


def _view(depth: float, synthetic: bool = False) -> TrainView:
    cam = np.eye(4)
    cam[:3, 3] = [0.5, -1.0, 2.0]
    d = np.full((4, 4), depth, np.float32)
    d[0, 0] = 0.0
    return TrainView(np.zeros((4, 4, 3), np.float32), cam, np.eye(3), d, np.ones((4, 4), np.float32),
                     synthetic=synthetic)


def test_median_ignores_unknown_and_synthetic_depth() -> None:
    assert median_confident_depth([_view(3.0), _view(100.0, synthetic=True)], 0.5) == pytest.approx(3.0)
    assert median_confident_depth([_view(3.0, synthetic=True)], 0.5) is None


def test_normalise_known_value_and_round_trip() -> None:
    views, s = normalise_views([_view(4.0), _view(4.0)], 2.0, 0.5)
    assert s == pytest.approx(0.5)
    np.testing.assert_allclose(views[0].cam_from_world[:3, 3], [0.25, -0.5, 1.0])
    assert views[0].depth[1, 1] == pytest.approx(2.0) and views[0].depth[0, 0] == 0.0
    back = scale_view(views[0], 1.0 / s)
    np.testing.assert_allclose(back.cam_from_world, _view(4.0).cam_from_world)
    assert normalise_views([_view(4.0)], 0.0, 0.5)[1] == 1.0  # switched off


def test_rescaled_model_renders_the_same_image_from_the_scaled_camera() -> None:
    from panoimager_ros.splat.rasterize import RasterBackend, render

    g = torch.Generator().manual_seed(0)
    m = GaussianModel.from_activated(torch.rand(30, 3, generator=g) + torch.tensor([-0.5, -0.5, 2.0]),
                                     torch.full((30, 3), 0.05), torch.full((30,), 0.6), torch.rand(30, 3, generator=g))
    k = torch.tensor([[20.0, 0, 15.5], [0, 20.0, 15.5], [0, 0, 1]])
    cam = torch.eye(4)
    cam[:3, 3] = torch.tensor([0.1, 0.0, 0.2])
    a = render(m.means, m.quats_normalized, m.scales, m.opacities, m.colors, cam, k, 32, 32,
               backend=RasterBackend.REFERENCE)
    m2 = rescale_model(m, 3.0)
    cam2 = cam.clone()
    cam2[:3, 3] *= 3.0
    b = render(m2.means, m2.quats_normalized, m2.scales, m2.opacities, m2.colors, cam2, k, 32, 32,
               backend=RasterBackend.REFERENCE)
    torch.testing.assert_close(a.rgb, b.rgb, atol=1e-5, rtol=1e-4)
    torch.testing.assert_close(a.depth * 3.0, b.depth, atol=1e-4, rtol=1e-4)
