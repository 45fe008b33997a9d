"""Tests of the pure-torch deformable convolution (panoimager_ros/prior/deform_conv.py) against a naive loop."""

from __future__ import annotations

import sys

import numpy as np
import torch

from panoimager_ros.prior.deform_conv import deform_conv2d, import_without_torchvision


def _bilinear(img: np.ndarray, y: float, x: float) -> np.ndarray:
    """torchvision's rule: zero outside (-1, H) x (-1, W), zero for the neighbours outside the image."""
    c, h, w = img.shape
    if y <= -1 or y >= h or x <= -1 or x >= w:
        return np.zeros(c)
    y0, x0 = int(np.floor(y)), int(np.floor(x))
    out = np.zeros(c)
    for yy, wy in ((y0, 1 - (y - y0)), (y0 + 1, y - y0)):
        for xx, wx in ((x0, 1 - (x - x0)), (x0 + 1, x - x0)):
            if 0 <= yy < h and 0 <= xx < w:
                out += wy * wx * img[:, yy, xx]
    return out


def _naive(x: np.ndarray, off: np.ndarray, wt: np.ndarray, bias: np.ndarray, pad: int, mask: np.ndarray) -> np.ndarray:
    b, c, h, w = x.shape
    o, _, kh, kw = wt.shape
    ho, wo = off.shape[2:]
    out = np.zeros((b, o, ho, wo))
    for n in range(b):
        for oy in range(ho):
            for ox in range(wo):
                acc = np.zeros(o)
                for k in range(kh * kw):
                    i, j = divmod(k, kw)
                    v = _bilinear(x[n], oy - pad + i + off[n, 2 * k, oy, ox], ox - pad + j + off[n, 2 * k + 1, oy, ox])
                    acc += wt[:, :, i, j] @ (v * mask[n, k, oy, ox])
                out[n, :, oy, ox] = acc + bias
    return out


def test_deform_conv2d_matches_the_naive_loop() -> None:
    rng = np.random.default_rng(0)
    x = rng.normal(size=(2, 3, 7, 6))
    off = rng.normal(scale=2.0, size=(2, 18, 7, 6))  # offsets reach outside the image
    wt, bias = rng.normal(size=(4, 3, 3, 3)), rng.normal(size=4)
    mask = rng.random(size=(2, 9, 7, 6))
    got = deform_conv2d(torch.tensor(x), torch.tensor(off), torch.tensor(wt), torch.tensor(bias), padding=1,
                        mask=torch.tensor(mask)).numpy()
    assert np.allclose(got, _naive(x, off, wt, bias, 1, mask), atol=1e-9)
    plain = torch.nn.functional.conv2d(torch.tensor(x), torch.tensor(wt), torch.tensor(bias), padding=1)
    zero = deform_conv2d(torch.tensor(x), torch.zeros(2, 18, 7, 6, dtype=torch.float64), torch.tensor(wt),
                         torch.tensor(bias), padding=1)
    assert torch.allclose(zero, plain, atol=1e-9)  # zero offsets, no mask: an ordinary convolution


def test_the_stand_ins_are_seen_by_the_import_only() -> None:
    before = "torchvision" in sys.modules
    mod = import_without_torchvision("json")  # any module: the stubs must be gone afterwards
    assert mod.__name__ == "json"
    assert ("torchvision" in sys.modules) == before
