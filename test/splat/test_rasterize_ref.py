"""Tests of the reference EWA rasterizer through the public ``render`` interface."""

from __future__ import annotations

import math

import pytest
import torch

from panoimager_ros.core.errors import InputError
from panoimager_ros.splat import rasterize_ref
from panoimager_ros.splat.rasterize import RasterBackend, RenderOutput, means2d_grad, render, render_batch

REF = RasterBackend.REFERENCE



def _K(f: float, w: int, h: int, dtype=torch.float32) -> torch.Tensor:
    return torch.tensor([[f, 0.0, (w - 1) / 2.0], [0.0, f, (h - 1) / 2.0], [0.0, 0.0, 1.0]], dtype=dtype)


def _gauss(means, scale=0.05, opacity=0.8, colors=None, dtype=torch.float32):
    means = torch.as_tensor(means, dtype=dtype).reshape(-1, 3)
    n = means.shape[0]
    quats = torch.tensor([[1.0, 0.0, 0.0, 0.0]], dtype=dtype).repeat(n, 1)
    scales = torch.full((n, 3), scale, dtype=dtype)
    opac = torch.full((n,), opacity, dtype=dtype)
    cols = torch.full((n, 3), 0.5, dtype=dtype) if colors is None else torch.as_tensor(colors, dtype=dtype)
    return means, quats, scales, opac, cols


def _random_scene(n: int, seed: int = 0, dtype=torch.float32):
    g = torch.Generator().manual_seed(seed)
    means = (torch.rand(n, 3, generator=g, dtype=dtype) - 0.5) * torch.tensor([2.0, 2.0, 1.0], dtype=dtype)
    means[:, 2] += 3.0
    quats = torch.randn(n, 4, generator=g, dtype=dtype)
    scales = torch.rand(n, 3, generator=g, dtype=dtype) * 0.1 + 0.05
    opac = torch.rand(n, generator=g, dtype=dtype) * 0.6 + 0.2
    cols = torch.rand(n, 3, generator=g, dtype=dtype)
    return means, quats, scales, opac, cols


def test_smoke_and_shapes():
    w, h = 40, 24
    out = render(*_random_scene(30), torch.eye(4), _K(30.0, w, h), w, h, backend=REF)
    assert isinstance(out, RenderOutput)
    assert out.rgb.shape == (h, w, 3) and out.depth.shape == (h, w) and out.alpha.shape == (h, w)
    assert out.depth_accum.shape == (h, w)
    assert out.meta["means2d"].shape == (30, 2) and out.meta["radii"].shape == (30,)
    assert out.meta["visible"].dtype == torch.bool and out.meta["backend"] is REF
    assert torch.all(out.alpha >= 0) and torch.all(out.alpha <= 1)
    assert torch.allclose(out.depth * out.alpha, out.depth_accum, atol=1e-5)


def test_empty_scene():
    out = render(*_gauss(torch.zeros(0, 3)), torch.eye(4), _K(20.0, 16, 16), 16, 16, backend=REF)
    assert torch.all(out.rgb == 0) and torch.all(out.alpha == 0)


def test_single_isotropic_gaussian_known_values():
    w = h = 33  # principal point (16, 16) is a pixel centre
    f, z, s, o = 40.0, 2.0, 0.05, 0.7
    out = render(*_gauss([0.0, 0.0, z], scale=s, opacity=o, colors=[[0.2, 0.6, 1.0]]),
                 torch.eye(4), _K(f, w, h), w, h, backend=REF)
    assert torch.allclose(out.alpha[16, 16], torch.tensor(o), atol=1e-5)
    assert torch.allclose(out.rgb[16, 16], o * torch.tensor([0.2, 0.6, 1.0]), atol=1e-5)
    var = (f * s / z) ** 2 + rasterize_ref.EPS2D  # EWA: J Sigma J^T + 0.3 at the axis
    for du, dv in [(1, 0), (2, 1), (0, 3)]:
        expected = o * math.exp(-0.5 * (du * du + dv * dv) / var)
        assert abs(float(out.alpha[16 + dv, 16 + du]) - expected) < 1e-5
    a = out.alpha
    assert torch.allclose(a, a.flip(0), atol=1e-6) and torch.allclose(a, a.flip(1), atol=1e-6)
    assert torch.allclose(a, a.T, atol=1e-6)
    visible = out.alpha > 1e-3
    assert torch.allclose(out.depth[visible], torch.tensor(z), atol=1e-5)


def test_footprint_across_tile_corner_is_symmetric():
    w = h = 32
    f, z = 30.0, 2.0
    K = torch.tensor([[f, 0.0, 15.5], [0.0, f, 15.5], [0.0, 0.0, 1.0]])  # centre on the 4-tile corner
    out = render(*_gauss([0.0, 0.0, z], scale=0.15), torch.eye(4), K, w, h, backend=REF)
    a = out.alpha
    assert int(out.meta["radii"][0]) > 4
    assert torch.allclose(a, a.flip(0), atol=1e-6) and torch.allclose(a, a.flip(1), atol=1e-6)


