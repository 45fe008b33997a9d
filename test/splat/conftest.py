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


def _ssim_textbook(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """SSIM from its definition (Wang, Bovik, Sheikh, Simoncelli 2004, eqs. 13-14), per pixel,
    written here from the paper and sharing nothing with panoimager_ros.splat.losses: an 11 x 11
    circular-symmetric Gaussian window of sigma 1.5 normalised to sum 1, weighted means and
    (co)variances taken as sums of w (x - mu_x)(y - mu_y) over the window, C1 = (K1 L)^2 and
    C2 = (K2 L)^2 with the paper's K1 = 0.01, K2 = 0.03 and L = 1 (images in [0, 1]).

    x, y: (H, W, C) float64; returns (H - 10, W - 10): the mean over channels of the SSIM at each
    pixel whose whole window lies inside the image (rows and columns 5 .. H - 6, W - 6).
    """
    k1, k2, dyn = 0.01, 0.03, 1.0
    c1, c2 = (k1 * dyn) ** 2, (k2 * dyn) ** 2
    r = np.arange(-5, 6, dtype=np.float64)
    w = np.exp(-(r[:, None] ** 2 + r[None, :] ** 2) / (2 * 1.5 ** 2))
    w /= w.sum()
    h, wd, _ = x.shape
    out = np.empty((h - 10, wd - 10))
    for i in range(5, h - 5):
        for j in range(5, wd - 5):
            px, py = x[i - 5:i + 6, j - 5:j + 6], y[i - 5:i + 6, j - 5:j + 6]  # (11, 11, C)
            mx, my = np.einsum("ab,abc->c", w, px), np.einsum("ab,abc->c", w, py)
            sxx = np.einsum("ab,abc->c", w, (px - mx) ** 2)
            syy = np.einsum("ab,abc->c", w, (py - my) ** 2)
            sxy = np.einsum("ab,abc->c", w, (px - mx) * (py - my))
            s = (2 * mx * my + c1) * (2 * sxy + c2) / ((mx ** 2 + my ** 2 + c1) * (sxx + syy + c2))
            out[i - 5, j - 5] = s.mean()
    return out


@pytest.fixture(scope="session")
def ssim_textbook() -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    """The textbook SSIM oracle :func:`_ssim_textbook` (interior pixels only)."""
    return _ssim_textbook


def ssim_test_pair(h: int, w: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """A smooth low-contrast target and a noisy prediction of it, (H, W, 3) float64 in [0, 1]: both
    the luminance and the contrast-structure factors of SSIM (so both C1 and C2) matter."""
    rng = np.random.default_rng(seed)
    vv, uu = np.meshgrid(np.arange(h), np.arange(w), indexing="ij")
    base = 0.5 + 0.05 * np.sin(uu[..., None] / 3.0 + np.array([0.0, 1.0, 2.0])) * np.cos(vv[..., None] / 4.0)
    gt = np.clip(base + 0.02 * rng.normal(size=(h, w, 3)), 0, 1)
    pred = np.clip(0.9 * gt + 0.03 + 0.04 * rng.normal(size=(h, w, 3)), 0, 1)
    return pred, gt


@pytest.fixture(scope="session")
def ssim_pair() -> Callable[[int, int, int], tuple[np.ndarray, np.ndarray]]:
    """The factory :func:`ssim_test_pair`."""
    return ssim_test_pair
