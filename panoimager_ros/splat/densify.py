"""Adaptive density control of the Gaussian set (clone, split, prune, opacity reset).

The schedule is owned here, not borrowed from a library strategy. One reason:
gsplat 1.5.3's ``DefaultStrategy`` has an opacity-reset regression that makes
the Gaussian count run away (gsplat issue #797, fixed by PR #776), and older
versions reset opacity right after step 0 (PR #735). Here the reset fires only
at ``step > 0`` with ``step % opacity_reset_interval == 0`` and sets each
opacity to ``min(current, reset_value)``, so it can never *raise* an opacity.

Use around ``loss.backward()``::

    policy.step_pre_backward(meta)                 # keeps meta["means2d"].grad
    loss.backward()
    policy.step_post_backward(model, optimizer, state, meta, step)
    optimizer.step()

The optimizer's param groups must each hold one model parameter and carry its
name in ``group["name"]`` (see :func:`panoimager_ros.splat.model.make_optimizer`);
Adam moments (``exp_avg``, ``exp_avg_sq``) are extended / pruned with the rows.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import torch
from torch import Tensor

from panoimager_ros.core.errors import ConfigError, InputError
from panoimager_ros.splat.model import GaussianModel, quat_wxyz_to_rotmat
from panoimager_ros.splat.optim import OptimizerLike


@dataclass
class DensifyPolicy:
    """When and how the Gaussian set grows and shrinks."""

    enabled: bool = True  # master switch; False leaves the set unchanged
    start_iter: int = 100  # first step at which clone / split / prune may fire (the default preset; quality 500)
    stop_iter: int = 15_000  # no clone / split after this step (pruning by opacity also stops)
    interval: int = 100  # densify every `interval` steps inside [start_iter, stop_iter]
    grad_threshold: float = 0.0002  # mean NDC-space |d loss / d means2d| that triggers clone / split
    percent_dense: float = 0.01  # Gaussians with max scale > percent_dense * extent are split, smaller are cloned
    split_factor: float = 1.6  # children of a split get scales / split_factor
    prune_opacity: float = 0.005  # prune Gaussians whose opacity falls below this
    max_screen_size: float = 20.0  # prune Gaussians whose screen radius (px) exceeded this, after the first reset
    max_world_scale: float = 0.1  # prune Gaussians whose max scale > max_world_scale * extent
    opacity_reset_interval: int = 3000  # every this many steps (> 0) set opacity = min(opacity, reset_value); 0 = never
    reset_value: float = 0.01  # opacity after a reset (as a cap)
    max_gaussians: int = 300_000  # hard cap on the set size; growth beyond it is cut (largest gradients kept)

    def __post_init__(self) -> None:  # validated on construction (and by config_tree.revalidate)
        self.validate()

    def validate(self) -> None:
        """Raise ConfigError naming the first bad field."""
        ints = {"start_iter": self.start_iter, "stop_iter": self.stop_iter, "interval": self.interval,
                "opacity_reset_interval": self.opacity_reset_interval, "max_gaussians": self.max_gaussians}
        for key, val in ints.items():
            if val < 0:
                raise ConfigError(f"densify.{key}", f"must be >= 0, got {val}")
        if self.interval == 0:
            raise ConfigError("densify.interval", "must be >= 1")
        if self.max_gaussians < 1:
            raise ConfigError("densify.max_gaussians", f"must be >= 1, got {self.max_gaussians}")
        for key in ("grad_threshold", "percent_dense", "max_screen_size", "max_world_scale"):
            if not getattr(self, key) > 0:
                raise ConfigError(f"densify.{key}", f"must be > 0, got {getattr(self, key)}")
        if self.split_factor <= 1.0:
            raise ConfigError("densify.split_factor", f"must be > 1, got {self.split_factor}")
        for key in ("prune_opacity", "reset_value"):
            if not 0.0 <= getattr(self, key) < 1.0:
                raise ConfigError(f"densify.{key}", f"must lie in [0, 1), got {getattr(self, key)}")

    # ------------------------------------------------------------ hooks
    def step_pre_backward(self, render_meta: dict[str, Any]) -> None:
        """Ask autograd to keep the gradient of the screen-space means (``meta["means2d"]``)."""
        m2d = render_meta.get("means2d")
        if self.enabled and isinstance(m2d, Tensor) and m2d.requires_grad:
            m2d.retain_grad()

    def step_post_backward(self, model: GaussianModel, optimizer: OptimizerLike, state: DensifyState,
                           render_meta: dict[str, Any], step: int, image_hw: tuple[int, int] | None = None,
                           extra_metas: Sequence[dict[str, Any]] = ()) -> dict[str, int]:
        """Accumulate statistics, then clone / split / prune / reset when the schedule says so.

        Args:
            image_hw: (H, W) of the render, to convert pixel gradients to NDC; read from
                ``render_meta["height"]`` / ``["width"]`` when omitted.
            extra_metas: the metas of the step's other rendered views (``splat.views_per_step`` > 1),
                accumulated before ``render_meta``.

        Returns:
            counts of what fired this step: {"cloned", "split", "pruned", "reset"}.
        """
        fired = {"cloned": 0, "split": 0, "pruned": 0, "reset": 0}
        if not self.enabled:
            return fired
        if step <= self.stop_iter:
            for meta in (*extra_metas, render_meta):
                accumulate(state, meta, model.num_gaussians, image_hw)
        if self.start_iter <= step <= self.stop_iter and step % self.interval == 0 and step > 0:
            fired.update(self.densify_and_prune(model, optimizer, state, step))
        if self.opacity_reset_interval > 0 and step > 0 and step % self.opacity_reset_interval == 0 \
                and step <= self.stop_iter:
            reset_opacity(model, optimizer, self.reset_value)
            state.last_reset_step = step
            fired["reset"] = 1
        return fired

    def densify_and_prune(self, model: GaussianModel, optimizer: OptimizerLike, state: DensifyState,
                          step: int) -> dict[str, int]:
        """One densification event: clone small / split large high-gradient Gaussians, then prune."""
        grads = state.mean_grad()
        high = grads >= self.grad_threshold
        max_scale = model.scales.detach().max(dim=1).values
        small = max_scale <= self.percent_dense * state.scene_extent
        clone_mask, split_mask = high & small, high & ~small
        room = max(0, self.max_gaussians - model.num_gaussians)
        clone_mask, split_mask = _cap_growth(clone_mask, split_mask, grads, room)
        n_clone, n_split = int(clone_mask.sum()), int(split_mask.sum())
        if n_clone:
            clone(model, optimizer, clone_mask)
        if n_split:
            split_mask = torch.cat([split_mask, torch.zeros(n_clone, dtype=torch.bool, device=split_mask.device)])
            split(model, optimizer, split_mask, self.split_factor)
        prune_mask = self.prune_mask(model, state)
        n_prune = int(prune_mask.sum())
        if n_prune and n_prune < model.num_gaussians:
            prune(model, optimizer, ~prune_mask)
        else:
            n_prune = 0
        state.reset(model.num_gaussians, model.means.device)
        return {"cloned": n_clone, "split": n_split, "pruned": n_prune}

    def prune_mask(self, model: GaussianModel, state: DensifyState) -> Tensor:  # [N] bool
        """Gaussians to remove: transparent ones, and (after the first reset) huge ones."""
        mask = model.opacities.detach() < self.prune_opacity
        huge = self.max_world_scale * state.scene_extent * far_factor(model, state)
        mask |= model.scales.detach().max(dim=1).values > huge
        if state.last_reset_step > 0 and state.max_radii.numel() == mask.numel():
            mask |= state.max_radii > self.max_screen_size
        return mask


@dataclass
class DensifyState:
    """Explicit statistics between densification events (no hidden globals)."""

    scene_extent: float  # world size that percent_dense / max_world_scale are relative to
    grad_accum: Tensor = field(default_factory=lambda: torch.zeros(0))  # [N] sum of NDC |grad means2d|
    counts: Tensor = field(default_factory=lambda: torch.zeros(0))  # [N] how often each Gaussian was visible
    max_radii: Tensor = field(default_factory=lambda: torch.zeros(0))  # [N] largest screen radius seen (px)
    last_reset_step: int = 0  # step of the last opacity reset (0 = none yet)
    scene_centre: Tensor | None = None  # [3] mean camera centre; None: "huge" is judged without distance

    # Gaussians farther than FAR_EXTENTS x scene_extent from the centre (a background sphere) are "huge"
    # relative to their distance, so an initialised sky is not pruned for being large in world units.

    def reset(self, n: int, device: torch.device | str = "cpu") -> None:
        """Zero the accumulators for a set of n Gaussians."""
        self.grad_accum = torch.zeros(n, device=device)
        self.counts = torch.zeros(n, device=device)
        self.max_radii = torch.zeros(n, device=device)

    def mean_grad(self) -> Tensor:  # [N]
        """Mean screen-space gradient norm per Gaussian since the last reset."""
        return self.grad_accum / self.counts.clamp(min=1.0)


FAR_EXTENTS = 4.0  # beyond this many scene extents from the centre, max_world_scale grows with the distance


def far_factor(model: GaussianModel, state: DensifyState) -> Tensor | float:  # -> [N] or 1.0
    """1 within FAR_EXTENTS x scene_extent of the scene centre, distance / scene_extent beyond."""
    if state.scene_centre is None:
        return 1.0
    dist = (model.means.detach() - state.scene_centre.to(model.means.device)).norm(dim=1) / state.scene_extent
    return torch.where(dist > FAR_EXTENTS, dist, torch.ones_like(dist))


def accumulate(state: DensifyState, meta: dict[str, Any], n: int, image_hw: tuple[int, int] | None) -> None:
    """Add this step's screen-space gradient norms and radii of visible Gaussians to the state.

    ``meta`` is a render's meta: of all N Gaussians, or of a subset render (``meta["subset"]`` [K]
    indices, as :func:`full_render_meta` reads it), whose K rows are then added in place: the same
    sums as adding its scattered N rows (x + 0.0 == x), without the N-sized work.
    """
    m2d = meta.get("means2d")
    if state.grad_accum.numel() != n:
        state.reset(n, m2d.device if isinstance(m2d, Tensor) else "cpu")
    if not isinstance(m2d, Tensor) or m2d.grad is None:
        return
    idx = meta.get("subset")
    rows = n if idx is None else int(idx.numel())
    grad = m2d.grad.detach().reshape(-1, m2d.shape[-1])[:, :2]
    if grad.shape[0] != rows:
        raise InputError("render_meta['means2d']", f"one row per rendered Gaussian ({rows}), got {tuple(grad.shape)}")
    h, w = image_hw if image_hw is not None else (int(meta.get("height", 2)), int(meta.get("width", 2)))
    g = grad * torch.tensor([w / 2.0, h / 2.0], dtype=grad.dtype, device=grad.device)
    vis = meta.get("visible")
    vis = (g.abs().sum(1) > 0) if vis is None else vis.reshape(-1).to(torch.bool)
    # masked adds without boolean indexing (x + 0.0 == x: the same sums, 3x cheaper at 25k Gaussians)
    norms = torch.where(vis, g.norm(dim=1), 0.0).to(state.grad_accum.dtype)
    radii = meta.get("radii")
    r = None
    if isinstance(radii, Tensor):
        r = radii.detach().reshape(rows, -1).max(dim=1).values.to(state.max_radii.dtype)
        r = torch.where(vis, r, torch.zeros_like(r))
    if idx is None:
        state.grad_accum += norms
        state.counts += vis.to(state.counts.dtype)
        if r is not None:
            state.max_radii = torch.maximum(state.max_radii, r)
        return
    state.grad_accum.index_add_(0, idx, norms)
    state.counts.index_add_(0, idx, vis.to(state.counts.dtype))
    if r is not None:
        state.max_radii[idx] = torch.maximum(state.max_radii[idx], r)


def full_render_meta(meta: dict[str, Any]) -> dict[str, Any]:
    """Per-Gaussian render meta of a subset render scattered back to all N rows (call after backward);
    the oracle of :func:`accumulate`'s in-place subset path (test_densify.py).

    ``meta["subset"]`` [K] int64 indices of the rendered Gaussians (None: meta is returned as is) and
    ``meta["num_gaussians"]`` N; means2d becomes a zero [N, 2] leaf whose .grad holds the subset's
    screen-space gradient, radii / visible / depths are zero outside the subset.
    """
    idx, n = meta.get("subset"), int(meta.get("num_gaussians", 0))
    if idx is None:
        return meta
    out = dict(meta, subset=None)  # all N rows now
    m2d = meta["means2d"]
    full = torch.zeros((n, 2), dtype=m2d.dtype, device=m2d.device, requires_grad=True)
    if m2d.grad is not None:
        full.grad = torch.zeros_like(full).index_copy(0, idx, m2d.grad.detach())
    out["means2d"] = full
    for key in ("radii", "visible", "depths"):
        if isinstance(meta.get(key), Tensor):
            val = meta[key].detach()
            out[key] = torch.zeros((n,) + val.shape[1:], dtype=val.dtype, device=val.device).index_copy(0, idx, val)
    return out


def _cap_growth(clone_mask: Tensor, split_mask: Tensor, grads: Tensor, room: int) -> tuple[Tensor, Tensor]:
    """Keep only the largest-gradient candidates so the set stays under the cap (a split adds 1 net)."""
    cand = clone_mask | split_mask
    if int(cand.sum()) <= room:
        return clone_mask, split_mask
    keep = torch.zeros_like(cand)
    if room > 0:
        order = torch.argsort(torch.where(cand, grads, torch.full_like(grads, -math.inf)), descending=True)
        keep[order[:room]] = True
    return clone_mask & keep, split_mask & keep


# ---------------------------------------------------- optimizer surgery
def _replace_param(optimizer: OptimizerLike, name: str, new: Tensor,
                   rows_fn_state: Callable[[Tensor], Tensor]) -> Tensor:
    """Swap the parameter `name` in its group for `new`, mapping Adam moments through rows_fn_state."""
    for group in optimizer.param_groups:
        if group.get("name") != name:
            continue
        old = group["params"][0]
        st = optimizer.state.pop(old, None)
        param = torch.nn.Parameter(new.detach().clone().requires_grad_(True)) if isinstance(old, torch.nn.Parameter) \
            else new.detach().clone().requires_grad_(True)
        group["params"][0] = param
        if st is not None:
            for key in ("exp_avg", "exp_avg_sq"):
                if key in st:
                    st[key] = rows_fn_state(st[key])
            optimizer.state[param] = st
        return param
    return new.detach().clone().requires_grad_(True)


def _apply(model: GaussianModel, optimizer: OptimizerLike, new_values: dict[str, Tensor],
           state_fn: Callable[[Tensor], Tensor]) -> None:
    for name, value in new_values.items():
        setattr(model, name, _replace_param(optimizer, name, value, state_fn))


def clone(model: GaussianModel, optimizer: OptimizerLike, mask: Tensor) -> None:
    """Append an exact copy of each masked Gaussian (its Adam moments start at zero)."""
    k = int(mask.sum())
    new = {n: torch.cat([p.detach(), p.detach()[mask]]) for n, p in model.named_params().items()}
    _apply(model, optimizer, new, lambda s: torch.cat([s, torch.zeros((k,) + s.shape[1:], dtype=s.dtype,
                                                                      device=s.device)]))


def split(model: GaussianModel, optimizer: OptimizerLike, mask: Tensor, factor: float = 1.6,
          n_children: int = 2) -> None:
    """Replace each masked Gaussian by n_children samples from it, with scales / factor."""
    k = int(mask.sum())
    params = {n: p.detach() for n, p in model.named_params().items()}
    scales = model.scales.detach()[mask]  # [k, 3]
    rot = quat_wxyz_to_rotmat(model.quats_wxyz.detach()[mask])  # [k, 3, 3]
    noise = torch.randn((n_children, k, 3), dtype=scales.dtype, device=scales.device) * scales
    child_means = (torch.einsum("kij,ckj->cki", rot, noise) + params["means"][mask]).reshape(-1, 3)
    new: dict[str, Tensor] = {}
    for name, p in params.items():
        children = p[mask].repeat((n_children,) + (1,) * (p.dim() - 1))
        if name == "means":
            children = child_means
        elif name == "log_scales":
            children = children - math.log(factor)
        new[name] = torch.cat([p[~mask], children])
    keep = ~mask

    def state_fn(s: Tensor) -> Tensor:
        return torch.cat([s[keep], torch.zeros((n_children * k,) + s.shape[1:], dtype=s.dtype, device=s.device)])

    _apply(model, optimizer, new, state_fn)


def prune(model: GaussianModel, optimizer: OptimizerLike, keep: Tensor) -> None:
    """Keep only the Gaussians where `keep` [N] is True (Adam moments pruned alike)."""
    new = {n: p.detach()[keep] for n, p in model.named_params().items()}
    _apply(model, optimizer, new, lambda s: s[keep])


def reset_opacity(model: GaussianModel, optimizer: OptimizerLike, value: float = 0.01) -> None:
    """Opacity <- min(opacity, value); the opacity's Adam moments are zeroed."""
    cap = math.log(value / (1.0 - value))
    new = torch.minimum(model.opacity_logits.detach(), torch.full_like(model.opacity_logits.detach(), cap))
    _apply(model, optimizer, {"opacity_logits": new}, torch.zeros_like)
