"""Fit 3D Gaussians to captured and synthesized views (paper Ω4).

``L = lambda_c L_c + lambda_d L_d + lambda_g L_g + lambda_a L_a``, ``splat.views_per_step`` views
(default one) per step in a seeded random order (reshuffled every epoch, :mod:`.schedule`), their
losses averaged; ``splat.convergence`` may end the fit early on a flat epoch loss. Adam with
one param group per parameter, exponential decay of the means' learning rate, adaptive density
control from :mod:`.densify`. Every step is checked for NaN/Inf in the loss terms, the
gradients and the parameters; a bad step is skipped (and the parameters restored), and the fit
stops cleanly after ``cfg.max_bad_steps`` consecutive bad steps, so the returned model is
always finite.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import torch
from torch import Tensor

from panoimager_ros.core.errors import InputError, NumericalError
from panoimager_ros.core.types import CancelToken, ProgressCallback
from panoimager_ros.geometry.se3 import camera_center
from panoimager_ros.prior.layout_walls import WallFacets
from panoimager_ros.splat import losses as L
from panoimager_ros.splat import losses_cpp
from panoimager_ros.splat.config import SplatConfig
from panoimager_ros.splat.densify import DensifyState
from panoimager_ros.splat.lg_sources import WarpCache, lg_sources
from panoimager_ros.splat.model import GaussianModel, all_finite, frustum_candidates, make_optimizer
from panoimager_ros.splat.optim import Adam, OptimizerLike
from panoimager_ros.splat.pose_refine import PoseRefiner, make_refiner
from panoimager_ros.splat.rasterize import RasterBackend, RenderOutput, render, resolve_backend
from panoimager_ros.splat.rasterize_cpp import frustum_candidates_cpp
from panoimager_ros.splat.scale import normalise_views, rescale_model
from panoimager_ros.splat.schedule import ConvergenceTracker, ViewOrder
from panoimager_ros.splat.views import PreparedView, TrainView, downscale_view, prepare_view, validate_view

TERMS = ("L_c", "L_d", "L_g", "L_a")


@dataclass
class FitResult:
    """The fitted model and what happened during the fit."""

    model: GaussianModel  # the fitted Gaussians (always finite)
    diagnostics: dict[str, Any] = field(default_factory=dict)  # loss history per term, counts, timings...
    pose_corrections: dict[int, Any] = field(default_factory=dict)  # panorama index -> M (4, 4), see pose_refine.py


def scene_centre(views: Sequence[PreparedView]) -> Tensor:  # -> [3] float32
    """The mean camera centre of the views."""
    return torch.from_numpy(np.mean([camera_center(v.cam.double().cpu().numpy()) for v in views], axis=0)).float()


def scene_extent(views: Sequence[PreparedView], model: GaussianModel) -> float:
    """max(1.1 x camera radius, median distance of the Gaussians to the mean camera centre)."""
    centres = np.array([camera_center(v.cam.double().cpu().numpy()) for v in views])
    mean = centres.mean(0)
    cam_radius = 1.1 * float(np.linalg.norm(centres - mean, axis=1).max())
    dist = (model.means.detach().double().cpu() - torch.from_numpy(mean)).norm(dim=1)
    return max(cam_radius, float(dist.median()) if len(dist) else 0.0, 1e-3)


# ------------------------------------------------------------ losses of one step
def step_terms(model: GaussianModel, out: RenderOutput, pv: PreparedView, views: Sequence[PreparedView],
               cfg: SplatConfig, warps: WarpCache | None = None) -> dict[str, Tensor]:
    """The four (unweighted) terms for the rendered view pv; switched-off terms are absent."""
    warps = WarpCache(0.0) if warps is None else warps
    lw, sw = cfg.loss, cfg.switches
    if pv.photo is not None:  # the C++ kernel (CPP backend); losses.color_term is its oracle
        l_c = losses_cpp.color_term(out.rgb, pv.photo, pv.synthetic, pv.weight, lw.lambda_syn,
                                         lw.lambda_dssim, pv.pixel_weight)
    else:
        l_c = L.color_term(out.rgb, pv.image, pv.synthetic, pv.weight, lw.lambda_syn, lw.lambda_dssim,
                           pv.pixel_weight, pv.ssim)
    terms = {"L_c": l_c}
    if sw.use_l_d and pv.depth is not None:
        depth_term = losses_cpp.depth_term if pv.fused else L.depth_term
        terms["L_d"] = depth_term(out.depth, pv.depth, pv.synthetic, pv.weight, lw.lambda_d_syn, pv.conf)
    if sw.use_l_g and pv.sources:
        parts = []
        warp_loss = losses_cpp.warp_consistency_loss if pv.fused else L.warp_consistency_loss
        for j in pv.sources:
            src = views[j]
            parts.append(warp_loss(warps.get(pv, src, j), src.K, out.depth, lw.tau, lw.huber_delta))
        terms["L_g"] = torch.stack(parts).mean()
    if sw.use_l_a and pv.confident_depth is not None:
        anti_floater = losses_cpp.anti_floater_loss if pv.fused else L.anti_floater_loss
        terms["L_a"] = anti_floater(out.depth, out.alpha, pv.confident_depth, lw.tau_d, lw.a0, lw.lambda_alpha,
                                    lw.lambda_D)
    return terms


def total_loss(terms: dict[str, Tensor], cfg: SplatConfig) -> Tensor:
    """Weighted sum of the loss terms."""
    lw = cfg.loss
    weights = {"L_c": lw.lambda_c, "L_d": lw.lambda_d, "L_g": lw.lambda_g, "L_a": lw.lambda_a}
    return sum(weights[k] * v for k, v in terms.items())  # type: ignore[return-value]


def first_non_finite(terms: dict[str, Tensor], model: GaussianModel, check_grads: bool) -> str | None:
    """Name of the first loss term / gradient holding NaN or Inf, or None."""
    if not all_finite(list(terms.values())):
        for name, val in terms.items():
            if not bool(torch.isfinite(val).all()):
                return f"loss {name}"
    if check_grads:
        grads = {name: p.grad for name, p in model.named_params().items() if p.grad is not None}
        if not all_finite(list(grads.values())):
            for name, g in grads.items():
                if not bool(torch.isfinite(g).all()):
                    return f"gradient of {name}"
    return None


# ------------------------------------------------------------ the fit
@dataclass
class _Loop:
    """Mutable bookkeeping of one fit."""

    history: dict[str, list[float]]  # per term (and "total"), one value per logged step
    logged_steps: list[int] = field(default_factory=list)
    nan_skips: int = 0  # bad steps skipped
    nan_events: list[str] = field(default_factory=list)  # "step k: what" of the first bad steps
    consecutive_bad: int = 0
    densify_counts: dict[str, int] = field(default_factory=lambda: {"cloned": 0, "split": 0, "pruned": 0,
                                                                     "reset": 0})
    stop_reason: str = "completed"
    steps_run: int = 0
    refiner: PoseRefiner | None = None  # the panoramas' pose corrections, when enabled
    warps: WarpCache = field(default_factory=lambda: WarpCache(0.0))  # L_g's kept forward warps
    coarse_steps: int = 0  # the first steps drawn at half resolution (splat.coarse_fraction)
    views_per_step: int = 1  # splat.views_per_step, clamped to the number of views
    views_rendered: int = 0  # views rendered over the fit (steps_run x views_per_step)
    convergence: ConvergenceTracker | None = None  # epoch losses and splat.convergence's stop rule


def _means_lr(cfg: SplatConfig, extent: float, step: int) -> float:
    """Exponential decay from lr.means_init to lr.means_final (both times the scene extent)."""
    a, b = cfg.lr.means_init, cfg.lr.means_final
    if a <= 0:
        return 0.0
    t = step / max(cfg.iterations - 1, 1)
    return extent * math.exp((1 - t) * math.log(a) + t * math.log(b))


def _lrs(cfg: SplatConfig, extent: float) -> dict[str, float]:
    return {"means": _means_lr(cfg, extent, 0), "quats_wxyz": cfg.lr.quats, "log_scales": cfg.lr.log_scales,
            "opacity_logits": cfg.lr.opacity_logits, "color_logits": cfg.lr.colors}


def _render(model: GaussianModel, pv: PreparedView, cfg: SplatConfig, bg: Tensor) -> RenderOutput:
    """Render pv; on the CPU backends only the frustum candidates are drawn (same image, far
    less projection work). ``meta["subset"]`` then holds their indices, see :func:`.densify.accumulate`.
    """
    idx = None
    backend = resolve_backend(cfg.backend, model.means.device)
    if backend in (RasterBackend.REFERENCE, RasterBackend.CPP):
        candidates = frustum_candidates_cpp if backend is RasterBackend.CPP else frustum_candidates
        keep = candidates(model.means.detach(), torch.exp(model.log_scales.detach()), pv.cam.detach(), pv.K,
                          pv.hw[1], pv.hw[0])
        if 0 < int(keep.sum()) < keep.numel():
            idx = torch.nonzero(keep, as_tuple=True)[0]
    out = render(*model.activated(idx), pv.cam, pv.K, pv.hw[1], pv.hw[0], background=bg, backend=cfg.backend)
    out.meta["subset"] = idx
    out.meta["num_gaussians"] = model.num_gaussians
    return out


def _bad_step(loop: _Loop, step: int, what: str, cfg: SplatConfig) -> bool:
    """Record a skipped step; True when the fit must stop."""
    loop.nan_skips += 1
    loop.consecutive_bad += 1
    if len(loop.nan_events) < 50:
        loop.nan_events.append(f"step {step}: {what}")
    if loop.consecutive_bad >= cfg.max_bad_steps:
        loop.stop_reason = (f"numerical: {loop.consecutive_bad} consecutive non-finite steps, "
                            f"last at step {step}: {what}")
        return True
    return False


def _view_pass(model: GaussianModel, pv: PreparedView, views: Sequence[PreparedView], cfg: SplatConfig,
               bg: Tensor, warps: WarpCache | None, b: int) -> tuple[str | None, dict[str, float], dict[str, Any]]:
    """Render pv, its loss, and the backward of loss / b (one of a step's b views). Returns (what was
    non-finite or None, term values, render meta); the meta's screen-space gradient is that of the view's
    own loss, as the densification statistics expect (gsplat scales a batch's alike).
    """
    out = _render(model, pv, cfg, bg)
    cfg.densify.step_pre_backward(out.meta)
    terms = step_terms(model, out, pv, views, cfg, warps)
    total = total_loss(terms, cfg)
    values = {k: float(v.detach()) for k, v in terms.items()}
    values["total"] = float(total.detach())
    bad = first_non_finite({**terms, "total": total}, model, check_grads=False)
    if bad is None:
        (total if b == 1 else total / b).backward()
        m2d = out.meta.get("means2d")
        if b > 1 and isinstance(m2d, Tensor) and m2d.grad is not None:
            m2d.grad.mul_(b)
    return bad, values, out.meta


def _mean_values(per_view: list[dict[str, float]]) -> dict[str, float]:
    if len(per_view) == 1:
        return per_view[0]
    return {k: sum(v.get(k, 0.0) for v in per_view) / len(per_view) for k in per_view[0]}


def _one_step(model: GaussianModel, opt: Adam, pvs: Sequence[PreparedView], views: Sequence[PreparedView],
              cfg: SplatConfig, bg: Tensor, warps: WarpCache | None = None, ks: Sequence[int] = (),
              refiner: PoseRefiner | None = None) -> tuple[str | None, dict[str, float], list[dict[str, Any]]]:
    """Render each of pvs, the mean of their losses (one backward per view), one Adam step. Returns (what
    was non-finite or None, term values averaged over the views, the render metas). With a refiner, the
    view ``ks[i]`` is drawn at its differentiable refined pose (the refiner's step is the caller's).
    """
    opt.zero_grad(set_to_none=True)
    per_view, metas = [], []
    for i, pv in enumerate(pvs):
        if refiner is not None:
            pv.cam = refiner.refined_cam(ks[i])  # differentiable in the panorama's correction
        bad, values, meta = _view_pass(model, pv, views, cfg, bg, warps, len(pvs))
        per_view.append(values)
        metas.append(meta)  # a subset render's meta: densify.accumulate adds its rows in place
        if bad is not None:
            opt.zero_grad(set_to_none=True)
            return bad, _mean_values(per_view), metas
        if refiner is not None and len(pvs) > 1:
            pv.cam = pv.cam.detach()  # the batch's other views may use it as an L_g source
    values = _mean_values(per_view)
    bad = first_non_finite({}, model, check_grads=True)
    if bad is not None:
        opt.zero_grad(set_to_none=True)
        return bad, values, metas
    if not opt.step_if_finite():
        opt.state.clear()  # Adam moments may have absorbed the bad update
        return "parameters after the optimizer step", values, metas
    return None, values, metas


def fit_gaussians(views: list[TrainView], cfg: SplatConfig, progress: ProgressCallback | None = None,
                  cancel: CancelToken | None = None, init: GaussianModel | None = None,
                  walls: WallFacets | None = None) -> FitResult:
    """Optimise Gaussians to the views; see the module docstring. Raises CancelledError when cancelled.

    ``init``: a model (world units) to start from; else seeded from the views' depth, the fallback
    placing the walls' unmeasured pixels on ``walls`` (world units) where given.
    """
    t0 = time.perf_counter()
    cfg.validate()
    if not views:
        raise InputError("views", "at least one TrainView")
    for i, v in enumerate(views):
        validate_view(v, i)
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    dev = torch.device(cfg.device)
    used = [downscale_view(v, cfg.image_downscale) for v in views if cfg.switches.use_synthetic or not v.synthetic]
    if not used:
        raise InputError("views", "at least one captured view when use_synthetic is False")
    used, world_scale = normalise_views(used, cfg.loss.reference_depth, cfg.loss.depth_conf_threshold)
    init = None if init is None else rescale_model(init, world_scale)
    model = _initial_model(used, cfg, init, dev, None if walls is None else walls.scaled(world_scale))
    prepared = [prepare_view(v, cfg, dev) for v in used]
    for pv, src in zip(prepared, lg_sources(prepared, cfg.lg_neighbors if cfg.switches.use_l_g else 0)):
        pv.sources = src
    coarse = _coarse_views(used, prepared, cfg, dev)
    extent = scene_extent(prepared, model)
    policy = replace(cfg.densify, max_gaussians=min(cfg.densify.max_gaussians, cfg.max_gaussians))
    cfg = replace(cfg, densify=policy)
    opt = make_optimizer(model, _lrs(cfg, extent))
    state = DensifyState(scene_extent=extent, scene_centre=scene_centre(prepared).to(dev))
    state.reset(model.num_gaussians, dev)
    loop = _Loop(history={k: [] for k in (*TERMS, "total")},
                 warps=WarpCache(cfg.lg_cache_mb, use_kernel=any(pv.fused for pv in prepared)))
    loop.refiner = make_refiner([-1 if v.synthetic else int(v.pano_index) for v in used],
                                [pv.cam for pv in prepared], cfg.pose_refine, dev)
    t_init = time.perf_counter() - t0
    _run(model, opt, state, prepared, cfg, extent, rng, loop, progress, cancel, dev, coarse)
    if not model.all_finite():  # cannot happen (bad steps are restored); never hand out NaN
        raise NumericalError("splat fit", "non-finite parameters after the fit")
    t_total = time.perf_counter() - t0
    diag = {"loss_history": loop.history, "logged_steps": loop.logged_steps, "n_gaussians": model.num_gaussians,
            "nan_skips": loop.nan_skips, "nan_events": loop.nan_events, "stop_reason": loop.stop_reason,
            "steps_run": loop.steps_run, "init": model.init_info.get("init", "given"), "init_info": model.init_info,
            "scene_extent": extent, "densify": loop.densify_counts, "lg_sources": [p.sources for p in prepared],
            "n_views": len(prepared), "world_scale": world_scale,
            "coarse_steps": loop.coarse_steps, "views_per_step": loop.views_per_step,
            "views_rendered": loop.views_rendered,
            "epoch_losses": [] if loop.convergence is None else loop.convergence.epoch_means,
            "lg_warps": {"kept_mb": loop.warps.used_bytes / 1e6, "hits": loop.warps.hits, "misses": loop.warps.misses},
            "timings": {"init_s": t_init, "train_s": t_total - t_init,
                        "per_step_ms": 1000.0 * (t_total - t_init) / max(loop.steps_run, 1),
                        "per_view_ms": 1000.0 * (t_total - t_init) / max(loop.views_rendered, 1)}}
    corrections = loop.refiner.corrections(world_scale) if loop.refiner is not None else {}
    return FitResult(model=rescale_model(model, 1.0 / world_scale), diagnostics=diag, pose_corrections=corrections)



def _initial_model(used: list[TrainView], cfg: SplatConfig, init: GaussianModel | None,
                   dev: torch.device, walls: WallFacets | None = None) -> GaussianModel:
    if init is not None:
        if not init.all_finite():
            raise InputError("init", "a GaussianModel with finite parameters")
        model = init.detached()
    else:
        model = GaussianModel.init_from_views(used, min(cfg.init_budget, cfg.max_gaussians), cfg.seed,
                                              cfg.init_opacity, cfg.loss.depth_conf_threshold, cfg.init_normal_ratio,
                                              cfg.init_fill_holes, cfg.fallback, walls)
    for name, p in model.named_params().items():
        setattr(model, name, p.detach().to(dev).requires_grad_(True))
    return model


def _coarse_views(used: list[TrainView], prepared: list[PreparedView], cfg: SplatConfig,
                  dev: torch.device) -> list[PreparedView] | None:
    """The views at half resolution for the first ``cfg.coarse_fraction`` of the steps (same L_g sources), or None."""
    if cfg.coarse_fraction <= 0.0:
        return None
    coarse = [prepare_view(downscale_view(v, 2), cfg, dev) for v in used]
    for c, pv in zip(coarse, prepared):
        c.sources = list(pv.sources)
    return coarse


def _run(model: GaussianModel, opt: Adam, state: DensifyState, fine: list[PreparedView],
         cfg: SplatConfig, extent: float, rng: np.random.Generator, loop: _Loop,
         progress: ProgressCallback | None, cancel: CancelToken | None, dev: torch.device,
         coarse: list[PreparedView] | None = None) -> None:
    bg = torch.tensor(cfg.background, dtype=torch.float32, device=dev)
    loop.coarse_steps = coarse_steps = int(cfg.coarse_fraction * cfg.iterations) if coarse is not None else 0
    every = max(1, cfg.iterations // 20)
    b = loop.views_per_step = min(cfg.views_per_step, len(fine))
    order = ViewOrder(rng, len(fine))
    start = max(math.ceil(cfg.convergence.min_fraction * cfg.iterations),
                coarse_steps + math.ceil(len(fine) / b) if coarse_steps else 0)
    loop.convergence = ConvergenceTracker(cfg.convergence, len(fine), start)
    for step in range(cfg.iterations):
        if cancel is not None:
            cancel.raise_if_cancelled(f"splat step {step}")
        ks = order.draw(b)
        views = coarse if coarse is not None and step < coarse_steps else fine
        pvs = [views[k] for k in ks]
        for group in opt.param_groups:
            if group["name"] == "means":
                group["lr"] = _means_lr(cfg, extent, step)
        refiner = loop.refiner if step >= cfg.pose_refine.start_fraction * cfg.iterations else None
        bad, values, metas = _one_step(model, opt, pvs, views, cfg, bg, loop.warps, ks, refiner)
        if refiner is not None:
            _refiner_step(refiner, bad is None, ks, pvs)
        loop.steps_run = step + 1
        loop.views_rendered += len(metas)
        if bad is not None:
            if _bad_step(loop, step, bad, cfg):
                break
        elif _after_good_step(loop, model, opt, state, metas, values, step, pvs[0].hw, cfg):
            if progress is not None:
                progress("splat", 1.0, f"{loop.stop_reason}; loss {values['total']:.4f} {model.num_gaussians} "
                                       "Gaussians")
            break
        if progress is not None and ((step + 1) % every == 0 or step + 1 == cfg.iterations):
            progress("splat", (step + 1) / cfg.iterations,
                     f"step {step + 1}/{cfg.iterations} loss {values['total']:.4f} {model.num_gaussians} Gaussians")


def _refiner_step(refiner: PoseRefiner, good: bool, ks: Sequence[int], pvs: Sequence[PreparedView]) -> None:
    """One step of the pose corrections after a good step (else their gradients are dropped); the views'
    poses become the corrected ones, detached: what L_g's sources and the next draw see.
    """
    if good:
        refiner.step()
    else:
        refiner.optimizer.zero_grad(set_to_none=True)
    for k, pv in zip(ks, pvs):
        pv.cam = refiner.refined_cam(k).detach()


def _after_good_step(loop: _Loop, model: GaussianModel, opt: OptimizerLike, state: DensifyState,
                     metas: list[dict[str, Any]], values: dict[str, float], step: int, hw: tuple[int, int],
                     cfg: SplatConfig) -> bool:
    """Log the term values, run the densification schedule (statistics from every rendered view, events
    by step), and feed the convergence rule; True when the fit has converged (``loop.stop_reason`` set).
    """
    loop.consecutive_bad = 0
    if step % cfg.log_every == 0:
        loop.logged_steps.append(step)
        for k in loop.history:
            loop.history[k].append(values.get(k, 0.0))
    fired = cfg.densify.step_post_backward(model, opt, state, metas[-1], step, image_hw=hw, extra_metas=metas[:-1])
    for k, n in fired.items():
        loop.densify_counts[k] += n
    conv = loop.convergence
    if conv is not None and conv.add(values["total"], len(metas), step, loop.densify_counts["reset"]):
        loop.stop_reason = conv.reason(step)
        return True
    return False
