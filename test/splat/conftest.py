"""Shared fixtures of the Gaussian-stage tests."""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
import pytest
import torch


@pytest.fixture(autouse=True)
def _one_thread():
    """Small renders are dominated by thread hand-offs on a shared 2-core box: run on one thread."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


PlaneViews = Callable[..., tuple[object, list[object]]]


@pytest.fixture(scope="session")
def plane_views() -> PlaneViews:
    """A factory of the fit tests' scene: a coloured n_side x n_side plane of Gaussians at z = 3,
    seen by pinhole views shifted along x (``txs``), rendered by the reference rasterizer, with the
    rendered depth where alpha > 0.5. ``pano_of(i)`` gives view i's panorama index (default none).
    Returns (the ground-truth GaussianModel, the TrainViews).
    """
    from panoimager_ros.geometry.se3 import make_pose
    from panoimager_ros.splat import train as T
    from panoimager_ros.splat.model import GaussianModel
    from panoimager_ros.splat.rasterize import RasterBackend, render

    def make(n_side: int, scale: float, txs: Sequence[float], K: np.ndarray, size: int,
             pano_of: Callable[[int], int] | None = None) -> tuple[GaussianModel, list[T.TrainView]]:
        g = torch.linspace(-1.0, 1.0, n_side)
        yy, xx = torch.meshgrid(g, g, indexing="ij")
        n = n_side * n_side
        means = torch.stack([xx.ravel(), yy.ravel(), torch.full((n,), 3.0)], 1)  # [n, 3]
        cols = torch.stack([(xx.ravel() + 1) / 2, (yy.ravel() + 1) / 2, torch.full((n,), 0.3)], 1)  # [n, 3]
        gt = GaussianModel.from_activated(means, torch.full((n, 3), scale), torch.full((n,), 0.9), cols)
        views = []
        for i, tx in enumerate(txs):
            cam = make_pose(np.eye(3), np.array([tx, 0.0, 0.0]))
            with torch.no_grad():
                o = render(gt.means, gt.quats_normalized, gt.scales, gt.opacities, gt.colors,
                           torch.tensor(cam, dtype=torch.float32), torch.tensor(K, dtype=torch.float32), size, size,
                           backend=RasterBackend.REFERENCE)
            depth = torch.where(o.alpha > 0.5, o.depth, torch.zeros_like(o.depth)).numpy()
            extra = {} if pano_of is None else {"pano_index": pano_of(i)}
            views.append(T.TrainView(o.rgb.numpy(), cam, K.copy(), depth=depth, depth_conf=np.ones_like(depth),
                                     **extra))
        return gt, views

    return make


@pytest.fixture(scope="session")
def perturbed() -> Callable[..., object]:
    """A factory: a detached copy of a model with random colours and means moved by 5 cm (seeded),
    and every opacity logit set to ``opacity_logit`` when given: a fit's starting point."""

    def make(gt, seed: int = 0, opacity_logit: float | None = None):  # GaussianModel -> GaussianModel
        g = torch.Generator().manual_seed(seed)
        m = gt.detached()
        with torch.no_grad():
            m.color_logits.copy_(torch.randn(m.color_logits.shape, generator=g))
            if opacity_logit is not None:
                m.opacity_logits.fill_(opacity_logit)
            m.means.add_(0.05 * torch.randn(m.means.shape, generator=g))
        return m

    return make
