"""Tests of the C++/OpenMP rasterizer backend against the PyTorch reference (the oracle)."""

from __future__ import annotations

import math

import pytest
import torch

from panoimager_ros.core.errors import BackendUnavailableError
from panoimager_ros.splat import build_ext, rasterize, rasterize_cpp, rasterize_ref
from panoimager_ros.splat.rasterize import RasterBackend, means2d_grad, render, resolve_backend

CPP, REF = RasterBackend.CPP, RasterBackend.REFERENCE
needs_cpp = pytest.mark.skipif(not rasterize_cpp.available(),
                               reason="C++ rasterizer not built (python -m panoimager_ros.splat.build_ext)")



def _K(f: float, w: int, h: int, dtype=torch.float32) -> torch.Tensor:
    return torch.tensor([[f, 0.0, (w - 1) / 2.0], [0.0, f, (h - 1) / 2.0], [0.0, 0.0, 1.0]], dtype=dtype)


def _random_scene(n: int, seed: int = 0, dtype=torch.float32, spread: float = 2.0):
    g = torch.Generator().manual_seed(seed)
    means = (torch.rand(n, 3, generator=g, dtype=dtype) - 0.5) * torch.tensor([spread, spread, 1.0], dtype=dtype)
    means[:, 2] += 3.0
    quats = torch.randn(n, 4, generator=g, dtype=dtype)
    scales = torch.rand(n, 3, generator=g, dtype=dtype) * 0.1 + 0.03
    opac = torch.rand(n, generator=g, dtype=dtype) * 0.7 + 0.2
    cols = torch.rand(n, 3, generator=g, dtype=dtype)
    return means, quats, scales, opac, cols


def _loss_weights(h: int, w: int, dtype=torch.float32):
    g = torch.Generator().manual_seed(7)
    return (torch.rand(h, w, 3, generator=g, dtype=dtype), torch.rand(h, w, generator=g, dtype=dtype),
            torch.rand(h, w, generator=g, dtype=dtype))


def _render_and_grads(scene, backend, w, h, dtype=torch.float32, bg=None):
    params = [t.clone().requires_grad_(True) for t in scene]
    out = render(*params, torch.eye(4, dtype=dtype), _K(0.9 * w, w, h, dtype), w, h, background=bg, backend=backend)
    wr, wd, wa = _loss_weights(h, w, dtype)
    ((out.rgb * wr).sum() + 0.1 * (out.depth * wd).sum() + (out.alpha * wa).sum()).backward()
    return out, [p.grad for p in params]


@needs_cpp
@pytest.mark.parametrize("size", [(64, 64), (50, 37)])
def test_forward_matches_reference(size):
    w, h = size
    scene = _random_scene(300, seed=1)
    bg = torch.tensor([0.2, 0.3, 0.4])
    ref, _ = _render_and_grads(scene, REF, w, h, bg=bg)
    cpp, _ = _render_and_grads(scene, CPP, w, h, bg=bg)
    assert cpp.meta["backend"] is CPP and cpp.rgb.shape == (h, w, 3) and cpp.depth.shape == (h, w)
    assert float(ref.alpha.detach().mean()) > 0.3  # the scene covers the image, several tiles
    for name in ("rgb", "depth", "alpha", "depth_accum"):
        torch.testing.assert_close(getattr(cpp, name), getattr(ref, name), atol=1e-5, rtol=1e-5, msg=name)
    assert torch.equal(cpp.meta["radii"], ref.meta["radii"])


@needs_cpp
def test_backward_matches_reference():
    w = h = 64
    scene = _random_scene(300, seed=2)
    ref, g_ref = _render_and_grads(scene, REF, w, h)
    cpp, g_cpp = _render_and_grads(scene, CPP, w, h)
    for name, a, b in zip(("means", "quats", "scales", "opacities", "colors"), g_cpp, g_ref):
        assert float(b.abs().max()) > 0, name
        assert float((a - b).abs().max() / b.abs().max()) < 1e-4, name
    torch.testing.assert_close(means2d_grad(cpp.meta), means2d_grad(ref.meta), atol=1e-4, rtol=1e-4)


