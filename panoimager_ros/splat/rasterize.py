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

import enum
from dataclasses import dataclass, field
from typing import Any

import torch
from torch import Tensor

from panoimager_ros.core.errors import BackendUnavailableError, InputError


@dataclass
class RenderOutput:
    """What a backend returns for one view."""

    rgb: Tensor  # [H, W, 3] composited colour, background added where alpha < 1
    depth: Tensor  # [H, W] NORMALISED expected z-depth: sum_i w_i z_i / max(alpha, eps); 0 where alpha ~ 0
    alpha: Tensor  # [H, W] accumulated opacity sum_i w_i = 1 - prod_i (1 - a_i)
    depth_accum: Tensor  # [H, W] UNNORMALISED accumulated z-depth sum_i w_i z_i (= depth * alpha)
    meta: dict[str, Any] = field(default_factory=dict)
    # meta keys (every backend): "means2d" screen-space means in pixels with retain_grad() called
    # when it requires grad, so after backward ``meta["means2d"].grad`` holds d loss / d means2d
    # in pixels: [N, 2] (reference), [1, N, 2] (gsplat, one view) or the batch-shared [C, N, 2]
    # (gsplat render_batch, this view is row meta["view_index"]) — means2d_grad(meta) gives [N, 2];
    # "radii" [N] int64 pixel radius (0 = not drawn), "visible" [N] bool, "depths" [N] camera z
    # of the means, "width"/"height" of the image, "backend" RasterBackend actually used.


class RasterBackend(enum.Enum):
    """Rasterizer implementation."""

    REFERENCE = "reference"  # plain PyTorch, any device
    CPP = "cpp"  # optional C++/OpenMP kernel
    GSPLAT = "gsplat"  # gsplat CUDA kernels
    AUTO = "auto"  # best available for the tensors' device


DEPTH_EPS = 1e-6  # alpha floor of the normalised depth


def check_inputs(
    means: Tensor,  # [N, 3]
    quats_wxyz: Tensor,  # [N, 4]
    scales: Tensor,  # [N, 3]
    opacities: Tensor,  # [N]
    colors: Tensor,  # [N, 3]
    cam_from_world: Tensor,  # [4, 4]
    K: Tensor,  # [3, 3]
    width: int,
    height: int,
) -> None:
    """Raise InputError naming the first parameter whose shape is wrong."""
    n = means.shape[0] if means.ndim == 2 else -1
    expected = {
        "means": (means, (n, 3)),
        "quats_wxyz": (quats_wxyz, (n, 4)),
        "scales": (scales, (n, 3)),
        "opacities": (opacities, (n,)),
        "colors": (colors, (n, 3)),
        "cam_from_world": (cam_from_world, (4, 4)),
        "K": (K, (3, 3)),
    }
    for name, (t, shape) in expected.items():
        if not isinstance(t, Tensor) or tuple(t.shape) != shape:
            got = tuple(t.shape) if isinstance(t, Tensor) else type(t).__name__
            raise InputError(name, f"expected a tensor of shape {shape} (N from means [N, 3]), got {got}")
    if width <= 0 or height <= 0:
        raise InputError("width/height", f"expected positive image size, got {width}x{height}")


def means2d_grad(meta: dict[str, Any]) -> Tensor | None:  # -> [N, 2] or None
    """This view's d loss / d means2d (pixels) after backward, whatever the backend; None before."""
    m2d = meta.get("means2d")
    if not isinstance(m2d, Tensor) or m2d.grad is None:
        return None
    grad = m2d.grad
    if grad.ndim == 3:
        grad = grad[int(meta.get("view_index", 0))]
    return grad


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