def test_opacity_clamp():
    w = h = 17
    out = render(*_gauss([0.0, 0.0, 2.0], opacity=1.0), torch.eye(4), _K(20.0, w, h), w, h, backend=REF)
    assert torch.allclose(out.alpha.max(), torch.tensor(rasterize_ref.ALPHA_MAX), atol=1e-6)


def test_two_gaussians_depth_order_independent_of_input_order():
    w = h = 17
    red, blue = [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]
    o = 0.8
    front_first = _gauss([[0.0, 0.0, 2.0], [0.0, 0.0, 4.0]], scale=0.1, opacity=o, colors=[red, blue])
    back_first = _gauss([[0.0, 0.0, 4.0], [0.0, 0.0, 2.0]], scale=0.1, opacity=o, colors=[blue, red])
    K = _K(20.0, w, h)
    a = render(*front_first, torch.eye(4), K, w, h, backend=REF)
    b = render(*back_first, torch.eye(4), K, w, h, backend=REF)
    assert torch.allclose(a.rgb, b.rgb, atol=1e-6) and torch.allclose(a.depth, b.depth, atol=1e-6)
    c = a.rgb[8, 8]
    assert torch.allclose(c, torch.tensor([o, 0.0, o * (1 - o)]), atol=1e-5)
    assert torch.allclose(a.alpha[8, 8], torch.tensor(1 - (1 - o) ** 2), atol=1e-5)
    expected_depth = (o * 2.0 + o * (1 - o) * 4.0) / (1 - (1 - o) ** 2)
    assert torch.allclose(a.depth[8, 8], torch.tensor(expected_depth), atol=1e-4)


def test_early_stop_transmittance():
    w = h = 17  # a stack of opaque Gaussians: the walk stops once T would drop under 1e-4
    means = [[0.0, 0.0, 2.0 + 0.1 * i] for i in range(6)]
    out = render(*_gauss(means, scale=0.2, opacity=0.95), torch.eye(4), _K(20.0, w, h), w, h, backend=REF)
    # T after 3 is 0.05^3 = 1.25e-4 >= 1e-4, a 4th would give 6e-6 < 1e-4: exactly three contribute
    assert torch.allclose(out.alpha[8, 8], torch.tensor(1 - 0.05**3), atol=1e-6)


def test_background():
    w = h = 17
    bg = torch.tensor([0.1, 0.2, 0.3])
    out = render(*_gauss([0.0, 0.0, 2.0], opacity=0.5, colors=[[1.0, 1.0, 1.0]]), torch.eye(4), _K(20.0, w, h),
                 w, h, background=bg, backend=REF)
    assert torch.allclose(out.rgb[0, 0], bg, atol=1e-4)  # corner far from the Gaussian
    assert torch.allclose(out.rgb[8, 8], 0.5 + 0.5 * bg, atol=1e-5)


def test_behind_camera_and_near_culled():
    w = h = 17
    out = render(*_gauss([[0.0, 0.0, -2.0], [0.0, 0.0, 0.005]], scale=0.1), torch.eye(4), _K(20.0, w, h),
                 w, h, backend=REF, near=0.01)
    assert not out.meta["visible"].any() and torch.all(out.meta["radii"] == 0)
    assert torch.all(out.alpha == 0) and torch.all(out.rgb == 0)


def test_camera_pose_moves_the_image():
    w = h = 33  # a Gaussian at world (1, 0, 2) seen by a camera translated by +1 in x lands at the centre
    cam_from_world = torch.eye(4)
    cam_from_world[0, 3] = -1.0
    out = render(*_gauss([1.0, 0.0, 2.0]), cam_from_world, _K(40.0, w, h), w, h, backend=REF)
    assert torch.allclose(out.meta["means2d"][0], torch.tensor([16.0, 16.0]), atol=1e-5)
    assert int(out.alpha.flatten().argmax()) == 16 * w + 16


def test_chunking_does_not_change_result(monkeypatch):
    w, h = 48, 40
    scene = _random_scene(60, seed=3)
    K = _K(40.0, w, h)
    full = render(*scene, torch.eye(4), K, w, h, backend=REF)
    monkeypatch.setattr(rasterize_ref, "CHUNK_ELEMS", 256 * 4)
    chunked = render(*scene, torch.eye(4), K, w, h, backend=REF)
    assert torch.allclose(full.rgb, chunked.rgb, atol=1e-6) and torch.allclose(full.alpha, chunked.alpha, atol=1e-6)


def test_bad_input_raises():
    means, quats, scales, opac, cols = _gauss([0.0, 0.0, 2.0])
    with pytest.raises(InputError, match="scales"):
        render(means, quats, scales[:, :2], opac, cols, torch.eye(4), _K(20.0, 16, 16), 16, 16, backend=REF)
    with pytest.raises(InputError, match="K"):
        render(means, quats, scales, opac, cols, torch.eye(4), torch.eye(4), 16, 16, backend=REF)