@needs_cpp
def test_gradcheck_float64():
    w, h = 14, 12
    base = _random_scene(5, seed=3, dtype=torch.float64, spread=0.8)
    base[2].mul_(2.0)  # overlapping footprints

    def fn(*p):
        out = render(*p, torch.eye(4, dtype=torch.float64), _K(12.0, w, h, torch.float64), w, h, backend=CPP)
        return out.rgb, out.depth, out.alpha

    params = tuple(t.clone().requires_grad_(True) for t in base)
    assert torch.autograd.gradcheck(fn, params, eps=1e-6, atol=1e-5, rtol=1e-3)


def _kernel_inputs(n: int, opacity: float, dtype=torch.float64):
    """n identical narrow Gaussians on pixel (3, 2) of an 8x8 image (neighbours get alpha < 1/255)."""
    m2d = torch.tensor([[3.0, 2.0]], dtype=dtype).repeat(n, 1)
    con = torch.tensor([[50.0, 0.0, 50.0]], dtype=dtype).repeat(n, 1)
    opac = torch.full((n,), opacity, dtype=dtype)
    feats = torch.rand(n, 4, generator=torch.Generator().manual_seed(0), dtype=dtype)
    offsets = torch.tensor([0, n], dtype=torch.int64)  # one 8x8 block holding all, front to back
    ids = torch.arange(n, dtype=torch.int64)
    return m2d, con, opac, feats, offsets, ids


def _composite(m2d, con, opac, feats, offsets, ids):
    return rasterize_cpp._CompositeCpp.apply(m2d, con, opac, feats, offsets, ids, (8, 8, 1))


@needs_cpp
def test_single_gaussian_known_value():
    m2d, con, opac, feats, offsets, ids = _kernel_inputs(1, 0.5)
    out, alpha = _composite(m2d, con, opac, feats, offsets, ids)
    assert float(alpha[2, 3]) == pytest.approx(0.5)
    torch.testing.assert_close(out[2, 3], 0.5 * feats[0])
    alpha_off = alpha.clone()
    alpha_off[2, 3] = 0.0
    assert float(alpha_off.abs().max()) == 0.0  # exp(-25) * 0.5 < 1/255: skipped


@needs_cpp
def test_opacity_clamp_and_early_stop():
    m2d, con, opac, feats, offsets, ids = _kernel_inputs(4, 0.999)
    opac.requires_grad_(True)
    feats.requires_grad_(True)
    out, alpha = _composite(m2d, con, opac, feats, offsets, ids)
    # a = 0.99 (clamped) for two Gaussians: T = 1e-4 is kept, the third would bring it to 1e-6: stop.
    assert float(alpha[2, 3].detach()) == pytest.approx(1.0 - 0.01**2, abs=1e-12)
    torch.testing.assert_close(out[2, 3], 0.99 * feats[0] + 0.0099 * feats[1])
    (out.sum() + alpha.sum()).backward()
    assert float(opac.grad.abs().max()) == 0.0  # clamped alpha: no opacity gradient
    assert float(feats.grad[2:].abs().max()) == 0.0  # past the early stop: no contribution
    torch.testing.assert_close(feats.grad[:2, 0], torch.tensor([0.99, 0.0099], dtype=torch.float64))


@needs_cpp
def test_kernel_matches_reference_compositing_with_stop():
    """Many opaque Gaussians over a small image: the early stop is hit at most pixels."""
    w = h = 24
    scene = list(_random_scene(120, seed=4, spread=2.5))
    scene[2] = scene[2] * 4.0
    scene[3] = torch.full_like(scene[3], 0.95)
    ref, g_ref = _render_and_grads(scene, REF, w, h)
    cpp, g_cpp = _render_and_grads(scene, CPP, w, h)
    assert float((ref.alpha.detach() > 0.99).float().mean()) > 0.5  # the walk stopped early at most pixels
    torch.testing.assert_close(cpp.rgb, ref.rgb, atol=1e-5, rtol=1e-5)
    for a, b in zip(g_cpp, g_ref):
        assert float((a - b).abs().max() / b.abs().max().clamp_min(1e-12)) < 1e-4


@needs_cpp
@pytest.mark.parametrize("n", [0, 3])
def test_empty_scene(n):
    scene = _random_scene(n, seed=5)
    scene[0][:, 2] = -3.0  # behind the camera
    bg = torch.tensor([0.1, 0.2, 0.3])
    out, grads = _render_and_grads(scene, CPP, 16, 16, bg=bg)
    assert float(out.alpha.detach().abs().max()) == 0.0 and float(out.depth.detach().abs().max()) == 0.0
    torch.testing.assert_close(out.rgb, bg.expand(16, 16, 3))
    assert all(g is None or float(g.abs().sum()) == 0.0 for g in grads)


