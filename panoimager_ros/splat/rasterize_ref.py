"""Reference EWA Gaussian rasterizer in plain PyTorch (the test oracle).

Follows the classic 3DGS forward model (Kerbl et al. 2023):

1. ``Sigma = R S S^T R^T`` from the normalised quaternion and linear scales;
2. means to the camera, culled where ``z < near``; the EWA Jacobian is taken at
   ``(x, y)`` with ``x / z`` and ``y / z`` clamped to 1.3x the half-FoV (plus the
   principal point offset), ``Sigma' = J W Sigma W^T J^T + 0.3 I``;
3. a 3-sigma pixel radius bins every Gaussian into 16x16 tiles, each tile's list is
   sorted by camera z;
4. per pixel, front to back: ``a_i = min(0.99, o_i exp(-0.5 d^T Sigma'^-1 d))``,
   contributions with ``a_i < 1/255`` skipped, the walk stops before the first Gaussian
   that would bring the transmittance under 1e-4; ``w_i = a_i prod_{j<i} (1 - a_j)``.

Binning follows 3DGS (16x16 tiles hit by the 3-sigma rectangle); each tile is then split
into SUBTILE x SUBTILE blocks and a (block, Gaussian) pair is dropped when the Gaussian's
alpha is below 1/255 at every pixel of the block (an exact test), which changes nothing in
the image but cuts the work about in half (20k-Gaussian benchmark). Compositing is vectorised per chunk of
blocks: per-block lists are padded to the longest list in the chunk (blocks are grouped by list length to
keep padding small), the transmittance is ``exp(cumsum(log(1 - a)))`` and the backward is
written by hand (:class:`_CompositeFn`, checked against plain autograd in the tests). Chunks
hold at most ``CHUNK_ELEMS`` (block, pixel, Gaussian) triples, which bounds memory.
Pixel centres are at integer coordinates (same K convention as geometry/pinhole.py).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor

from panoimager_ros.splat.model import quat_wxyz_to_rotmat
from panoimager_ros.splat.render_types import DEPTH_EPS, RenderOutput

TILE = 16  # tile edge in pixels (binning)
SUBTILE = 8  # compositing block edge in pixels (divides TILE), see bin_tiles
EPS2D = 0.3  # low-pass dilation added to the 2D covariance (pixels^2)
ALPHA_MAX = 0.99  # per-Gaussian alpha clamp
ALPHA_MIN = 1.0 / 255.0  # contributions below are skipped
T_MIN = 1e-4  # early-stop transmittance
FRUSTUM_CLAMP = 1.3  # Jacobian clamp, in units of the half-FoV tangent
CHUNK_ELEMS = 1 << 22  # max (tile, pixel, Gaussian) triples per compositing chunk
USE_FUSED = True  # hand-written compositing backward (False: plain autograd, same maths)


@dataclass
class Projected:
    """Screen-space Gaussians of one view."""

    means2d: Tensor  # [N, 2] pixel coordinates (u, v)
    conics: Tensor  # [N, 3] inverse 2D covariance (a, b, c): [[a, b], [b, c]]
    depths: Tensor  # [N] camera z
    radii: Tensor  # [N] int64 pixel radius, 0 = culled
    visible: Tensor  # [N] bool


def covariance_3d(quats_wxyz: Tensor, scales: Tensor) -> Tensor:  # [N, 4], [N, 3] -> [N, 3, 3]
    """Sigma = R diag(s)^2 R^T."""
    m = quat_wxyz_to_rotmat(quats_wxyz) * scales[:, None, :]
    return m @ m.transpose(-1, -2)


def project_gaussians(
    means: Tensor,  # [N, 3] world
    quats_wxyz: Tensor,  # [N, 4]
    scales: Tensor,  # [N, 3]
    cam_from_world: Tensor,  # [4, 4]
    K: Tensor,  # [3, 3]
    width: int,
    height: int,
    near: float,
) -> Projected:
    """EWA projection: screen means, conics, depths, radii and the visibility mask."""
    rot, trans = cam_from_world[:3, :3], cam_from_world[:3, 3]
    p = means @ rot.T + trans
    z = p[:, 2]
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    in_front = z > near
    zs = torch.where(in_front, z, torch.ones_like(z))  # keep culled rows finite
    tan_x, tan_y = 0.5 * width / fx, 0.5 * height / fy
    lim_xp = (width - 0.5 - cx) / fx + (FRUSTUM_CLAMP - 1) * tan_x  # image border + 0.3 half-FoV
    lim_xn = (cx + 0.5) / fx + (FRUSTUM_CLAMP - 1) * tan_x
    lim_yp = (height - 0.5 - cy) / fy + (FRUSTUM_CLAMP - 1) * tan_y
    lim_yn = (cy + 0.5) / fy + (FRUSTUM_CLAMP - 1) * tan_y
    tx = zs * torch.minimum(torch.maximum(p[:, 0] / zs, -lim_xn), lim_xp)
    ty = zs * torch.minimum(torch.maximum(p[:, 1] / zs, -lim_yn), lim_yp)
    zero = torch.zeros_like(zs)
    jac = torch.stack([
        torch.stack([fx / zs, zero, -fx * tx / zs**2], -1),
        torch.stack([zero, fy / zs, -fy * ty / zs**2], -1),
    ], dim=1)  # [N, 2, 3]
    jw = jac @ rot
    cov2d = jw @ covariance_3d(quats_wxyz, scales) @ jw.transpose(-1, -2)
    a = cov2d[:, 0, 0] + EPS2D
    b = cov2d[:, 0, 1]
    c = cov2d[:, 1, 1] + EPS2D
    det = (a * c - b * b).clamp_min(1e-12)
    conics = torch.stack([c / det, -b / det, a / det], dim=-1)
    means2d = torch.stack([fx * p[:, 0] / zs + cx, fy * p[:, 1] / zs + cy], dim=-1)
    with torch.no_grad():
        mid = 0.5 * (a + c)
        lam = mid + torch.sqrt((mid * mid - det).clamp_min(0.1))
        radii = torch.ceil(3.0 * torch.sqrt(lam)).to(torch.int64)
        u, v = means2d[:, 0], means2d[:, 1]
        on_screen = (u + radii > -0.5) & (u - radii < width - 0.5) & (v + radii > -0.5) & (v - radii < height - 0.5)
        visible = in_front & on_screen & (det > 1e-12) & torch.isfinite(means2d).all(-1)
        radii = torch.where(visible, radii, torch.zeros_like(radii))
    return Projected(means2d, conics, z, radii, visible)


@dataclass
class Binning:
    """(block, Gaussian) pairs sorted by block, front to back inside a block."""

    block_of_pair: Tensor  # [M] int64 block id (row-major over blocks_y x blocks_x)
    gauss_of_pair: Tensor  # [M] int64 Gaussian id
    blocks_x: int
    blocks_y: int


def _block_form_minimum(proj: Projected, gid: Tensor, bx: Tensor, by: Tensor) -> Tensor:
    """[M] minimum of Gaussian gid's quadratic form (a dx^2 + 2 b dx dy + c dy^2) over block (bx, by)'s rectangle.

    0 when the mean is inside; else the minimum over the edges (a clamped 1-D minimisation each). For a
    positive definite form only the edges that face the mean can hold it (csrc/binning.cpp's block_hit
    says why); the others count as +inf.
    """
    mu, con = proj.means2d[gid], proj.conics[gid]
    a, b, c = con[:, 0], con[:, 1], con[:, 2]
    xa, ya = bx * SUBTILE - mu[:, 0], by * SUBTILE - mu[:, 1]
    xb, yb = xa + (SUBTILE - 1), ya + (SUBTILE - 1)

    def on_x_edge(dx: Tensor) -> Tensor:
        dy = torch.minimum(torch.maximum(-b * dx / c, ya), yb)
        return a * dx * dx + 2 * b * dx * dy + c * dy * dy

    def on_y_edge(dy: Tensor) -> Tensor:
        dx = torch.minimum(torch.maximum(-b * dy / a, xa), xb)
        return a * dx * dx + 2 * b * dx * dy + c * dy * dy

    pd = (a > 0) & (c > 0) & (a * c - b * b > 0)
    inf = torch.full_like(xa, math.inf)

    def edge(facing: Tensor, value: Tensor) -> Tensor:
        return torch.where(facing | ~pd, value, inf)

    q = torch.minimum(torch.minimum(edge(xa > 0, on_x_edge(xa)), edge(xb < 0, on_x_edge(xb))),
                      torch.minimum(edge(ya > 0, on_y_edge(ya)), edge(yb < 0, on_y_edge(yb))))
    inside = (xa <= 0) & (xb >= 0) & (ya <= 0) & (yb >= 0)
    return torch.where(inside, torch.zeros_like(q), q)


def _block_hits(proj: Projected, opacities: Tensor, gid: Tensor, bx: Tensor, by: Tensor) -> Tensor:
    """[M] bool: can Gaussian gid reach alpha >= 1/255 at any pixel centre of block (bx, by)?

    Exact: the form's minimum over the block rectangle (:func:`_block_form_minimum`); a small
    margin keeps it conservative.
    """
    q = _block_form_minimum(proj, gid, bx, by)
    return -0.5 * q >= torch.log(ALPHA_MIN / opacities[gid].clamp_min(1e-12)) - 1e-3


def bin_tiles(proj: Projected, opacities: Tensor, width: int, height: int) -> Binning:
    """3DGS tile binning (3-sigma rect -> 16x16 tiles), refined to SUBTILE blocks by exact alpha culling.

    A Gaussian is composited at pixel p iff p's 16x16 tile meets its 3-sigma rectangle and its
    alpha at p is >= 1/255 — the 3DGS rule; the block refinement only drops pairs whose alpha is
    below 1/255 on the whole block, so it does not change the image.
    """
    rep = TILE // SUBTILE
    tiles_x, tiles_y = math.ceil(width / TILE), math.ceil(height / TILE)
    blocks_x, blocks_y = tiles_x * rep, tiles_y * rep
    dev = proj.depths.device
    with torch.no_grad():
        ids = torch.nonzero(proj.visible).squeeze(1)
        ids = ids[torch.argsort(proj.depths[ids], stable=True)]  # front to back
        u, v, r = proj.means2d[ids, 0], proj.means2d[ids, 1], proj.radii[ids].to(proj.means2d.dtype)
        x0 = torch.floor((u - r + 0.5) / TILE).clamp(0, tiles_x).long() * rep
        x1 = (torch.floor((u + r + 0.5) / TILE) + 1).clamp(0, tiles_x).long() * rep
        y0 = torch.floor((v - r + 0.5) / TILE).clamp(0, tiles_y).long() * rep
        y1 = (torch.floor((v + r + 0.5) / TILE) + 1).clamp(0, tiles_y).long() * rep
        nx, ny = (x1 - x0).clamp_min(0), (y1 - y0).clamp_min(0)
        count = nx * ny
        gauss = torch.repeat_interleave(ids, count)
        start = torch.repeat_interleave(torch.cumsum(count, 0) - count, count)
        local = torch.arange(gauss.numel(), device=dev) - start
        nx_r = torch.repeat_interleave(nx, count).clamp_min(1)
        bx = torch.repeat_interleave(x0, count) + local % nx_r
        by = torch.repeat_interleave(y0, count) + local // nx_r
        hit = _block_hits(proj, opacities.detach(), gauss, bx, by)
        block, gauss = (by * blocks_x + bx)[hit], gauss[hit]
        order = torch.sort(block, stable=True).indices  # keeps the depth order inside a block
    return Binning(block[order], gauss[order], blocks_x, blocks_y)


def _block_pixels(blocks_x: int, blocks_y: int, like: Tensor) -> Tensor:
    """[blocks, SUBTILE^2, 2] pixel-centre coordinates (u, v) of every block."""
    r = torch.arange(SUBTILE, dtype=like.dtype, device=like.device)
    vv, uu = torch.meshgrid(r, r, indexing="ij")
    local = torch.stack([uu.reshape(-1), vv.reshape(-1)], -1)  # [P, 2]
    by, bx = torch.meshgrid(torch.arange(blocks_y, device=like.device), torch.arange(blocks_x, device=like.device),
                            indexing="ij")
    origin = torch.stack([bx.reshape(-1), by.reshape(-1)], -1).to(like.dtype) * SUBTILE  # [B, 2]
    return origin[:, None, :] + local[None]


def _composite_chunk_autograd(
    pix: Tensor,  # [T, P, 2]
    gid: Tensor,  # [T, K] Gaussian index per slot
    valid: Tensor,  # [T, K] bool
    proj: Projected,
    opacities: Tensor,  # [N]
    feats: Tensor,  # [N, F] colour + depth channels
) -> tuple[Tensor, Tensor]:
    """Plain-autograd compositing of one chunk (kept as the oracle of _CompositeFn's backward)."""
    m = proj.means2d[gid]  # [T, K, 2]
    con = proj.conics[gid]  # [T, K, 3]
    dx = pix[:, :, None, 0] - m[:, None, :, 0]  # [T, P, K]
    dy = pix[:, :, None, 1] - m[:, None, :, 1]
    power = -0.5 * (con[:, None, :, 0] * dx * dx + con[:, None, :, 2] * dy * dy) - con[:, None, :, 1] * dx * dy
    alpha = (opacities[gid][:, None, :] * torch.exp(power)).clamp(max=ALPHA_MAX)
    with torch.no_grad():
        keep = valid[:, None, :] & (power <= 0) & (alpha >= ALPHA_MIN)
    alpha = torch.where(keep, alpha, torch.zeros_like(alpha))
    log_t = torch.log1p(-alpha)
    cum = torch.cumsum(log_t, dim=-1)  # log of inclusive transmittance
    with torch.no_grad():
        include = cum >= math.log(T_MIN)  # a prefix: stop before T drops under T_MIN
    weights = alpha * torch.exp(cum - log_t) * include  # a_i T_i
    out = torch.bmm(weights, feats[gid])  # [T, P, F]
    return out, weights.sum(-1)


def _quadratic_coefficients(mu: Tensor, con: Tensor) -> Tensor:  # [T, K, 2], [T, K, 3] -> [T, 6, K]
    """power(x, y) = basis(x, y) . coef: basis (1, x, y, x^2, xy, y^2) in block-local pixel coords."""
    a, b, c = con.unbind(-1)
    mx, my = mu.unbind(-1)
    const = -0.5 * (a * mx * mx + 2.0 * b * mx * my + c * my * my)
    return torch.stack([const, a * mx + b * my, b * mx + c * my, -0.5 * a, -b, -0.5 * c], dim=1)


def _basis(like: Tensor) -> Tensor:
    """[P, 6] (1, x, y, x^2, xy, y^2) of the block pixels, centred on the block (|x|, |y| <= SUBTILE / 2)."""
    r = torch.arange(SUBTILE, dtype=like.dtype, device=like.device) - (SUBTILE - 1) / 2.0
    y, x = (t.reshape(-1) for t in torch.meshgrid(r, r, indexing="ij"))
    return torch.stack([torch.ones_like(x), x, y, x * x, x * y, y * y], dim=-1)


class _CompositeFn(torch.autograd.Function):
    """Front-to-back compositing of a chunk with a hand-written backward.

    The Gaussian exponent is one matmul, ``power = basis [P, 6] @ coef [T, 6, K]`` (see
    _quadratic_coefficients); the gradient of coef is again one matmul with the basis.
    Inputs: coef [T, 6, K], opac [T, K] (0 on padding), feats [T, K, F].
    With w_i = a_i T_i and g_i = dL/dw_i: dL/da_k = g_k T_k - sum_{i>k} g_i w_i / (1 - a_k).
    """

    @staticmethod
    def forward(ctx: Any, basis: Tensor, coef: Tensor, opac: Tensor, feats: Tensor) -> tuple[Tensor, Tensor]:
        power = torch.matmul(basis, coef).clamp_(max=0.0)  # [T, P, K]; > 0 only by rounding
        alpha = power.exp_().mul_(opac[:, None, :]).clamp_(max=ALPHA_MAX)
        alpha.masked_fill_(alpha < ALPHA_MIN, 0.0)
        log_t = torch.log1p(alpha.neg())
        cum = torch.cumsum(log_t, dim=-1)  # log inclusive transmittance
        alpha.mul_(cum >= math.log(T_MIN))  # past the early stop: no contribution (a prefix)
        t = cum.sub_(log_t).exp_()  # exclusive T; beyond the stop it is never used (alpha = 0 there)
        del log_t
        w = alpha * t
        ctx.save_for_backward(basis, opac, feats, alpha, t)
        return torch.bmm(w, feats), w.sum(-1)

    @staticmethod
    def backward(ctx: Any, g_out: Tensor, g_acc: Tensor) -> tuple[Tensor | None, ...]:
        basis, opac, feats, alpha, t = ctx.saved_tensors
        w = alpha * t
        g = torch.bmm(g_out, feats.transpose(1, 2)).add_(g_acc[..., None])  # dL/dw [T, P, K]
        g_feats = torch.bmm(w.transpose(1, 2), g_out)  # [T, K, F]
        gw = w.mul_(g)
        suffix = torch.cumsum(gw, dim=-1).neg_().add_(gw.sum(-1, keepdim=True))  # sum_{i>k} g_i w_i
        del gw, w
        gp = g.mul_(t).sub_(suffix.div_(1.0 - alpha))  # dL/da
        del suffix
        gp.mul_(alpha).mul_(alpha < ALPHA_MAX)  # dL/dpower (0 where clamped or skipped)
        g_coef = torch.matmul(basis.T, gp)  # [T, 6, K]
        g_opac = torch.where(opac > 0, gp.sum(1) / opac.clamp_min(1e-30), torch.zeros_like(opac))
        return None, g_coef, g_opac, g_feats


def _composite_chunk(
    origins: Tensor,  # [T, 2] pixel coords of each block's first pixel
    pix: Tensor,  # [T, P, 2] pixel coords (autograd path only)
    gid: Tensor,  # [T, K] Gaussian index per slot
    valid: Tensor,  # [T, K] bool
    proj: Projected,
    opacities: Tensor,  # [N]
    feats: Tensor,  # [N, F] colour + depth channels
) -> tuple[Tensor, Tensor]:
    """Front-to-back compositing of one chunk: (features [T, P, F], alpha [T, P])."""
    if not USE_FUSED:
        return _composite_chunk_autograd(pix, gid, valid, proj, opacities, feats)
    opac = torch.where(valid, opacities[gid], torch.zeros((), dtype=opacities.dtype, device=opacities.device))
    mu = proj.means2d[gid] - (origins + (SUBTILE - 1) / 2.0)[:, None, :]  # block-centred
    coef = _quadratic_coefficients(mu, proj.conics[gid])
    return _CompositeFn.apply(_basis(mu), coef, opac, feats[gid])


def _chunks(counts: Tensor, pixels: int) -> list[Tensor]:
    """Block groups (longest lists first) with at most CHUNK_ELEMS padded triples each."""
    order = torch.argsort(counts, descending=True)
    sorted_counts = counts[order].tolist()
    groups, start = [], 0
    while start < len(sorted_counts):
        k = max(sorted_counts[start], 1)
        n = max(1, CHUNK_ELEMS // (pixels * k))
        groups.append(order[start:start + n])
        start += n
    return groups


def composite(
    proj: Projected,
    opacities: Tensor,  # [N]
    feats: Tensor,  # [N, F]
    width: int,
    height: int,
) -> tuple[Tensor, Tensor]:
    """(features [H, W, F], alpha [H, W]) of all tiles."""
    bins = bin_tiles(proj, opacities, width, height)
    gauss_of = bins.gauss_of_pair
    n_blocks, p = bins.blocks_x * bins.blocks_y, SUBTILE * SUBTILE
    counts = torch.bincount(bins.block_of_pair, minlength=n_blocks)
    offsets = torch.cumsum(counts, 0) - counts
    pix_all = _block_pixels(bins.blocks_x, bins.blocks_y, proj.means2d)
    outs, alphas, order = [], [], []
    for blocks in _chunks(counts, p):
        k = max(int(counts[blocks].max()), 1)
        slot = torch.arange(k, device=counts.device)
        valid = slot[None] < counts[blocks][:, None]
        pos = (offsets[blocks][:, None] + slot[None]).clamp(max=max(gauss_of.numel() - 1, 0))
        gid = gauss_of[pos] if gauss_of.numel() else torch.zeros_like(pos)
        gid = torch.where(valid, gid, torch.zeros_like(gid))
        if gauss_of.numel() == 0:
            o = torch.zeros(len(blocks), p, feats.shape[1], dtype=feats.dtype, device=feats.device)
            a = torch.zeros(len(blocks), p, dtype=feats.dtype, device=feats.device)
        else:
            o, a = _composite_chunk(pix_all[blocks, 0], pix_all[blocks], gid, valid, proj, opacities, feats)
        outs.append(o)
        alphas.append(a)
        order.append(blocks)
    inv = torch.argsort(torch.cat(order))
    full = torch.cat([torch.cat(outs), torch.cat(alphas)[..., None]], -1)[inv]  # [n_blocks, P, F + 1]
    img = full.reshape(bins.blocks_y, bins.blocks_x, SUBTILE, SUBTILE, -1).permute(0, 2, 1, 3, 4)
    img = img.reshape(bins.blocks_y * SUBTILE, bins.blocks_x * SUBTILE, -1)[:height, :width]
    return img[..., :-1], img[..., -1]


CompositeFn = Callable[[Projected, Tensor, Tensor, int, int], tuple[Tensor, Tensor]]  # composite's signature
ProjectFn = Callable[[Tensor, Tensor, Tensor, Tensor, Tensor, int, int, float], Projected]  # project_gaussians'


@dataclass(frozen=True)
class Stages:
    """The two stages a backend plugs into :func:`render_projected`."""

    project: ProjectFn  # EWA projection (project_gaussians' signature)
    composite: CompositeFn  # binning + compositing (composite's signature)


def render_projected(
    stages: Stages,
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
    """Project and composite colour and depth with ``stages`` (this module's or the C++ ones),
    add the background and normalise the depth. Shared by the reference and the C++ backend.
    """
    proj = stages.project(means, quats_wxyz, scales, cam_from_world, K, width, height, near)
    if proj.means2d.requires_grad:
        proj.means2d.retain_grad()
    feats = torch.cat([colors, proj.depths[:, None]], dim=-1)
    acc, alpha = stages.composite(proj, opacities, feats, width, height)
    rgb, depth_accum = acc[..., :3], acc[..., 3]
    if background is not None:
        rgb = rgb + (1.0 - alpha)[..., None] * background
    depth = depth_accum / alpha.clamp_min(DEPTH_EPS)
    meta = {"means2d": proj.means2d, "radii": proj.radii, "visible": proj.visible, "depths": proj.depths,
            "conics": proj.conics, "width": width, "height": height}
    return RenderOutput(rgb=rgb, depth=depth, alpha=alpha, depth_accum=depth_accum, meta=meta)


def render_reference(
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
    """Render one view with the reference rasterizer (inputs already checked by rasterize.render)."""
    return render_projected(Stages(project_gaussians, composite), means, quats_wxyz, scales, opacities, colors,
                            cam_from_world, K, width, height, background, near)