def test_means2d_gradient_is_retained():
    w = h = 32
    params = [p.requires_grad_() for p in _random_scene(10, seed=1)]
    out = render(*params, torch.eye(4), _K(30.0, w, h), w, h, backend=REF)
    out.rgb.sum().backward()
    g = out.meta["means2d"].grad
    assert g is not None and g.shape == (10, 2) and torch.isfinite(g).all() and g.abs().sum() > 0
    assert torch.equal(means2d_grad(out.meta), g)
    assert all(p.grad is not None and torch.isfinite(p.grad).all() for p in params)


def test_render_batch_matches_render():
    w, h = 24, 20
    scene = _random_scene(20, seed=2)
    cams = torch.eye(4).repeat(2, 1, 1)
    cams[1, 0, 3] = 0.3
    Ks = torch.stack([_K(25.0, w, h), _K(30.0, w, h)])
    outs = render_batch(*scene, cams, Ks, w, h, backend=REF)
    for v in range(2):
        single = render(*scene, cams[v], Ks[v], w, h, backend=REF)
        assert torch.allclose(outs[v].rgb, single.rgb)


def test_gradcheck_float64():
    w = h = 16
    dt = torch.float64
    means = torch.tensor([[0.05, -0.03, 2.0], [-0.12, 0.08, 2.4], [0.1, 0.1, 2.9]], dtype=dt)
    quats = torch.tensor([[0.9, 0.1, -0.2, 0.3], [0.7, -0.3, 0.2, 0.1], [1.0, 0.2, 0.1, -0.1]], dtype=dt)
    scales = torch.tensor([[0.06, 0.1, 0.08], [0.09, 0.05, 0.07], [0.12, 0.1, 0.06]], dtype=dt)
    opac = torch.tensor([0.6, 0.5, 0.7], dtype=dt)
    cols = torch.tensor([[0.9, 0.2, 0.1], [0.1, 0.8, 0.3], [0.2, 0.3, 0.9]], dtype=dt)
    K = _K(24.0, w, h, dtype=dt)
    cam = torch.eye(4, dtype=dt)

    mix = torch.randn(w * h * 5, 12, generator=torch.Generator().manual_seed(0), dtype=dt)

    def fn(m, q, s, o, c):  # 12 random mixtures of every output pixel keep the check cheap
        out = render(m, q, s, o, c, cam, K, w, h, backend=REF)
        flat = torch.cat([out.rgb.reshape(-1), out.depth_accum.reshape(-1), out.alpha.reshape(-1)])
        return flat @ mix

    inputs = tuple(t.clone().requires_grad_() for t in (means, quats, scales, opac, cols))
    assert torch.autograd.gradcheck(fn, inputs, eps=1e-6, atol=1e-5, rtol=1e-4, fast_mode=False)


def _render_and_grads(dt=torch.float64):
    params = [p.clone().requires_grad_() for p in _random_scene(150, seed=5, dtype=dt)]
    w, h = 48, 40
    out = render(*params, torch.eye(4, dtype=dt), _K(45.0, w, h, dtype=dt), w, h, backend=REF)
    (out.rgb.square().sum() + 0.1 * out.depth_accum.sum() + out.alpha.sum()).backward()
    return [out.rgb.detach(), out.alpha.detach()] + [p.grad for p in params] + [out.meta["means2d"].grad]


def test_fused_backward_matches_autograd(monkeypatch):
    fused = _render_and_grads()
    monkeypatch.setattr(rasterize_ref, "USE_FUSED", False)
    plain = _render_and_grads()
    for a, b in zip(fused, plain):
        assert torch.allclose(a, b, rtol=1e-9, atol=1e-12)


def test_block_culling_is_exact(monkeypatch):
    fine = _render_and_grads()
    monkeypatch.setattr(rasterize_ref, "SUBTILE", 16)  # no refinement: plain 16x16 tiles
    coarse = _render_and_grads()
    for a, b in zip(fine, coarse):
        assert torch.allclose(a, b, rtol=1e-9, atol=1e-12)


def test_numpy_pose_and_float64_K_accepted():
    import numpy as np

    w = h = 17
    scene = _gauss([0.0, 0.0, 2.0])
    a = render(*scene, np.eye(4), _K(20.0, w, h, dtype=torch.float64).numpy(), w, h, backend=REF)
    b = render(*scene, torch.eye(4), _K(20.0, w, h), w, h, backend=REF)
    assert a.rgb.dtype == torch.float32 and torch.allclose(a.rgb, b.rgb)


def test_covariance_uses_the_models_rotation() -> None:
    """One quaternion-to-matrix function (splat/model.py): Sigma = R diag(s)^2 R^T with it."""
    from panoimager_ros.splat.model import quat_wxyz_to_rotmat

    assert not hasattr(rasterize_ref, "quat_to_rotmat")
    g = torch.Generator().manual_seed(3)
    q, s = torch.randn(5, 4, generator=g, dtype=torch.float64), torch.rand(5, 3, generator=g, dtype=torch.float64)
    r = quat_wxyz_to_rotmat(q)
    expected = r @ torch.diag_embed(s * s) @ r.transpose(-1, -2)
    assert torch.allclose(rasterize_ref.covariance_3d(q, s), expected, atol=1e-12)