@needs_cpp
def test_thread_count_does_not_change_result_bitwise():
    scene = _random_scene(200, seed=6)
    one, g_one = _render_and_grads(scene, CPP, 48, 48)
    torch.set_num_threads(2)
    two, g_two = _render_and_grads(scene, CPP, 48, 48)
    assert torch.equal(one.rgb, two.rgb)
    assert all(torch.equal(a, b) for a, b in zip(g_one, g_two))  # bitwise: the pipeline is seeded


@needs_cpp
def test_float64_matches_reference_tightly():
    scene = _random_scene(100, seed=8, dtype=torch.float64)
    ref, g_ref = _render_and_grads(scene, REF, 32, 32, dtype=torch.float64)
    cpp, g_cpp = _render_and_grads(scene, CPP, 32, 32, dtype=torch.float64)
    assert cpp.rgb.dtype == torch.float64
    torch.testing.assert_close(cpp.rgb, ref.rgb, atol=1e-10, rtol=1e-10)
    for a, b in zip(g_cpp, g_ref):
        torch.testing.assert_close(a, b, atol=1e-9, rtol=1e-8)


def test_auto_picks_cpp_only_when_built(monkeypatch):
    monkeypatch.setattr(rasterize, "_gsplat_ok", lambda device: False)
    monkeypatch.setattr(rasterize_cpp, "available", lambda: True)
    assert resolve_backend(RasterBackend.AUTO, torch.device("cpu")) is CPP
    assert resolve_backend(RasterBackend.AUTO, torch.device("cuda")) is REF  # CPU kernel only
    monkeypatch.setattr(rasterize_cpp, "available", lambda: False)
    assert resolve_backend(RasterBackend.AUTO, torch.device("cpu")) is REF
    assert resolve_backend(CPP, torch.device("cpu")) is CPP  # explicit choices are kept


def test_explicit_cpp_without_build_names_the_reason(monkeypatch):
    monkeypatch.setattr(rasterize_cpp, "load_extension", lambda: None)
    with pytest.raises(BackendUnavailableError, match="cpp.*build_ext"):
        render(*_random_scene(3), torch.eye(4), _K(10.0, 8, 8), 8, 8, backend=CPP)
    out = render(*_random_scene(3), torch.eye(4), _K(10.0, 8, 8), 8, 8, backend=RasterBackend.AUTO)
    assert out.meta["backend"] is not CPP


def test_build_ext_names_and_failure_exit(monkeypatch, capsys):
    name = build_ext.extension_name()
    assert name.startswith(build_ext.NAME_PREFIX + "_") and name == build_ext.extension_name()
    assert build_ext.library_path().parent == build_ext.BUILD_DIR
    monkeypatch.setattr(build_ext, "build", lambda verbose=False: (_ for _ in ()).throw(RuntimeError("no compiler")))
    assert build_ext.main([]) == 1  # the Makefile warns (a user) or fails (PANOIMAGER_CI=1) on it
    assert "NOT built" in capsys.readouterr().out


def test_reference_constants_shared():
    """The kernel is driven with the reference's constants and block size (one forward model)."""
    assert rasterize_cpp.SUBTILE == rasterize_ref.SUBTILE <= 16
    assert rasterize_cpp.ALPHA_MAX == rasterize_ref.ALPHA_MAX and rasterize_cpp.T_MIN == rasterize_ref.T_MIN


@needs_cpp
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_binning_matches_reference(dtype):
    w, h = 70, 45  # partial tiles on both edges
    means, quats, scales, opac, _ = _random_scene(400, seed=9, dtype=dtype, spread=3.0)
    proj = rasterize_ref.project_gaussians(means, quats, scales, torch.eye(4, dtype=dtype), _K(40.0, w, h, dtype),
                                           w, h, 0.01)
    ref_offsets, ref_ids = rasterize_cpp.block_lists(rasterize_ref.bin_tiles(proj, opac, w, h))
    offsets, ids, blocks_x = rasterize_cpp.bin_blocks(proj, opac, w, h)
    assert ids.numel() > 400 and blocks_x == 10
    assert torch.equal(offsets, ref_offsets) and torch.equal(ids, ref_ids)


