"""The C++/OpenMP rasterizer backend (``RasterBackend.CPP``), CPU only, float32 and float64.

Same forward model as :mod:`.rasterize_ref`, in three kernels: the EWA projection and its
hand-written backward (``csrc/projection.cpp``, one loop over Gaussians, gradients of means,
quaternions, scales and — when it requires grad — cam_from_world), the (block, Gaussian)
binning (``csrc/binning.cpp``) and the compositing — the per-pixel front-to-back walk and
its backward — in ``csrc/composite.cpp``, one OpenMP task per SUBTILE x SUBTILE block. All
run with torch's thread count (``torch.set_num_threads``). On CPUs with AVX2 and FMA the float32
walk of 3 or 4 features (the fit's renders) runs one block row per vector
(``csrc/composite_simd.cpp``): same model, rounding of about 1e-6 apart; the scalar walk is its
oracle and the path for everything else (:func:`set_simd_compositing`).

The backward walks each pixel back to front from its final transmittance ``T_N`` and its
stop position (both saved by the forward), recovering ``T_i = T_{i+1} / (1 - a_i)``:
``dL/da_i = T_i g_i - sum_{k>i} w_k g_k / (1 - a_i)`` with ``g_i = dL/dw_i``.

The kernel is compiled once by ``python -m panoimager_ros.splat.build_ext`` (the Makefile's
venv step), or on the installed node's first start into the user's cache (``cpp_ext.ensure_built``);
:func:`available` is False when no build of the current sources exists, and the rasterizer's AUTO then
uses the reference.
"""

from __future__ import annotations

import math
from types import ModuleType
from typing import Any

import torch
from torch import Tensor

from panoimager_ros.core.errors import BackendUnavailableError
from panoimager_ros.splat import build_ext
from panoimager_ros.splat.cpp_ext import load_extension
from panoimager_ros.splat.rasterize_ref import (
    ALPHA_MAX,
    ALPHA_MIN,
    EPS2D,
    FRUSTUM_CLAMP,
    SUBTILE,
    T_MIN,
    TILE,
    Binning,
    Projected,
    Stages,
    project_gaussians,
    render_projected,
)
from panoimager_ros.splat.render_types import RenderOutput


def available() -> bool:
    """True when the compiled kernel is built and loads."""
    return load_extension() is not None


def _kernel() -> ModuleType:
    ext = load_extension()
    if ext is None:
        raise BackendUnavailableError("cpp", f"no build at {build_ext.library_path()} or in {build_ext.cache_dir()}; "
                                             "run `python -m panoimager_ros.splat.build_ext`")
    return ext


def simd_compositing_supported() -> bool:
    """True when this CPU (and build) can run the AVX2 compositing walk."""
    return bool(_kernel().composite_simd_supported())


def set_simd_compositing(enabled: bool) -> bool:
    """Use the AVX2 compositing walk where it applies (the default), or force the scalar walk, its oracle.

    Applies to every later compositing call of this process; returns the previous setting.
    """
    return bool(_kernel().composite_simd(enabled))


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


class _ProjectCpp(torch.autograd.Function):
    """EWA projection (rasterize_ref.project_gaussians' maths) with its backward in C++.

    Outputs (means2d [N, 2], conics [N, 3], depths [N], radii [N] int64, visible [N] bool);
    radii and visible carry no gradient. The backward recomputes the per-Gaussian forward.
    """

    @staticmethod
    def forward(ctx: Any, means: Tensor, quats_wxyz: Tensor, scales: Tensor, cam_from_world: Tensor, K: Tensor,
                geom: tuple[int, int, float]) -> tuple[Tensor, ...]:
        width, height, near = geom
        args = [t.detach().contiguous() for t in (means, quats_wxyz, scales, cam_from_world, K)]
        m2d, con, depths, radii, visible = _kernel().project_forward(*args, width, height, near, EPS2D, FRUSTUM_CLAMP)
        ctx.save_for_backward(*args)
        ctx.geom = geom
        ctx.mark_non_differentiable(radii, visible)
        return m2d, con, depths, radii, visible

    @staticmethod
    def backward(ctx: Any, g_m2d: Tensor | None, g_con: Tensor | None, g_depth: Tensor | None,
                 *_: Tensor | None) -> tuple[Tensor | None, ...]:
        means, quats, scales, cam, K = ctx.saved_tensors
        width, height, near = ctx.geom
        n = means.shape[0]
        g_m2d = means.new_zeros(n, 2) if g_m2d is None else g_m2d.contiguous()
        g_con = means.new_zeros(n, 3) if g_con is None else g_con.contiguous()
        g_depth = means.new_zeros(n) if g_depth is None else g_depth.contiguous()
        cam_grad = bool(ctx.needs_input_grad[3])
        g_means, g_quats, g_scales, g_cam = _kernel().project_backward(
            means, quats, scales, cam, K, g_m2d, g_con, g_depth, width, height, near, EPS2D, FRUSTUM_CLAMP, cam_grad)
        return g_means, g_quats, g_scales, (g_cam if cam_grad else None), None, None


def project_gaussians_cpp(
    means: Tensor,  # [N, 3] world
    quats_wxyz: Tensor,  # [N, 4] (normalised inside, as the reference does)
    scales: Tensor,  # [N, 3] linear
    cam_from_world: Tensor,  # [4, 4]
    K: Tensor,  # [3, 3]
    width: int,
    height: int,
    near: float,
) -> Projected:
    """Drop-in for rasterize_ref.project_gaussians using the compiled kernel (same maths and gradients).

    A K that requires grad (never the case in the fit) goes to the PyTorch reference: the kernel
    has no intrinsics gradient.
    """
    if K.requires_grad:
        return project_gaussians(means, quats_wxyz, scales, cam_from_world, K, width, height, near)
    dtype = means.dtype
    m2d, con, depths, radii, visible = _ProjectCpp.apply(means, quats_wxyz.to(dtype), scales.to(dtype),
                                                         cam_from_world.to(dtype), K.to(dtype), (width, height, near))
    return Projected(m2d, con, depths, radii, visible)


def frustum_candidates_cpp(means: Tensor, scales: Tensor, cam_from_world: Tensor, K: Tensor, width: int,
                           height: int, near: float = 0.01) -> Tensor:  # means [N, 3], scales [N, 3] -> [N] bool
    """model.frustum_candidates in one C++ pass (a superset of the drawn Gaussians; that function is its oracle)."""
    def arg(t: Tensor) -> Tensor:
        return t.detach().to(means.dtype).contiguous()

    return _kernel().frustum_candidates(arg(means), arg(scales), arg(cam_from_world), arg(K), width, height, near,
                                        FRUSTUM_CLAMP, EPS2D)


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
        # front to back: rasterize_ref.bin_tiles' stable argsort of the visible depths, as one radix sort
        order = _kernel().depth_order(proj.visible.contiguous(), proj.depths.detach().contiguous())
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
    return render_projected(Stages(project_gaussians_cpp, composite_cpp), means, quats_wxyz, scales, opacities,
                            colors, cam_from_world, K, width, height, background, near)
