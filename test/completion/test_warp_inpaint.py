import numpy as np
import pytest

from panoimager_ros.completion.conditions import GateSample, TargetConditions
from panoimager_ros.completion.config import CompletionConfig, InpaintMethod
from panoimager_ros.completion.warp_inpaint import (
    PassThroughBackend,
    WarpInpaintBackend,
    fill_holes,
    filled_reliability,
    push_pull,
)


def _holey(h=32, w=32):
    yy, xx = np.mgrid[:h, :w]
    rgb = np.stack([xx / w, yy / h, np.full((h, w), 0.5)], -1).astype(np.float32)
    mask = np.ones((h, w), bool)
    mask[10:18, 5:20] = False
    mask[25:, 25:] = False
    return rgb, mask


@pytest.mark.parametrize("method", list(InpaintMethod))
def test_every_hole_is_filled_and_known_pixels_kept(method):
    rgb, mask = _holey()
    out = fill_holes(rgb * mask[..., None], mask, np.where(mask, 2.0, 0.0), method)
    assert out.shape == rgb.shape and out.dtype == np.float32 and np.all(np.isfinite(out))
    np.testing.assert_array_equal(out[mask], (rgb * mask[..., None])[mask])
    err = np.abs(out - rgb)[~mask].mean()
    assert err < 0.1  # a smooth ramp is continued into its holes
    assert out[~mask].max() > 0.05  # not left black


def test_push_pull_constant_image_known_value():
    v = np.full((17, 23, 2), 0.7)
    c = np.ones((17, 23))
    c[3:12, 4:20] = 0.0
    np.testing.assert_allclose(push_pull(v * c[..., None], c), 0.7, atol=1e-9)


def test_depth_guided_fills_from_the_background():
    h, w = 16, 32
    rgb = np.zeros((h, w, 3), np.float32)
    rgb[:, :12, 0] = 1.0  # near: red
    rgb[:, 20:, 2] = 1.0  # far: blue
    depth = np.zeros((h, w), np.float32)
    depth[:, :12], depth[:, 20:] = 1.0, 5.0
    mask = depth > 0
    out = fill_holes(rgb, mask, depth, InpaintMethod.DEPTH_GUIDED)
    plain = fill_holes(rgb, mask, depth, InpaintMethod.PUSH_PULL)
    hole = ~mask
    assert out[hole][:, 2].mean() > 0.9 > out[hole][:, 0].mean() + 0.8
    assert out[hole][:, 2].mean() > plain[hole][:, 2].mean()


def _conditions(mask, rgb):
    h, w = mask.shape
    return TargetConditions(
        target=None, index=0, warp_rgb=rgb * mask[..., None], warp_depth=np.where(mask, 2.0, 0.0).astype(np.float32),
        mask=mask, pixel_reliability=mask.astype(np.float32) * 0.9, coverage=float(mask.mean()), omega_t=1.0,
        omega_i=1.0, residual_px=0.0, disagreement=0.0, gate=GateSample(), fallback_rgb=np.full(3, 0.5, np.float32))


def test_backend_marks_filled_pixels_low_reliability():
    rgb, mask = _holey()
    img, rel = WarpInpaintBackend(CompletionConfig()).complete(_conditions(mask, rgb))
    assert img.shape == (32, 32, 3) and img.dtype == np.uint8 and rel.dtype == np.float32
    cfg = CompletionConfig()
    assert rel[~mask].max() <= cfg.filled_reliability + 1e-6 < rel[mask].min()
    far = rel[13, 12]  # deep inside the first hole
    near = rel[10, 12]  # on its border
    assert far < near


def test_filled_reliability_decays_and_empty_mask_is_defined():
    m = np.ones((9, 9), bool)
    m[:, 4:] = False
    r = filled_reliability(m, 0.2, 2.0)
    assert np.all(np.diff(r[0, 4:]) < 0) and np.all(r[m] == 0)
    img, rel = WarpInpaintBackend().complete(_conditions(np.zeros((8, 8), bool), np.zeros((8, 8, 3), np.float32)))
    assert np.all(img == 128) and np.all(rel == 0)


def test_pass_through_leaves_holes_black():
    rgb, mask = _holey()
    img, rel = PassThroughBackend().complete(_conditions(mask, rgb))
    assert np.all(img[~mask] == 0) and np.all(rel[~mask] == 0)