@needs_cpp
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_depth_order_is_a_stable_argsort_of_the_visible_depths(dtype):
    g = torch.Generator().manual_seed(4)
    depths = (torch.rand(3000, generator=g, dtype=dtype) * 50).round() / 10 + 0.5  # many ties
    depths[:3] = torch.tensor([-0.0, 0.0, float("nan")], dtype=dtype)
    visible = torch.rand(3000, generator=g) > 0.2
    visible[:3] = True
    ids = torch.nonzero(visible).squeeze(1)
    expected = ids[torch.argsort(depths[ids], stable=True)]
    assert torch.equal(rasterize_cpp._kernel().depth_order(visible, depths), expected)


def _four_edge_minimum(proj, gid, bx, by):
    """The rectangle minimum of the form over all four block edges (the facing-edge rule's oracle)."""
    mu, con = proj.means2d[gid], proj.conics[gid]
    a, b, c = con[:, 0], con[:, 1], con[:, 2]
    xa, ya = bx * rasterize_ref.SUBTILE - mu[:, 0], by * rasterize_ref.SUBTILE - mu[:, 1]
    xb, yb = xa + (rasterize_ref.SUBTILE - 1), ya + (rasterize_ref.SUBTILE - 1)
    def form(dx, dy):
        return a * dx * dx + 2 * b * dx * dy + c * dy * dy
    edges = [form(x, torch.minimum(torch.maximum(-b * x / c, ya), yb)) for x in (xa, xb)]
    edges += [form(torch.minimum(torch.maximum(-b * y / a, xa), xb), y) for y in (ya, yb)]
    q = torch.stack(edges).min(0).values
    inside = (xa <= 0) & (xb >= 0) & (ya <= 0) & (yb >= 0)
    return torch.where(inside, torch.zeros_like(q), q)


def test_block_form_minimum_facing_edges_equal_the_four_edge_minimum():
    """rasterize_ref._block_form_minimum takes only the edges facing the mean; the minimum must be the same."""
    proj, _, _ = _screen_space_extremes(torch.float64)
    n = proj.means2d.shape[0]
    gid = torch.arange(n).repeat_interleave(48)
    bx, by = torch.arange(8).repeat(6).repeat(n), torch.arange(6).repeat_interleave(8).repeat(n)
    got, expected = rasterize_ref._block_form_minimum(proj, gid, bx, by), _four_edge_minimum(proj, gid, bx, by)
    inside = expected == 0
    assert 0 < int(inside.sum()) < len(expected) and torch.equal(got[inside], expected[inside])
    torch.testing.assert_close(got[~inside], expected[~inside], rtol=1e-12, atol=0.0)


@needs_cpp
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_binning_matches_reference_on_extreme_shapes(dtype):
    proj, opac, _ = _screen_space_extremes(dtype)
    ref_offsets, ref_ids = rasterize_cpp.block_lists(rasterize_ref.bin_tiles(proj, opac, 45, 29))
    offsets, ids, _ = rasterize_cpp.bin_blocks(proj, opac, 45, 29)
    assert ids.numel() > 300
    assert torch.equal(offsets, ref_offsets) and torch.equal(ids, ref_ids)


def _screen_space_extremes(dtype):
    """Screen-space Gaussians that probe the kernel's per-Gaussian pixel window (csrc/composite.cpp).

    Round ones of many sizes, needle-like ones (b^2 close to ac, long in a diagonal), centres off
    the image and between pixels, opacities just above, at and below alpha_min, and one conic
    that is not positive definite (the window must then cover the whole block).
    """
    g = torch.Generator().manual_seed(21)
    n = 160
    m2d = (torch.rand(n, 2, generator=g, dtype=dtype) * torch.tensor([60.0, 44.0], dtype=dtype)) - 8.0
    sigma = torch.exp(torch.rand(n, generator=g, dtype=dtype) * 3.5 - 1.0).to(dtype)  # 0.37 .. 12 px
    a = 1.0 / sigma**2
    c = a * torch.exp(torch.rand(n, generator=g, dtype=dtype) * 2.0 - 1.0)
    corr = torch.rand(n, generator=g, dtype=dtype) * 1.98 - 0.99
    corr[:20] = 0.9995 * torch.sign(corr[:20])  # needles
    b = corr * torch.sqrt(a * c)
    con = torch.stack([a, b, c], 1)
    con[-1] = torch.tensor([0.2, 0.5, 0.2], dtype=dtype)  # not positive definite
    opac = torch.rand(n, generator=g, dtype=dtype) * 0.9 + 0.05
    opac[20:24] = torch.tensor([1.0 / 255.0, 1.0 / 255.0 * (1 + 1e-3), 1.0 / 255.0 * (1 - 1e-3), 0.0], dtype=dtype)
    feats = torch.rand(n, 4, generator=g, dtype=dtype)
    depths = torch.rand(n, generator=g, dtype=dtype) + 1.0
    radii = torch.full((n,), 40, dtype=torch.int64)  # every tile: the block culling decides
    return rasterize_ref.Projected(m2d, con, depths, radii, torch.ones(n, dtype=torch.bool)), opac, feats


