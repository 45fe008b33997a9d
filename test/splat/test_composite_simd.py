"""The AVX2 compositing walk (csrc/composite_simd.cpp) against the scalar walk, its oracle.

Both run the same model in the same order; they differ in rounding only (a polynomial e^x,
fused products, lane sums), so float32 results agree to ~1e-6 and the stop positions match.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from contextlib import contextmanager

import pytest
import torch

from panoimager_ros.splat import rasterize_cpp, rasterize_ref

pytestmark = [  # two reasons: a kernel not built fails CI (test/conftest.py), a CPU without AVX2 does not
    pytest.mark.skipif(not rasterize_cpp.available(),
                       reason="C++ rasterizer not built (python -m panoimager_ros.splat.build_ext)"),
    pytest.mark.skipif(rasterize_cpp.available() and not rasterize_cpp.simd_compositing_supported(),
                       reason="this CPU has no AVX2 + FMA"),
]


@contextmanager
def simd(enabled: bool) -> Iterator[None]:
    previous = rasterize_cpp.set_simd_compositing(enabled)
    try:
        yield
    finally:
        rasterize_cpp.set_simd_compositing(previous)


def _scene(n: int, feat_dim: int, seed: int, opaque: bool = False):
    """Screen-space Gaussians over a 45 x 29 image (partial blocks on both edges): round, elongated and
    needle-like ones, centres off the image, opacities around alpha_min; or many opaque ones (early stops)."""
    g = torch.Generator().manual_seed(seed)
    m2d = torch.rand(n, 2, generator=g) * torch.tensor([60.0, 44.0]) - 8.0
    sigma = torch.exp(torch.rand(n, generator=g) * 3.0 - 0.5)  # 0.6 .. 12 px
    a = 1.0 / sigma**2
    c = a * torch.exp(torch.rand(n, generator=g) * 2.0 - 1.0)
    corr = torch.rand(n, generator=g) * 1.98 - 0.99
    corr[:10] = 0.999 * torch.sign(corr[:10])  # needles
    con = torch.stack([a, corr * torch.sqrt(a * c), c], 1)
    opac = torch.rand(n, generator=g) * 0.9 + 0.05
    opac[10:13] = torch.tensor([1.0 / 255.0, 1.0 / 255.0 * 1.01, 1.0 / 255.0 * 0.99])
    if opaque:
        opac = torch.full((n,), 0.97)
    feats = torch.rand(n, feat_dim, generator=g)
    proj = rasterize_ref.Projected(m2d, con, torch.rand(n, generator=g) + 1.0, torch.full((n,), 40, dtype=torch.int64),
                                   torch.ones(n, dtype=torch.bool))
    return proj, opac, feats


def _cast(proj: rasterize_ref.Projected, dtype: torch.dtype) -> rasterize_ref.Projected:
    return rasterize_ref.Projected(proj.means2d.to(dtype), proj.conics.to(dtype), proj.depths.to(dtype), proj.radii,
                                   proj.visible)


def _run(proj, opac, feats, w: int = 45, h: int = 29):
    leaves = [t.clone().requires_grad_(True) for t in (proj.means2d, proj.conics, opac, feats)]
    p = rasterize_ref.Projected(leaves[0], leaves[1], proj.depths, proj.radii, proj.visible)
    out, alpha = rasterize_cpp.composite_cpp(p, leaves[2], leaves[3], w, h)
    wr = torch.rand(h, w, feats.shape[1], generator=torch.Generator().manual_seed(3))
    ((out * wr).sum() + (alpha * wr[..., 0]).sum()).backward()
    return out.detach(), alpha.detach(), [t.grad.clone() for t in leaves]


def _rel(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a - b).abs().max() / b.abs().max().clamp_min(1e-30))


@pytest.mark.parametrize("feat_dim", [3, 4])
@pytest.mark.parametrize("opaque", [False, True])
def test_simd_walk_matches_scalar_walk(feat_dim, opaque):
    proj, opac, feats = _scene(220, feat_dim, seed=feat_dim + 10 * opaque, opaque=opaque)
    with simd(False):
        out0, alpha0, g0 = _run(proj, opac, feats)
    with simd(True):
        out1, alpha1, g1 = _run(proj, opac, feats)
    assert not torch.equal(out1, out0)  # the AVX2 path ran: its rounding differs
    assert 0.2 < float(alpha0.mean()) < 0.9999
    if opaque:
        assert float((alpha0 > 0.999).float().mean()) > 0.3  # the walk stops early at many pixels
    torch.testing.assert_close(out1, out0, atol=1e-5, rtol=1e-5)  # float32 over ~100 layers: a few 1e-6
    torch.testing.assert_close(alpha1, alpha0, atol=1e-5, rtol=1e-5)
    out64, _ = rasterize_ref.composite(_cast(proj, torch.float64), opac.double(), feats.double(), 45, 29)
    err0, err1 = (float((o.double() - out64).abs().max()) for o in (out0, out1))
    assert err1 < 2.0 * err0 + 1e-6  # no less accurate than the scalar walk, against float64
    for name, a, b in zip(("means2d", "conics", "opacities", "features"), g1, g0):
        assert float(b.abs().max()) > 0, name
        assert _rel(a, b) < 1e-4, name


def test_simd_walk_keeps_the_stop_positions():
    """Same stop rule: every pixel's last contributor is the scalar walk's."""
    proj, opac, feats = _scene(300, 4, seed=5, opaque=True)
    ext = rasterize_cpp._kernel()
    offsets, ids, blocks_x = rasterize_cpp.bin_blocks(proj, opac, 45, 29)
    args = (proj.means2d, proj.conics, opac, feats, offsets, ids, 45, 29, blocks_x, rasterize_ref.SUBTILE,
            rasterize_ref.ALPHA_MAX, rasterize_ref.ALPHA_MIN, rasterize_ref.T_MIN)
    with simd(False):
        _, _, t0, last0 = ext.composite_forward(*args)
    with simd(True):
        _, _, t1, last1 = ext.composite_forward(*args)
    assert int((last0 < ids.numel()).sum()) > 0 and float(t0.min()) < 1e-3
    assert torch.equal(last1, last0)
    torch.testing.assert_close(t1, t0, atol=1e-7, rtol=1e-5)


def test_simd_exp_accuracy_over_the_alpha_range():
    """One broad Gaussian: alpha = o e^power at every pixel, over powers from 0 down to the skip threshold;
    no further from the exact value than the scalar walk (libm's expf) is."""
    w, h = 48, 40
    m2d, con, opac = torch.tensor([[20.3, 17.6]]), torch.tensor([[0.02, 0.004, 0.03]]), torch.tensor([0.9])
    proj = rasterize_ref.Projected(m2d, con, torch.ones(1), torch.tensor([60]), torch.ones(1, dtype=torch.bool))
    alphas = []
    for enabled in (False, True):
        with simd(enabled):
            alphas.append(rasterize_cpp.composite_cpp(proj, opac, torch.ones(1, 3), w, h)[1].double())
    ys, xs = torch.meshgrid(torch.arange(h, dtype=torch.float64), torch.arange(w, dtype=torch.float64), indexing="ij")
    (mx, my), (a, b, c) = m2d[0].double(), con[0].double()  # the float32 inputs, exactly
    dx, dy = xs - mx, ys - my
    power = -0.5 * (a * dx**2 + c * dy**2) - b * dx * dy
    exact = float(opac[0]) * torch.exp(power)
    drawn = exact >= rasterize_ref.ALPHA_MIN * 1.001
    assert int(drawn.sum()) > 1000 and float(power[drawn].min()) < math.log(rasterize_ref.ALPHA_MIN / 0.9) + 0.01
    err_scalar, err_simd = (float(((al - exact).abs() / exact)[drawn].max()) for al in alphas)
    assert err_simd < 1.5e-6  # |power| <= 5.5 in float32 (~5e-7) and a few ulp of e^x
    assert err_simd < 2.0 * err_scalar + 2e-7


def test_float64_and_other_feature_counts_take_the_scalar_walk():
    for feat_dim, dtype in ((5, torch.float32), (4, torch.float64)):
        proj, opac, feats = _scene(120, feat_dim, seed=7)
        proj = _cast(proj, dtype)
        with simd(False):
            out0, _, g0 = _run(proj, opac.to(dtype), feats.to(dtype))
        with simd(True):
            out1, _, g1 = _run(proj, opac.to(dtype), feats.to(dtype))
        assert torch.equal(out1, out0) and all(torch.equal(a, b) for a, b in zip(g1, g0)), (feat_dim, dtype)


def test_simd_walk_is_bitwise_the_same_for_any_thread_count():
    proj, opac, feats = _scene(220, 4, seed=9)
    threads = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        out1, _, g1 = _run(proj, opac, feats)
        torch.set_num_threads(2)
        out2, _, g2 = _run(proj, opac, feats)
    finally:
        torch.set_num_threads(threads)
    assert torch.equal(out1, out2) and all(torch.equal(a, b) for a, b in zip(g1, g2))


def test_switch_returns_the_previous_setting():
    with simd(False):
        assert rasterize_cpp.set_simd_compositing(False) is False
        assert rasterize_cpp.set_simd_compositing(True) is False
        assert rasterize_cpp.set_simd_compositing(False) is True
