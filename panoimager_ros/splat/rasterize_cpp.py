"""The C++/OpenMP rasterizer backend (``RasterBackend.CPP``), CPU only, float32 and float64.

Same forward model as :mod:`.rasterize_ref` (it reuses the reference's projection and
binning): the EWA projection and the (block, Gaussian) binning stay in PyTorch, where
autograd carries the gradients of means, quaternions and scales; the compositing — the
per-pixel front-to-back walk and its backward — runs in ``csrc/composite.cpp``, one OpenMP
task per SUBTILE x SUBTILE block, with torch's thread count (``torch.set_num_threads``).

The backward walks each pixel back to front from its final transmittance ``T_N`` and its
stop position (both saved by the forward), recovering ``T_i = T_{i+1} / (1 - a_i)``:
``dL/da_i = T_i g_i - sum_{k>i} w_k g_k / (1 - a_i)`` with ``g_i = dL/dw_i``.

The kernel is compiled once by ``python -m panoimager_ros.splat.build_ext`` (the Makefile's
venv step); :func:`available` is False when no build of the current sources exists, and the
rasterizer's AUTO then uses the reference.
"""

from __future__ import annotations

import functools
import importlib.util
import math
from types import ModuleType
from typing import Any

import torch
from torch import Tensor

from panoimager_ros.core.errors import BackendUnavailableError
from panoimager_ros.splat import build_ext
from panoimager_ros.splat.rasterize import RenderOutput
from panoimager_ros.splat.rasterize_ref import (
    ALPHA_MAX,
    ALPHA_MIN,
    SUBTILE,
    T_MIN,
    TILE,
    Binning,
    Projected,
    render_projected,
)


@functools.lru_cache(maxsize=1)
def load_extension() -> ModuleType | None:
    """The built kernel of the current sources, or None (never compiles: see build_ext)."""
    path = build_ext.library_path()
    if not path.is_file():
        return None
    try:
        spec = importlib.util.spec_from_file_location(build_ext.extension_name(), path)
        if spec is None or spec.loader is None:
            return None
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
    except (ImportError, OSError):
        return None
    return module


def available() -> bool:
    """True when the compiled kernel is built and loads."""
    return load_extension() is not None


def _kernel() -> ModuleType:
    ext = load_extension()
    if ext is None:
        raise BackendUnavailableError("cpp", f"no build at {build_ext.library_path()}; "
                                             "run `python -m panoimager_ros.splat.build_ext`")
    return ext


class _CompositeCpp(torch.autograd.Function):
    """Compositing of all blocks: (features [H, W, F], alpha [H, W]); backward in C++."""

    @staticmethod
    def forward(ctx: Any, means2d: Tensor, conics: Tensor, opac: Tensor, feats: Tensor,
                offsets: Tensor, ids: Tensor, geom: tuple[int, int, int]) -> tuple[Tensor, Tensor]:
        width, height, blocks_x = geom
        args = [t.detach().contiguous() for t in (means2d, conics, opac, feats)]
        out, alpha, t_final, last = _kernel().composite_forward(
            *args, offsets, ids, width, height, blocks_x, SUBTILE, ALPHA_MAX, ALPHA_MIN, T_MIN)
        ctx.save_for_backward(*args, offsets, ids, t_final, last)
        ctx.geom = geom
        return out, alpha

    @staticmethod
    def backward(ctx: Any, g_out: Tensor | None, g_alpha: Tensor | None) -> tuple[Tensor | None, ...]:
        m2d, con, opac, feats, offsets, ids, t_final, last = ctx.saved_tensors
        width, height, blocks_x = ctx.geom
        g_out = torch.zeros_like(t_final)[..., None].expand(-1, -1, feats.shape[1]) if g_out is None else g_out
        g_alpha = torch.zeros_like(t_final) if g_alpha is None else g_alpha
        g_m, g_c, g_o, g_f = _kernel().composite_backward(
            m2d, con, opac, feats, offsets, ids, t_final, last, g_out.contiguous(), g_alpha.contiguous(),
            width, height, blocks_x, SUBTILE, ALPHA_MAX, ALPHA_MIN, T_MIN)
        return g_m, g_c, g_o, g_f, None, None, None


def block_lists(bins: Binning) -> tuple[Tensor, Tensor]:  # -> offsets [B + 1], ids [M]
    """CSR form of a reference binning: block b's Gaussians, front to back, are ids[offsets[b]:offsets[b + 1]]."""
    n_blocks = bins.blocks_x * bins.blocks_y
    counts = torch.bincount(bins.block_of_pair, minlength=n_blocks)
    offsets = torch.zeros(n_blocks + 1, dtype=torch.int64)
    offsets[1:] = torch.cumsum(counts, 0)
    return offsets, bins.gauss_of_pair.contiguous()


def bin_blocks(proj: Projected, opacities: Tensor, width: int, height: int) -> tuple[Tensor, Tensor, int]:
    """The reference binning (rasterize_ref.bin_tiles) in C++: (offsets [B + 1], ids [M], blocks_x)."""
    with torch.no_grad():
        ids = torch.nonzero(proj.visible).squeeze(1)
        order = ids[torch.argsort(proj.depths[ids], stable=True)].contiguous()  # front to back
        offsets, gauss = _kernel().bin_blocks(proj.means2d.detach().contiguous(), proj.conics.detach().contiguous(),
                                              opacities.detach().contiguous(), proj.radii.contiguous(), order,
                                              width, height, TILE, SUBTILE, ALPHA_MIN)
    return offsets, gauss, math.ceil(width / TILE) * (TILE // SUBTILE)


def composite_cpp(
    proj: Projected,
    opacities: Tensor,  # [N]
    feats: Tensor,  # [N, F]
    width: int,
    height: int,
) -> tuple[Tensor, Tensor]:  # -> features [H, W, F], alpha [H, W]
    """Drop-in for rasterize_ref.composite using the compiled kernels."""
    offsets, ids, blocks_x = bin_blocks(proj, opacities, width, height)
    return _CompositeCpp.apply(proj.means2d, proj.conics, opacities, feats, offsets, ids, (width, height, blocks_x))


def render_cpp(
    means: Tensor,  # [N, 3]
    quats_wxyz: Tensor,  # [N, 4]
    scales: Tensor,  # [N, 3]
    opacities: Tensor,  # [N]
    colors: Tensor,  # [N, 3]
    cam_from_world: Tensor,  # [4, 4]
    K: Tensor,  # [3, 3]
    width: int,
    height: int,
    background: Tensor | None = None,  # [3]
    near: float = 0.01,
) -> RenderOutput:
    """Render one view with the C++ kernel (inputs already checked by rasterize.render)."""
    if means.device.type != "cpu":
        raise BackendUnavailableError("cpp", f"the C++ rasterizer runs on CPU tensors, got {means.device}")
    _kernel()
    return render_projected(composite_cpp, means, quats_wxyz, scales, opacities, colors, cam_from_world, K,
                            width, height, background, near)