@needs_cpp
@pytest.mark.parametrize("dtype,tol", [(torch.float32, 1e-4), (torch.float64, 1e-10)])
def test_pixel_window_matches_reference_on_extreme_shapes(dtype, tol):
    """The kernel visits only each Gaussian's window of pixels; that must change no pixel and no gradient."""
    w, h = 45, 29  # partial blocks on both edges
    proj, opac, feats = _screen_space_extremes(dtype)
    leaves = [t.clone().requires_grad_(True) for t in (proj.means2d, proj.conics, opac, feats)]

    def run(composite_fn):
        p = rasterize_ref.Projected(leaves[0], leaves[1], proj.depths, proj.radii, proj.visible)
        out, alpha = composite_fn(p, leaves[2], leaves[3], w, h)
        wr = torch.rand(h, w, 4, generator=torch.Generator().manual_seed(3), dtype=dtype)
        for t in leaves:
            t.grad = None
        ((out * wr).sum() + (alpha * wr[..., 0]).sum()).backward()
        return out.detach(), alpha.detach(), [t.grad.clone() for t in leaves]

    out_ref, alpha_ref, g_ref = run(rasterize_ref.composite)
    out_cpp, alpha_cpp, g_cpp = run(rasterize_cpp.composite_cpp)
    assert 0.2 < float(alpha_ref.mean()) < 0.999  # neither empty nor saturated
    torch.testing.assert_close(out_cpp, out_ref, atol=tol, rtol=tol)
    torch.testing.assert_close(alpha_cpp, alpha_ref, atol=tol, rtol=tol)
    for name, a, b in zip(("means2d", "conics", "opacities", "features"), g_cpp, g_ref):
        assert float(b.abs().max()) > 0, name
        assert float((a - b).abs().max() / b.abs().max()) < 10 * tol, name


@needs_cpp
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_frustum_candidates_kernel_matches_its_oracle(dtype):
    """The C++ frustum pass against model.frustum_candidates, and a superset of what is drawn."""
    from panoimager_ros.splat.model import frustum_candidates

    w, h = 60, 40
    g = torch.Generator().manual_seed(31)
    means = (torch.rand(3000, 3, generator=g, dtype=dtype) - 0.5) * torch.tensor([12.0, 12.0, 10.0], dtype=dtype)
    scales = torch.exp(torch.rand(3000, 3, generator=g, dtype=dtype) * 4.0 - 5.0)
    means[:5] = torch.tensor([float("nan"), 0.0, 2.0], dtype=dtype)  # a broken row is not drawn
    means[5:10, 2] = 0.005  # just behind the near plane
    cam = torch.eye(4, dtype=dtype)
    cam[:3, :3] = torch.tensor([[0.96, -0.28, 0.0], [0.28, 0.96, 0.0], [0.0, 0.0, 1.0]], dtype=dtype)
    cam[:3, 3] = torch.tensor([0.3, -0.2, 0.5], dtype=dtype)
    K = _K(40.0, w, h, dtype)
    keep = rasterize_cpp.frustum_candidates_cpp(means, scales, cam, K, w, h)
    oracle = frustum_candidates(means, scales, cam, K, w, h)
    assert 0.1 < float(oracle.float().mean()) < 0.9  # some in, some out
    assert int((keep != oracle).sum()) <= 3  # the same rule; only a rounding on an exact edge may differ
    quats = torch.tensor([[1.0, 0.0, 0.0, 0.0]], dtype=dtype).expand(3000, 4)
    drawn = rasterize_ref.project_gaussians(means, quats, scales, cam, K, w, h, 0.01).visible
    assert bool(drawn.any()) and not bool((drawn & ~keep).any())


# ---- the EWA projection kernel (csrc/projection.cpp) against rasterize_ref.project_gaussians ----

W_P, H_P = 40, 30  # projection tests' image size


