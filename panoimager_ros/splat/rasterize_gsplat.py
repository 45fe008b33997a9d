"""gsplat backend (CUDA only; gsplat is imported lazily).

Convention conversions to gsplat's ``rasterization``:

* ``viewmats`` = our ``cam_from_world`` [C, 4, 4] (both OpenCV world->camera);
* ``Ks``: gsplat samples pixel ``j`` at ``j + 0.5``, while our K puts pixel centres at integer
  coordinates, so ``cx`` and ``cy`` are shifted by +0.5 before the call; the returned
  ``meta["means2d"]`` is gsplat's own tensor, so its VALUES are ours + 0.5 (its gradient is
  the same as in our convention);
* quaternions wxyz, linear scales, opacities [N] in (0, 1), colours [N, 3] — the same as ours;
* ``render_mode="RGB+ED"`` gives colour + NORMALISED expected depth; the background is
  composited here (``rgb + (1 - alpha) bg``), as the reference does;
* ``packed=False`` so that ``meta["means2d"]`` is dense [C, N, 2] (gradients per Gaussian).
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor

from panoimager_ros.core.errors import BackendUnavailableError
from panoimager_ros.splat.render_types import RenderOutput

_IMPORT_ERROR: str | None = None


def _import_gsplat() -> Any:
    """The gsplat module, or BackendUnavailableError with the reason."""
    global _IMPORT_ERROR
    if not torch.cuda.is_available():
        raise BackendUnavailableError("gsplat", "CUDA is not available (gsplat needs a CUDA device)")
    try:
        import gsplat
    except Exception as exc:  # ImportError, or a CUDA-extension build/load failure
        _IMPORT_ERROR = f"cannot import gsplat: {type(exc).__name__}: {exc}"
        raise BackendUnavailableError("gsplat", _IMPORT_ERROR) from exc
    return gsplat


def available() -> bool:
    """True when gsplat imports and CUDA is available."""
    try:
        _import_gsplat()
    except BackendUnavailableError:
        return False
    return True


def _per_camera_radii(radii: Tensor) -> Tensor:  # [C, N] or [C, N, 2] -> [C, N] int64
    if radii.ndim == 3:  # gsplat >= 1.5 returns per-axis radii
        radii = radii.max(dim=-1).values
    return radii.to(torch.int64)


def render_gsplat(
    means: Tensor,  # [N, 3] world
    quats_wxyz: Tensor,  # [N, 4]
    scales: Tensor,  # [N, 3] linear
    opacities: Tensor,  # [N] in (0, 1)
    colors: Tensor,  # [N, 3]
    cam_from_world: Tensor,  # [C, 4, 4] OpenCV
    K: Tensor,  # [C, 3, 3] our convention (pixel centres at integers)
    width: int,
    height: int,
    background: Tensor | None = None,  # [3]
    near: float = 0.01,
) -> list[RenderOutput]:
    """Render C views with one gsplat call; one RenderOutput per view."""
    gsplat = _import_gsplat()
    if means.device.type != "cuda":
        raise BackendUnavailableError("gsplat", f"tensors are on {means.device}, gsplat needs CUDA tensors")
    ks = K.clone()
    ks[:, 0, 2] = ks[:, 0, 2] + 0.5
    ks[:, 1, 2] = ks[:, 1, 2] + 0.5
    quats = quats_wxyz / quats_wxyz.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    colors_out, alphas, meta = gsplat.rasterization(
        means, quats, scales, opacities, colors, cam_from_world, ks, width, height,
        near_plane=near, eps2d=0.3, packed=False, render_mode="RGB+ED", rasterize_mode="classic",
    )
    means2d = meta["means2d"]  # [C, N, 2] in gsplat pixel coords
    if means2d.requires_grad:
        means2d.retain_grad()
    radii = _per_camera_radii(meta["radii"])
    outs = []
    for c in range(cam_from_world.shape[0]):
        alpha = alphas[c, ..., 0]
        rgb = colors_out[c, ..., :3]
        if background is not None:
            rgb = rgb + (1.0 - alpha)[..., None] * background
        depth = colors_out[c, ..., 3]
        view_meta = {
            # the retained tensor itself (a view of it would get no .grad): [1, N, 2] for one
            # camera, the shared [C, N, 2] in a batch (row "view_index"); see rasterize.means2d_grad
            "means2d": means2d,
            "view_index": c,
            "radii": radii[c],
            "visible": radii[c] > 0,
            "depths": meta["depths"][c],
            "width": width,
            "height": height,
        }
        outs.append(RenderOutput(rgb=rgb, depth=depth, alpha=alpha, depth_accum=depth * alpha, meta=view_meta))
    return outs
