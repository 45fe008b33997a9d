"""The one Gaussian-rasterizer interface of the Ω4 stage.

``render`` draws N 3D Gaussians into one pinhole view (OpenCV optical camera,
``cam_from_world`` (4, 4), ``K`` (3, 3) with pixel centres at integer
coordinates, see :mod:`panoimager_ros.geometry.pinhole`). It is differentiable
in every Gaussian parameter. Backends:

* ``REFERENCE`` — plain PyTorch EWA splatting (:mod:`.rasterize_ref`), CPU or GPU, the test oracle;
* ``CPP`` — the C++/OpenMP compositing kernel (:mod:`.rasterize_cpp`), CPU only, when built by
  ``python -m panoimager_ros.splat.build_ext`` (the Makefile's venv step);
* ``GSPLAT`` — gsplat's CUDA ``rasterization`` (:mod:`.rasterize_gsplat`), CUDA only;
* ``AUTO`` — GSPLAT on CUDA tensors when importable, CPP on CPU tensors when built, else REFERENCE.

Activations are the caller's job: scales are linear and positive, opacities lie in
(0, 1), colours in [0, 1]. Quaternions (w, x, y, z) are normalised inside.
"""

from __future__ import annotations

import torch
from torch import Tensor

from panoimager_ros.core.errors import BackendUnavailableError, InputError
from panoimager_ros.splat.render_types import DEPTH_EPS, RasterBackend, RenderOutput, check_inputs, means2d_grad

__all__ = ["DEPTH_EPS", "RasterBackend", "RenderOutput", "check_inputs", "means2d_grad", "render", "render_batch",
           "resolve_backend"]


def _gsplat_ok(device: torch.device) -> bool:
    if device.type != "cuda":
        return False
    from panoimager_ros.splat import rasterize_gsplat

    return rasterize_gsplat.available()


def _cpp_ok(device: torch.device) -> bool:
    if device.type != "cpu":
        return False
    from panoimager_ros.splat import rasterize_cpp

    return rasterize_cpp.available()


def resolve_backend(backend: RasterBackend, device: torch.device) -> RasterBackend:
    """The concrete backend AUTO picks for tensors on ``device`` (others are returned as is)."""
    if backend is not RasterBackend.AUTO:
        return backend
    if _gsplat_ok(device):
        return RasterBackend.GSPLAT
    if _cpp_ok(device):
        return RasterBackend.CPP
    return RasterBackend.REFERENCE


def render(
    means: Tensor,  # [N, 3] world
    quats_wxyz: Tensor,  # [N, 4] (normalised inside)
    scales: Tensor,  # [N, 3] linear, > 0
    opacities: Tensor,  # [N] in (0, 1)
    colors: Tensor,  # [N, 3] in [0, 1]
    cam_from_world: Tensor,  # [4, 4] OpenCV
    K: Tensor,  # [3, 3]
    width: int,
    height: int,
    background: Tensor | None = None,  # [3], default black
    backend: RasterBackend = RasterBackend.AUTO,
    near: float = 0.01,
) -> RenderOutput:
    """Render one view; see the module docstring for conventions (numpy poses / K are accepted)."""
    cam_from_world = torch.as_tensor(cam_from_world)
    K = torch.as_tensor(K)
    check_inputs(means, quats_wxyz, scales, opacities, colors, cam_from_world, K, width, height)
    cam_from_world = cam_from_world.to(means)
    K = K.to(means)
    if background is not None:
        background = torch.as_tensor(background).to(means).reshape(3)
    chosen = resolve_backend(backend, means.device)
    if chosen is RasterBackend.REFERENCE:
        from panoimager_ros.splat.rasterize_ref import render_reference

        out = render_reference(means, quats_wxyz, scales, opacities, colors, cam_from_world, K, width, height,
                               background=background, near=near)
    elif chosen is RasterBackend.GSPLAT:
        from panoimager_ros.splat.rasterize_gsplat import render_gsplat

        out = render_gsplat(means, quats_wxyz, scales, opacities, colors, cam_from_world[None], K[None],
                            width, height, background=background, near=near)[0]
    elif chosen is RasterBackend.CPP:
        from panoimager_ros.splat.rasterize_cpp import render_cpp

        out = render_cpp(means, quats_wxyz, scales, opacities, colors, cam_from_world, K, width, height,
                         background=background, near=near)
    else:
        raise BackendUnavailableError(chosen.value, "no such concrete backend")
    out.meta["backend"] = chosen
    return out


def render_batch(
    means: Tensor,  # [N, 3] world
    quats_wxyz: Tensor,  # [N, 4]
    scales: Tensor,  # [N, 3]
    opacities: Tensor,  # [N]
    colors: Tensor,  # [N, 3]
    cam_from_world: Tensor,  # [V, 4, 4]
    K: Tensor,  # [V, 3, 3]
    width: int,
    height: int,
    background: Tensor | None = None,  # [3]
    backend: RasterBackend = RasterBackend.AUTO,
    near: float = 0.01,
) -> list[RenderOutput]:
    """Render V views of the same Gaussians (one gsplat call on CUDA, a loop otherwise)."""
    cam_from_world, K = torch.as_tensor(cam_from_world), torch.as_tensor(K)
    if cam_from_world.ndim != 3 or cam_from_world.shape[1:] != (4, 4):
        raise InputError("cam_from_world", f"expected [V, 4, 4], got {tuple(cam_from_world.shape)}")
    if K.shape != (cam_from_world.shape[0], 3, 3):
        raise InputError("K", f"expected [{cam_from_world.shape[0]}, 3, 3], got {tuple(K.shape)}")
    chosen = resolve_backend(backend, means.device)
    if chosen is RasterBackend.GSPLAT:
        check_inputs(means, quats_wxyz, scales, opacities, colors, cam_from_world[0], K[0], width, height)
        from panoimager_ros.splat.rasterize_gsplat import render_gsplat

        bg = None if background is None else torch.as_tensor(background).to(means).reshape(3)
        outs = render_gsplat(means, quats_wxyz, scales, opacities, colors, cam_from_world.to(means), K.to(means),
                             width, height, background=bg, near=near)
        for o in outs:
            o.meta["backend"] = chosen
        return outs
    return [render(means, quats_wxyz, scales, opacities, colors, cam_from_world[v], K[v], width, height,
                   background=background, backend=chosen, near=near) for v in range(cam_from_world.shape[0])]