def _proj_K(dtype):
    return torch.tensor([[30.0, 0.0, 19.0], [0.0, 33.0, 15.5], [0.0, 0.0, 1.0]], dtype=dtype)


def _proj_cam(dtype):
    """A rotated, translated cam_from_world (every term of the camera gradient is non-zero)."""
    a, b = 0.4, -0.25
    rx = torch.tensor([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]], dtype=dtype)
    ry = torch.tensor([[math.cos(b), 0, math.sin(b)], [0, 1, 0], [-math.sin(b), 0, math.cos(b)]], dtype=dtype)
    cam = torch.eye(4, dtype=dtype)
    cam[:3, :3] = rx @ ry
    cam[:3, 3] = torch.tensor([0.2, -0.1, 0.3], dtype=dtype)
    return cam


def _proj_scene(n: int, seed: int, dtype):
    """Camera-frame means over a wide box (behind, near plane, off-screen, clamped), raw quaternions."""
    g = torch.Generator().manual_seed(seed)
    pc = (torch.rand(n, 3, generator=g, dtype=dtype) - 0.5) * torch.tensor([9.0, 9.0, 6.0], dtype=dtype)
    pc[:, 2] += 2.0  # z in [-1, 5]: a sixth behind the camera
    pc[: n // 10, 2] = torch.rand(n // 10, generator=g, dtype=dtype) * 0.02  # straddling near = 0.01
    cam = _proj_cam(dtype)
    means = (pc - cam[:3, 3]) @ cam[:3, :3]  # world = R^T (p - t)
    quats = torch.randn(n, 4, generator=g, dtype=dtype) * 2.0  # not unit: the kernel normalises
    scales = torch.rand(n, 3, generator=g, dtype=dtype) * 0.3 + 0.005
    return means, quats, scales, cam


def _project_both(scene, dtype, cam_grad=True):
    """(Projected, grads) of the reference and of the kernel under one random linear loss."""
    n = scene[0].shape[0]
    g = torch.Generator().manual_seed(11)
    w_m, w_c, w_d = (torch.randn(n, k, generator=g, dtype=dtype) for k in (2, 3, 1))
    results = []
    for fn in (rasterize_ref.project_gaussians, rasterize_cpp.project_gaussians_cpp):
        params = [t.clone().requires_grad_(i < 3 or cam_grad) for i, t in enumerate(scene)]
        p = fn(*params, _proj_K(dtype), W_P, H_P, 0.01)
        ((p.means2d * w_m).sum() + (p.conics * w_c).sum() + (p.depths * w_d[:, 0]).sum()).backward()
        results.append((p, [t.grad for t in params]))
    return results


def _proj_cases(p, scene) -> dict[str, int]:
    """How many Gaussians fall in each case the tests must cover."""
    pc = scene[0] @ scene[3][:3, :3].T + scene[3][:3, 3]
    z = pc[:, 2]
    in_front = z > 0.01
    ratio = (pc[:, 0] / z).abs()
    return {"behind or at the near plane": int((~in_front).sum()), "visible": int(p.visible.sum()),
            "in front, off-screen": int((in_front & ~p.visible).sum()),
            "clamped Jacobian": int((in_front & (ratio > 1.6)).sum())}


@needs_cpp
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_projection_forward_matches_reference(dtype):
    scene = _proj_scene(3000, seed=21, dtype=dtype)
    (ref, _), (cpp, _) = _project_both(scene, dtype)
    assert all(v > 50 for v in _proj_cases(ref, scene).values()), _proj_cases(ref, scene)
    # float32: the near-plane rows have z ~ 1e-2 from a rotated pose (cancellation), hence rtol 1e-4
    tol = {"atol": 1e-12, "rtol": 1e-12} if dtype == torch.float64 else {"atol": 1e-5, "rtol": 1e-4}
    for name in ("means2d", "conics", "depths"):
        torch.testing.assert_close(getattr(cpp, name), getattr(ref, name), **tol, msg=name)
    assert torch.equal(cpp.visible, ref.visible) and torch.equal(cpp.radii, ref.radii)
    assert cpp.radii.dtype == torch.int64 and cpp.visible.dtype == torch.bool


def _rel_err(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a - b).abs().max() / b.abs().max())


