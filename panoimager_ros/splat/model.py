"""The 3D Gaussian set being optimised, and its initialisation from depth.

Storage (all leaf tensors with ``requires_grad``, float32, one row per Gaussian):

* ``means``           [N, 3] world positions (world frame of the ``cam_from_world`` poses);
* ``quats_wxyz``      [N, 4] rotations, scalar first, *unnormalised* (normalised on access);
* ``log_scales``      [N, 3] natural log of the per-axis standard deviations (world units);
* ``opacity_logits``  [N]    logit of the opacity in (0, 1);
* ``color_logits``    [N, 3] logit of the RGB colour in (0, 1) (stored as logits, not clamped raw
  values, so that every optimiser step keeps colours valid).

Use the activation accessors (``scales``, ``opacities``, ``colors``, ``quats_normalized``) to
render; they are differentiable.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, Protocol

import numpy as np
import torch
from scipy.spatial import cKDTree
from torch import Tensor

from panoimager_ros.core.errors import InputError
from panoimager_ros.geometry.pinhole import backproject
from panoimager_ros.geometry.se3 import camera_center, invert_pose, transform_points
from panoimager_ros.splat.optim import Adam

PARAM_NAMES = ("means", "quats_wxyz", "log_scales", "opacity_logits", "color_logits")
DEFAULT_SPHERE_RADIUS = 3.0  # metres (scene units) when no depth at all is known


class ViewLike(Protocol):
    """What initialisation reads from a training view (see ``views.TrainView``)."""

    image: Any  # (h, w, 3) float32 in [0, 1]
    cam_from_world: Any  # (4, 4)
    K: Any  # (3, 3)
    depth: Any  # (h, w) z-depth, 0 unknown, or None
    depth_conf: Any  # (h, w) in [0, 1] or None


def _logit(p: Tensor) -> Tensor:
    return torch.log(p) - torch.log1p(-p)


def quat_wxyz_to_rotmat(q: Tensor) -> Tensor:  # q: [N, 4] -> [N, 3, 3]
    """Unit-normalise and convert scalar-first quaternions to rotation matrices (differentiable)."""
    q = q / q.norm(dim=-1, keepdim=True).clamp(min=1e-12)
    w, x, y, z = q.unbind(-1)
    rows = [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
            2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
            2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]
    return torch.stack(rows, dim=-1).reshape(q.shape[:-1] + (3, 3))


def all_finite(tensors: Sequence[Tensor]) -> bool:
    """True when every element of every tensor is finite: one reduction over their sums (a sum
    holding NaN or Inf is not finite), and only when it fails, one check per tensor (a float32
    sum of finite values can overflow).
    """
    if not tensors:
        return True
    if bool(torch.isfinite(torch.stack([t.detach().sum().to(torch.float64) for t in tensors])).all()):
        return True
    return all(bool(torch.isfinite(t).all()) for t in tensors)


class _GatherRows(torch.autograd.Function):
    """Rows ``idx`` of several tensors; the backward copies each gradient into zeros (distinct rows)."""

    @staticmethod
    def forward(ctx: Any, idx: Tensor, *tensors: Tensor) -> tuple[Tensor, ...]:
        ctx.save_for_backward(idx)
        ctx.shapes = [t.shape for t in tensors]
        return tuple(t[idx] for t in tensors)

    @staticmethod
    def backward(ctx: Any, *grads: Tensor | None) -> tuple[Tensor | None, ...]:
        (idx,) = ctx.saved_tensors
        out = [None if g is None else g.new_zeros(shape).index_copy_(0, idx, g) for g, shape in zip(grads, ctx.shapes)]
        return (None, *out)


def gather_rows(idx: Tensor, *tensors: Tensor) -> tuple[Tensor, ...]:
    """``tuple(t[idx] for t in tensors)`` for distinct indices idx [M] (int64), with a backward that
    copies each gradient into its rows instead of torch's accumulating scatter (the same values, for
    distinct indices: a test checks it against ``t[idx]``); several times faster at the fit's sizes.
    """
    out: tuple[Tensor, ...] = _GatherRows.apply(idx, *tensors)
    return out


class GaussianModel:
    """A set of N anisotropic 3D Gaussians with colour (no view dependence)."""

    def __init__(self, means: Tensor, quats_wxyz: Tensor, log_scales: Tensor, opacity_logits: Tensor,
                 color_logits: Tensor, init_info: dict[str, Any] | None = None) -> None:
        n = means.shape[0]
        shapes = {"means": (means, (n, 3)), "quats_wxyz": (quats_wxyz, (n, 4)), "log_scales": (log_scales, (n, 3)),
                  "opacity_logits": (opacity_logits, (n,)), "color_logits": (color_logits, (n, 3))}
        for name, (t, shape) in shapes.items():
            if tuple(t.shape) != shape:
                raise InputError(f"GaussianModel.{name}", f"shape {shape}, got {tuple(t.shape)}")
        self.means = means.detach().float().clone().requires_grad_(True)  # [N, 3]
        self.quats_wxyz = quats_wxyz.detach().float().clone().requires_grad_(True)  # [N, 4]
        self.log_scales = log_scales.detach().float().clone().requires_grad_(True)  # [N, 3]
        self.opacity_logits = opacity_logits.detach().float().clone().requires_grad_(True)  # [N]
        self.color_logits = color_logits.detach().float().clone().requires_grad_(True)  # [N, 3]
        self.init_info: dict[str, Any] = dict(init_info or {})  # how the set was initialised

    # ------------------------------------------------------------ constructors
    @classmethod
    def from_activated(cls, means: Tensor, scales: Tensor, opacities: Tensor, colors: Tensor,
                       quats_wxyz: Tensor | None = None, init_info: dict[str, Any] | None = None
                       ) -> GaussianModel:
        """Build from activated values: scales [N,3] > 0, opacities [N] and colors [N,3] in (0, 1)."""
        n = means.shape[0]
        q = quats_wxyz if quats_wxyz is not None else torch.tensor([1.0, 0.0, 0.0, 0.0]).expand(n, 4)
        eps = 1e-4
        return cls(means, q, torch.log(scales.clamp(min=1e-8)), _logit(opacities.clamp(eps, 1 - eps)),
                   _logit(colors.clamp(0.01, 0.99)), init_info)

    @classmethod
    def init_from_views(cls, views: Sequence[ViewLike], budget: int, seed: int = 0, opacity: float = 0.3,
                        conf_threshold: float = 0.5, normal_ratio: float = 1.0,
                        fill_holes: bool = False, fallback: Any | None = None,
                        walls: Any | None = None) -> GaussianModel:
        """Back-project the confident depth of the captured views into at most `budget` Gaussians.

        Pixels with depth > 0 and confidence >= conf_threshold (all depth > 0 when a view has no
        confidence) are lifted with ``K`` and ``world_from_cam``; a random subset of `budget` is
        kept; colours are the pixels'; scales are the mean distance to the 3 nearest neighbours.
        With ``normal_ratio`` < 1 each Gaussian is a disc: its local z axis is the normal of its
        neighbourhood (:func:`surface_frames`) and its scale along it is ``normal_ratio`` times the
        in-plane scale; 1 keeps isotropic spheres (3DGS). With ``fill_holes`` the pixels without
        confident depth are lifted too, at depth inpainted from the confident ones (views with at
        least ``FILL_MIN_FRACTION`` confident pixels), so that regions the prior could not measure
        start covered rather than empty (``init_info["n_filled"]`` candidates).
        With ``fallback`` (an enabled :class:`.init_fallback.InitFallback`) every other pixel gets a
        Gaussian at a fallback depth (:func:`.init_fallback.fallback_points`); they receive at least
        ``fallback.share`` of the budget when they need it (``init_info["fallback"]`` counts them by kind);
        ``walls`` (:class:`panoimager_ros.prior.layout_walls.WallFacets`) replace its wall cylinder where given.
        Without any confident depth, Gaussians are put on a sphere (``init_info["init"] == "sphere"``).
        """
        if not 0.0 < normal_ratio <= 1.0:
            raise InputError("normal_ratio", f"a thickness ratio in (0, 1], got {normal_ratio}")
        if budget < 1:
            raise InputError("budget", f"at least 1 Gaussian, got {budget}")
        rng = np.random.default_rng(seed)
        captured = [v for v in views if not getattr(v, "synthetic", False)] or list(views)
        pts, cols, n_filled = _lift_confident(captured, conf_threshold, fill_holes)
        if len(pts) == 0:
            return cls._sphere_init(captured, budget, rng, opacity)
        n_candidates = len(pts)
        pts, cols, fb_info = _with_fallback(captured, pts, cols, budget, conf_threshold, fallback, rng, walls)
        if len(pts) > budget:
            idx = rng.choice(len(pts), size=budget, replace=False)
            pts, cols = pts[idx], cols[idx]
        scales = np.repeat(_knn_spacing(pts)[:, None], 3, axis=1)
        info = {"init": "depth", "n_candidates": int(n_candidates), "n_init": int(len(pts)),
                "n_filled": n_filled, "normal_ratio": float(normal_ratio), **fb_info}
        quats = None
        if normal_ratio < 1.0:
            scales[:, 2] *= normal_ratio
            quats = rotmat_to_quat_wxyz(torch.from_numpy(surface_frames(pts))).float()
        return cls.from_activated(torch.from_numpy(pts).float(), torch.from_numpy(scales).float(),
                                  torch.full((len(pts),), opacity), torch.from_numpy(cols).float(),
                                  quats_wxyz=quats, init_info=info)

    @classmethod
    def _sphere_init(cls, views: Sequence[ViewLike], budget: int, rng: np.random.Generator,
                     opacity: float) -> GaussianModel:
        """Gaussians on a Fibonacci sphere around the mean camera centre at the median known depth."""
        depths = [np.asarray(v.depth, np.float64) for v in views if v.depth is not None]
        known = np.concatenate([d[d > 0].ravel() for d in depths]) if depths else np.zeros(0)
        radius = float(np.median(known)) if known.size else DEFAULT_SPHERE_RADIUS
        centre = np.mean([camera_center(np.asarray(v.cam_from_world, np.float64)) for v in views], axis=0) \
            if views else np.zeros(3)
        i = np.arange(budget) + 0.5
        polar = np.arccos(1.0 - 2.0 * i / budget)
        azim = math.pi * (1.0 + 5.0 ** 0.5) * i
        dirs = np.stack([np.sin(polar) * np.cos(azim), np.sin(polar) * np.sin(azim), np.cos(polar)], axis=1)
        pts = centre + radius * dirs
        spacing = radius * math.sqrt(4.0 * math.pi / budget)
        mean_col = np.mean([np.asarray(v.image, np.float64).reshape(-1, 3).mean(0) for v in views], axis=0) \
            if views else np.full(3, 0.5)
        cols = np.clip(mean_col + rng.normal(0.0, 0.02, size=(budget, 3)), 0.0, 1.0)
        info = {"init": "sphere", "sphere_radius": radius, "n_init": budget}
        return cls.from_activated(torch.from_numpy(pts).float(), torch.full((budget, 3), spacing),
                                  torch.full((budget,), opacity), torch.from_numpy(cols).float(), init_info=info)

    # ------------------------------------------------------------ accessors
    @property
    def num_gaussians(self) -> int:
        """Number of Gaussians."""
        return int(self.means.shape[0])

    @property
    def scales(self) -> Tensor:  # [N, 3] linear, positive
        """Linear scales, exp(log_scales)."""
        return torch.exp(self.log_scales)

    @property
    def opacities(self) -> Tensor:  # [N] in (0, 1)
        """Opacities, sigmoid(opacity_logits)."""
        return torch.sigmoid(self.opacity_logits)

    @property
    def colors(self) -> Tensor:  # [N, 3] in (0, 1)
        """Colours, sigmoid(color_logits)."""
        return torch.sigmoid(self.color_logits)

    @property
    def quats_normalized(self) -> Tensor:  # [N, 4] unit, scalar first
        """Unit quaternions (w, x, y, z)."""
        return self.quats_wxyz / self.quats_wxyz.norm(dim=-1, keepdim=True).clamp(min=1e-12)

    def activated(self, idx: Tensor | None = None) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
        """(means, unit quats, scales, opacities, colours) of the Gaussians ``idx`` [M] (None: all).

        The raw parameters are gathered first and activated after, so a subset costs its own size
        (each activation is per Gaussian, so the values are those of the full activations, gathered).
        """
        if idx is None:
            return self.means, self.quats_normalized, self.scales, self.opacities, self.colors
        means, q, log_s, logit_o, logit_c = gather_rows(idx, self.means, self.quats_wxyz, self.log_scales,
                                                       self.opacity_logits, self.color_logits)  # [M, ...]
        return (means, q / q.norm(dim=-1, keepdim=True).clamp(min=1e-12), torch.exp(log_s), torch.sigmoid(logit_o),
                torch.sigmoid(logit_c))

    def named_params(self) -> dict[str, Tensor]:
        """The five leaf tensors by name, in PARAM_NAMES order."""
        return {n: getattr(self, n) for n in PARAM_NAMES}

    def all_finite(self) -> bool:
        """True when every parameter is finite."""
        return all_finite(list(self.named_params().values()))

    def snapshot(self) -> dict[str, Tensor]:
        """Detached copies of the parameters (to restore after a bad step)."""
        return {n: p.detach().clone() for n, p in self.named_params().items()}

    def restore(self, snap: dict[str, Tensor]) -> None:
        """Copy a snapshot back in place (shapes must match)."""
        with torch.no_grad():
            for n, p in self.named_params().items():
                p.copy_(snap[n])

    def detached(self) -> GaussianModel:
        """An independent copy (new leaf tensors)."""
        return GaussianModel(self.means, self.quats_wxyz, self.log_scales, self.opacity_logits, self.color_logits,
                             self.init_info)


def make_optimizer(model: GaussianModel, lrs: dict[str, float]) -> Adam:
    """Adam with one named param group per model parameter (the layout densify.py relies on).

    :class:`.optim.Adam` (torch's per-tensor update without building a torch.optim optimizer, which
    costs a ~1 s import), BENCHMARKS §7.1.
    """
    missing = [n for n in PARAM_NAMES if n not in lrs]
    if missing:
        raise InputError("lrs", f"a learning rate for each of {PARAM_NAMES}, missing {missing}")
    groups = [{"params": [getattr(model, n)], "lr": float(lrs[n]), "name": n} for n in PARAM_NAMES]
    return Adam(groups, eps=1e-15)


def _with_fallback(views: Sequence[ViewLike], pts: np.ndarray, cols: np.ndarray, budget: int, conf_threshold: float,
                   fallback: Any | None, rng: np.random.Generator,
                   walls: Any | None = None) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    """The confident candidates (M, 3) subsampled plus fallback points for every other direction, within budget.

    Fallback points get the budget in proportion to their pixels (the density of the confident ones),
    at most ``fallback.share`` of it, or more when the confident ones are fewer than the rest.
    """
    if fallback is None or not fallback.enabled:
        return pts, cols, {}
    from panoimager_ros.splat.init_fallback import fallback_points, kind_counts

    fpts, fcols, kinds = fallback_points(views, conf_threshold, fallback, rng, walls)
    natural = len(fpts) / max(len(fpts) + len(pts), 1)  # their share of the pixels: uniform density
    n_fb = min(len(fpts), max(int(min(fallback.share, natural) * budget), budget - len(pts)))
    n_conf = min(len(pts), budget - n_fb)
    ci = rng.choice(len(pts), size=n_conf, replace=False) if n_conf < len(pts) else np.arange(len(pts))
    fi = rng.choice(len(fpts), size=n_fb, replace=False) if n_fb < len(fpts) else np.arange(len(fpts))
    info = {"fallback_candidates": kind_counts(kinds), "fallback": kind_counts(kinds[fi]), "n_confident": int(n_conf)}
    return np.concatenate([pts[ci], fpts[fi]]), np.concatenate([cols[ci], fcols[fi]]), info


FILL_MIN_FRACTION = 0.25  # a view's holes are filled only when at least this fraction of it has confident depth


def _fill_depth_holes(depth: np.ndarray, ok: np.ndarray) -> np.ndarray:  # (h, w), (h, w) bool -> (h, w)
    """Depth inpainted (Telea) from the confident pixels into the others; 0 where that fails."""
    import cv2

    filled = cv2.inpaint(np.where(ok, depth, 0.0).astype(np.float32), (~ok).astype(np.uint8), 3, cv2.INPAINT_TELEA)
    filled = np.where(ok, depth, filled.astype(np.float64))
    return np.where(np.isfinite(filled) & (filled > 0), filled, 0.0)


def _lift_confident(views: Sequence[ViewLike], conf_threshold: float,
                    fill_holes: bool = False) -> tuple[np.ndarray, np.ndarray, int]:
    """World points (M, 3), colours (M, 3) of the confident depth pixels of all views, and how many
    of them were filled. With fill_holes, a view with at least FILL_MIN_FRACTION confident pixels
    also lifts its other pixels at depth inpainted from the confident ones.
    """
    pts, cols, n_filled = [], [], 0
    for i, v in enumerate(views):
        if v.depth is None:
            continue
        depth = np.asarray(v.depth, np.float64)
        image = np.asarray(v.image, np.float64)
        if image.shape[:2] != depth.shape:
            raise InputError(f"view {i} depth", f"shape {image.shape[:2]} like its image, got {depth.shape}")
        ok = np.isfinite(depth) & (depth > 0)
        if v.depth_conf is not None:
            ok &= np.asarray(v.depth_conf, np.float64) >= conf_threshold
        if not ok.any():
            continue
        if fill_holes and not ok.all() and ok.mean() >= FILL_MIN_FRACTION:
            depth = _fill_depth_holes(depth, ok)
            n_filled += int(((depth > 0) & ~ok).sum())
            ok = depth > 0
        cam_pts = backproject(np.where(ok, depth, 0.0), np.asarray(v.K, np.float64))[ok]
        pts.append(transform_points(invert_pose(np.asarray(v.cam_from_world, np.float64)), cam_pts))
        cols.append(image[ok])
    if not pts:
        return np.zeros((0, 3)), np.zeros((0, 3)), 0
    return np.concatenate(pts), np.clip(np.concatenate(cols), 0.0, 1.0), n_filled


def surface_frames(pts: np.ndarray, k: int = 10) -> np.ndarray:  # pts (M, 3) -> (M, 3, 3)
    """Right-handed local frames whose third column is the normal of each point's neighbourhood.

    The normal is the eigenvector of the smallest eigenvalue of the covariance of the point and its
    k - 1 nearest neighbours (PCA); columns 1 and 2 are the largest and middle eigenvectors. The
    normal's sign is arbitrary (a Gaussian is symmetric). Fewer than 3 points: identity frames.
    """
    m = len(pts)
    if m < 3:
        return np.repeat(np.eye(3)[None], m, axis=0)
    _, idx = cKDTree(pts).query(pts, k=min(k, m))
    nb = pts[idx] - pts[idx].mean(axis=1, keepdims=True)  # (M, k, 3)
    _, vecs = np.linalg.eigh(np.einsum("mki,mkj->mij", nb, nb))  # eigenvalues ascending
    frames = vecs[:, :, ::-1].copy()  # columns: largest, middle, smallest (= normal)
    flip = np.linalg.det(frames) < 0
    frames[flip, :, 0] *= -1.0
    return frames


def rotmat_to_quat_wxyz(r: Tensor) -> Tensor:  # r [..., 3, 3] rotations -> [..., 4] unit, w >= 0
    """Rotation matrices to quaternions (w, x, y, z), the inverse of :func:`quat_wxyz_to_rotmat`.

    Shepperd's method: the largest of 4w², 4x², 4y², 4z² picks the numerically safe branch.
    """
    m = r.to(torch.float64)
    tr = m[..., 0, 0] + m[..., 1, 1] + m[..., 2, 2]
    cand = torch.stack([
        torch.stack([1 + tr, m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0],
                     m[..., 1, 0] - m[..., 0, 1]], -1),
        torch.stack([m[..., 2, 1] - m[..., 1, 2], 1 + 2 * m[..., 0, 0] - tr, m[..., 0, 1] + m[..., 1, 0],
                     m[..., 0, 2] + m[..., 2, 0]], -1),
        torch.stack([m[..., 0, 2] - m[..., 2, 0], m[..., 0, 1] + m[..., 1, 0], 1 + 2 * m[..., 1, 1] - tr,
                     m[..., 1, 2] + m[..., 2, 1]], -1),
        torch.stack([m[..., 1, 0] - m[..., 0, 1], m[..., 0, 2] + m[..., 2, 0], m[..., 1, 2] + m[..., 2, 1],
                     1 + 2 * m[..., 2, 2] - tr], -1),
    ], -2)  # [..., 4 branches, 4]; branch i is 4 q_i q
    diag = torch.stack([1 + tr, 1 + 2 * m[..., 0, 0] - tr, 1 + 2 * m[..., 1, 1] - tr, 1 + 2 * m[..., 2, 2] - tr], -1)
    best = diag.argmax(-1)
    q = torch.take_along_dim(cand, best[..., None, None].expand(*best.shape, 1, 4), dim=-2)[..., 0, :]
    q = q / q.norm(dim=-1, keepdim=True)
    return torch.where(q[..., :1] < 0, -q, q).to(r.dtype)


def _knn_spacing(pts: np.ndarray, k: int = 3) -> np.ndarray:  # pts (M, 3) -> (M,)
    """Mean distance of each point to its k nearest neighbours (floored to stay positive)."""
    if len(pts) <= 1:
        return np.full(len(pts), 0.01)
    kk = min(k, len(pts) - 1)
    dist, _ = cKDTree(pts).query(pts, k=kk + 1)
    spacing = dist[:, 1:].mean(axis=1)
    floor = max(float(np.median(spacing)) * 0.1, 1e-6)
    return np.maximum(spacing, floor)


FRUSTUM_CLAMP = 1.3  # the reference rasterizer's Jacobian clamp (units of the half-FoV tangent)
EPS2D = 0.3  # its low-pass dilation of the 2D covariance (pixels^2)


@torch.no_grad()
def frustum_candidates(means: Tensor, scales: Tensor, cam_from_world: Tensor, K: Tensor, width: int,
                       height: int, near: float = 0.01) -> Tensor:  # means [N, 3], scales [N, 3] -> [N] bool
    """A superset of the Gaussians the reference rasterizer draws in a view (rendering only these is exact).

    The rasterizer keeps a Gaussian when its mean is in front (z > near) and its 3-sigma screen
    radius reaches the image. The radius is bounded here by the Frobenius norm of the (clamped)
    EWA Jacobian times the largest scale, which is never smaller than the true radius.
    """
    p = means @ cam_from_world[:3, :3].T + cam_from_world[:3, 3]
    z = p[:, 2]
    in_front = z > near
    zs = torch.where(in_front, z, torch.ones_like(z))
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    lim_x = FRUSTUM_CLAMP * torch.maximum(cx + 0.5, width - 0.5 - cx) / fx
    lim_y = FRUSTUM_CLAMP * torch.maximum(cy + 0.5, height - 0.5 - cy) / fy
    tx = torch.minimum((p[:, 0] / zs).abs(), lim_x)
    ty = torch.minimum((p[:, 1] / zs).abs(), lim_y)
    jac_f2 = (fx / zs) ** 2 * (1 + tx * tx) + (fy / zs) ** 2 * (1 + ty * ty)
    radius = 3.0 * torch.sqrt(jac_f2 * scales.max(dim=1).values ** 2 + EPS2D) + 2.0
    u, v = fx * p[:, 0] / zs + cx, fy * p[:, 1] / zs + cy
    on_screen = (u + radius > -0.5) & (u - radius < width - 0.5) & (v + radius > -0.5) & (v - radius < height - 0.5)
    return in_front & (on_screen | ~torch.isfinite(u) | ~torch.isfinite(v))


def model_arrays(model: GaussianModel) -> dict[str, np.ndarray]:
    """Detached numpy copies of a GaussianModel's parameters."""
    with torch.no_grad():
        return {
            "means": model.means.detach().cpu().numpy(),
            "quats_wxyz": model.quats_normalized.detach().cpu().numpy(),
            "log_scales": model.log_scales.detach().cpu().numpy(),
            "opacity_logits": model.opacity_logits.detach().cpu().numpy(),
            "colors": model.colors.detach().cpu().numpy(),
        }
