"""gsplat backend: unavailability without CUDA, parity with the reference on CUDA."""

from __future__ import annotations

import pytest
import torch

from panoimager_ros.core.errors import BackendUnavailableError
from panoimager_ros.splat import rasterize_gsplat
from panoimager_ros.splat.rasterize import RasterBackend, means2d_grad, render, render_batch, resolve_backend

HAS_GSPLAT = rasterize_gsplat.available()



def _scene(n: int, device: str, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    means = (torch.rand(n, 3, generator=g) - 0.5) * torch.tensor([2.0, 2.0, 1.0])
    means[:, 2] += 3.0
    quats = torch.randn(n, 4, generator=g)
    scales = torch.rand(n, 3, generator=g) * 0.08 + 0.03
    opac = torch.rand(n, generator=g) * 0.6 + 0.2
    cols = torch.rand(n, 3, generator=g)
    return [t.to(device) for t in (means, quats, scales, opac, cols)]


def _K(f: float, w: int, h: int) -> torch.Tensor:
    return torch.tensor([[f, 0.0, (w - 1) / 2.0], [0.0, f, (h - 1) / 2.0], [0.0, 0.0, 1.0]])


def test_auto_on_cpu_is_not_gsplat():
    # REFERENCE, or CPP when the C++ kernel is built (test/splat/test_rasterize_cpp.py checks which)
    assert resolve_backend(RasterBackend.AUTO, torch.device("cpu")) in (RasterBackend.REFERENCE, RasterBackend.CPP)


@pytest.mark.skipif(torch.cuda.is_available(), reason="checks the no-CUDA error path")
def test_unavailable_without_cuda_names_the_reason():
    with pytest.raises(BackendUnavailableError, match="gsplat.*CUDA"):
        render(*_scene(3, "cpu"), torch.eye(4), _K(20.0, 16, 16), 16, 16, backend=RasterBackend.GSPLAT)
    assert not rasterize_gsplat.available()


@pytest.mark.skipif(not HAS_GSPLAT, reason="gsplat with CUDA not available")
def test_parity_with_reference():
    w, h = 64, 48
    K = _K(50.0, w, h)
    cam = torch.eye(4)
    cam[:3, 3] = torch.tensor([0.1, -0.05, 0.2])
    bg = torch.tensor([0.2, 0.3, 0.4])
    outs = {}
    for name, dev, backend in [("ref", "cpu", RasterBackend.REFERENCE), ("gs", "cuda", RasterBackend.GSPLAT)]:
        params = [p.requires_grad_() for p in _scene(200, dev)]
        out = render(*params, cam.to(dev), K.to(dev), w, h, background=bg.to(dev), backend=backend)
        (out.rgb.square().sum() + 0.1 * out.depth_accum.sum()).backward()
        outs[name] = (out, [p.grad.cpu() for p in params], means2d_grad(out.meta).cpu())
    (ref, ref_g, ref_m2d), (gs, gs_g, gs_m2d) = outs["ref"], outs["gs"]
    # the 3-sigma tile truncation differs slightly between implementations: compare loosely per pixel
    assert (ref.rgb - gs.rgb.cpu()).abs().mean() < 2e-3 and (ref.rgb - gs.rgb.cpu()).abs().max() < 3e-2
    assert (ref.alpha - gs.alpha.cpu()).abs().mean() < 2e-3
    m = (ref.alpha > 0.5) & (gs.alpha.cpu() > 0.5)
    assert (ref.depth[m] - gs.depth.cpu()[m]).abs().mean() < 1e-2
    agree = (ref.meta["visible"] == gs.meta["visible"].cpu()).float().mean()
    assert agree > 0.95  # off-screen culling margins differ slightly
    for a, b in zip(ref_g + [ref_m2d], gs_g + [gs_m2d]):
        cos = torch.nn.functional.cosine_similarity(a.flatten(), b.flatten(), dim=0)
        assert cos > 0.98


@pytest.mark.skipif(not HAS_GSPLAT, reason="gsplat with CUDA not available")
def test_batch_matches_single_on_cuda():
    w, h = 32, 32
    scene = _scene(50, "cuda")
    cams = torch.eye(4).repeat(2, 1, 1).cuda()
    cams[1, 0, 3] = 0.2
    Ks = torch.stack([_K(30.0, w, h), _K(35.0, w, h)]).cuda()
    outs = render_batch(*scene, cams, Ks, w, h, backend=RasterBackend.GSPLAT)
    for v in range(2):
        single = render(*scene, cams[v], Ks[v], w, h, backend=RasterBackend.GSPLAT)
        assert torch.allclose(outs[v].rgb, single.rgb, atol=1e-5)
