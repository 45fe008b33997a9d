"""What every rasterizer backend shares: its output record, the backend enum, the input check.

Kept apart from :mod:`.rasterize` (the dispatcher) so that the backends (:mod:`.rasterize_ref`,
:mod:`.rasterize_cpp`, :mod:`.rasterize_gsplat`) import their types from below the dispatcher
that imports them.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import Any

from torch import Tensor

from panoimager_ros.core.errors import InputError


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
