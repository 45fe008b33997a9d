"""The fit's views (splat/views.py): checks, downscaling, preparation on the training device."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from panoimager_ros.core.errors import InputError
from panoimager_ros.geometry.pinhole import intrinsics_from_fov
from panoimager_ros.splat import losses_cpp
from panoimager_ros.splat.config import SplatConfig
from panoimager_ros.splat.rasterize import RasterBackend
from panoimager_ros.splat.views import TrainView, downscale_view, prepare_view, validate_view

K = np.asarray(intrinsics_from_fov(90.0, 48, 32), np.float64)


def test_validate_view_names_the_bad_field():
    img = np.zeros((8, 10, 3), np.float32)
    validate_view(TrainView(img, np.eye(4), K.copy()), 0)
    with pytest.raises(InputError, match="view 3 image"):
        validate_view(TrainView(img[..., :2], np.eye(4), K.copy()), 3)
    with pytest.raises(InputError, match="view 1 K"):
        validate_view(TrainView(img, np.eye(4), np.eye(2)), 1)
    with pytest.raises(InputError, match="view 0 pixel_weight"):
        validate_view(TrainView(img, np.eye(4), K.copy(), pixel_weight=np.ones((3, 3))), 0)


def test_downscale_view_keeps_the_projection():
    img = np.random.default_rng(0).uniform(size=(32, 48, 3)).astype(np.float32)
    v = TrainView(img, np.eye(4), K.copy(), depth=np.full((32, 48), 2.0, np.float32))
    s = downscale_view(v, 2)
    assert s.image.shape == (16, 24, 3) and s.depth.shape == (16, 24)
    assert np.isclose(s.image[0, 0], img[:2, :2].reshape(-1, 3).mean(0), atol=1e-6).all()
    x = np.array([0.3, -0.2, 2.0])
    u_full = K @ x / x[2]
    u_half = s.K @ x / x[2]
    assert np.allclose(u_half[:2], (u_full[:2] + 0.5) / 2 - 0.5)  # same point, pixel-centre convention


@pytest.mark.skipif(not losses_cpp.available(), reason="C++ kernel not built")
def test_the_fit_uses_the_kernel_on_the_cpp_backend_only():
    img = torch.rand(16, 20, 3)
    view = TrainView(image=img.numpy(), cam_from_world=torch.eye(4).numpy(),
                           K=torch.tensor([[20.0, 0, 9.5], [0, 20.0, 7.5], [0, 0, 1]]).numpy())
    dev = torch.device("cpu")
    fused = prepare_view(view, SplatConfig(backend=RasterBackend.CPP), dev)
    ref = prepare_view(view, SplatConfig(backend=RasterBackend.REFERENCE), dev)
    assert fused.photo is not None and ref.photo is None
    assert torch.equal(fused.photo.mu_y, fused.ssim.mu_y[0].permute(1, 2, 0))