@needs_cpp
@pytest.mark.parametrize(("dtype", "tol"), [(torch.float64, 1e-8), (torch.float32, 1e-4)])
def test_projection_backward_matches_autograd(dtype, tol):
    scene = _proj_scene(3000, seed=22, dtype=dtype)
    (_, g_ref), (_, g_cpp) = _project_both(scene, dtype)
    for name, a, b in zip(("means", "quats", "scales", "cam_from_world"), g_cpp, g_ref):
        assert float(b.abs().max()) > 0, name
        assert _rel_err(a, b) < tol, name
        if dtype == torch.float64:  # also row by row: small gradients must be right too
            err = (a - b).abs().amax(-1) / b.abs().amax(-1).clamp_min(1e-30)
            assert float(err.max()) < 1e-6, name
    assert float(g_cpp[3][3].abs().max()) == 0.0  # the bottom row of the pose gets no gradient


@needs_cpp
def test_projection_without_pose_gradient():
    scene = _proj_scene(500, seed=23, dtype=torch.float64)
    (_, g_ref), (_, g_cpp) = _project_both(scene, torch.float64, cam_grad=False)
    assert g_cpp[3] is None and g_ref[3] is None
    for a, b in zip(g_cpp[:3], g_ref[:3]):
        assert _rel_err(a, b) < 1e-8


@needs_cpp
def test_projection_gradcheck_float64():
    dtype = torch.float64
    pc = torch.tensor([[0.1, -0.2, 2.0], [0.5, 0.3, 1.5], [4.0, -0.1, 1.0],  # visible x2, x clamped
                       [0.2, -3.5, 1.2], [0.3, 0.2, -1.0]], dtype=dtype)  # y clamped, behind
    cam = _proj_cam(dtype)
    means = (pc - cam[:3, 3]) @ cam[:3, :3]
    g = torch.Generator().manual_seed(24)
    quats = torch.randn(5, 4, generator=g, dtype=dtype)
    scales = torch.rand(5, 3, generator=g, dtype=dtype) * 0.3 + 0.05
    K = _proj_K(dtype)

    def fn(m, q, s, c):
        p = rasterize_cpp.project_gaussians_cpp(m, q, s, c, K, W_P, H_P, 0.01)
        return p.means2d, p.conics, p.depths

    params = tuple(t.clone().requires_grad_(True) for t in (means, quats, scales, cam))
    assert torch.autograd.gradcheck(fn, params, eps=1e-6, atol=1e-6, rtol=1e-4)


@needs_cpp
def test_render_cpp_uses_the_projection_kernel_and_its_pose_gradient():
    """render_cpp projects in C++ (not the PyTorch fallback); the pose gradient matches the reference."""
    w = h = 32
    scene = _random_scene(150, seed=25, dtype=torch.float64)
    cams, outs = [], []
    for backend in (REF, CPP):
        params = [t.clone().requires_grad_(True) for t in scene]
        cam = _proj_cam(torch.float64) @ torch.eye(4, dtype=torch.float64)
        cam[:3, 3] = torch.tensor([0.05, 0.0, 0.1], dtype=torch.float64)
        cam = cam.detach().requires_grad_(True)
        out = render(*params, cam, _K(0.9 * w, w, h, torch.float64), w, h, backend=backend)
        wr, wd, wa = _loss_weights(h, w, torch.float64)
        ((out.rgb * wr).sum() + 0.1 * (out.depth * wd).sum() + (out.alpha * wa).sum()).backward()
        cams.append(cam.grad)
        outs.append(out)
    assert type(outs[1].meta["means2d"].grad_fn).__name__ == "_ProjectCppBackward"
    assert float(outs[0].alpha.detach().mean()) > 0.1
    torch.testing.assert_close(outs[1].rgb, outs[0].rgb, atol=1e-10, rtol=1e-10)
    assert float(cams[0].abs().max()) > 0
    torch.testing.assert_close(cams[1], cams[0], atol=1e-9, rtol=1e-8)


@needs_cpp
def test_projection_with_intrinsics_gradient_falls_back_to_reference():
    means, quats, scales, cam = _proj_scene(50, seed=26, dtype=torch.float64)
    K = _proj_K(torch.float64).requires_grad_(True)
    p = rasterize_cpp.project_gaussians_cpp(means, quats, scales, cam, K, W_P, H_P, 0.01)
    assert type(p.means2d.grad_fn).__name__ != "_ProjectCppBackward"
    p.means2d.sum().backward()
    assert K.grad is not None and float(K.grad.abs().max()) > 0
