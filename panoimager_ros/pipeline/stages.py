"""The pipeline's stage steps that the orchestration (:mod:`.run`) and the pose pass (:mod:`.pose_pass`) share.

The prior (registered panoramas only, depth free-space checked), the completion stage, the fit's
views from the charts and the completion targets, the pose-refinement mode a regime resolves
to, and the fit's pose corrections applied to the prior.
"""

from __future__ import annotations

import dataclasses
import time
from typing import TYPE_CHECKING, Any

import numpy as np

from panoimager_ros.core.config import PipelineConfig
from panoimager_ros.core.errors import InputError
from panoimager_ros.core.types import CancelToken, Chart, CompletionResult, Panorama, PriorResult, ProgressCallback

if TYPE_CHECKING:
    from panoimager_ros.prior.consistency import PanoVotes


def run_prior(panos: list[Panorama], charts: list[Chart], cfg: PipelineConfig, report: ProgressCallback,
              timings: dict[str, float]) -> PriorResult:
    """The configured prior backend's poses and depth for every panorama (``timings["prior"]``)."""
    from panoimager_ros.prior.factory import make_prior

    t0 = time.perf_counter()
    backend = make_prior(cfg.prior)
    report("prior", 0.0, f"{backend.name} prior")
    prior = backend.estimate(panos, charts)
    timings["prior"] = time.perf_counter() - t0
    report("prior", 1.0, f"{backend.name} prior done")
    return prior


def _free_space_kernel() -> PanoVotes | None:
    """The C++ votes of the free-space check (splat/csrc/freespace.cpp), when the kernel is built."""
    import torch

    from panoimager_ros.splat.cpp_ext import load_extension

    ext = load_extension()
    if ext is None:
        return None

    def votes(pts: np.ndarray, cam_from_world: np.ndarray, k: np.ndarray, near: np.ndarray, far: np.ndarray,
              tol: float) -> tuple[np.ndarray, np.ndarray]:
        args = (torch.from_numpy(np.ascontiguousarray(a, np.float64)) for a in (pts, cam_from_world, k, near, far))
        sup, con = ext.free_space_votes(*args, float(tol))
        return sup.numpy(), con.numpy()

    return votes


def prior_stage(panos: list[Panorama], charts: list[Chart], cfg: PipelineConfig, report: ProgressCallback,
                timings: dict[str, float], warnings: list[str]) -> tuple[list[Panorama], list[Chart], PriorResult]:
    """The prior, minus the panoramas it could not register, with its depth free-space checked."""
    prior = run_prior(panos, charts, cfg, report, timings)
    panos, charts, prior = drop_unregistered(panos, charts, prior, warnings)
    return panos, charts, free_space_checked(prior, charts, cfg, report, timings)


def free_space_checked(prior: PriorResult, charts: list[Chart], cfg: PipelineConfig, report: ProgressCallback,
                       timings: dict[str, float]) -> PriorResult:
    """The prior's chart depth with what the other panoramas see through removed (``prior.consistency``)."""
    if not cfg.prior.consistency.enabled:
        return prior
    from panoimager_ros.prior.consistency import free_space_check

    t0 = time.perf_counter()
    prior, stats = free_space_check(prior, [c.pano_index for c in charts], cfg.prior.consistency,
                                    votes=_free_space_kernel())
    prior.diagnostics.extra["consistency"] = stats
    timings["prior"] = timings.get("prior", 0.0) + time.perf_counter() - t0
    report("prior", 1.0, f"free-space check: {stats['dropped_frac']:.1%} of "
                         f"{int(stats['checked'])} depth pixels contradicted by the other panoramas")
    return prior


def drop_unregistered(panos: list[Panorama], charts: list[Chart], prior: PriorResult,
                      warnings: list[str]) -> tuple[list[Panorama], list[Chart], PriorResult]:
    """Remove the panoramas the prior could not register (``diagnostics.extra["unregistered"]``).

    Their poses are unknown, so fitting them would corrupt the map. At least 2 must remain.
    """
    bad = set(prior.diagnostics.extra.get("unregistered", []))
    if not bad:
        return panos, charts, prior
    keep = [i for i in range(len(panos)) if i not in bad]
    if len(keep) < 2:
        report = prior.diagnostics.extra.get("registration")
        if report is not None:  # the classical prior says which pairs failed and why
            from panoimager_ros.prior.failure_report import RegistrationError
            from panoimager_ros.prior.registration import failure_message

            raise RegistrationError(failure_message(report, len(panos)) + "; need at least 2", report)
        raise InputError("panoramas", f"only {len(keep)} of {len(panos)} could be registered "
                                      f"({prior.diagnostics.degenerate}); need at least 2")
    warnings.append(f"pipeline: panoramas {sorted(bad)} could not be registered and were dropped")
    new_index = {old: new for new, old in enumerate(keep)}
    idx = [k for k, c in enumerate(charts) if c.pano_index in new_index]
    new_charts = [dataclasses.replace(charts[k], pano_index=new_index[charts[k].pano_index]) for k in idx]

    def pick(xs: list[np.ndarray] | None) -> list[np.ndarray] | None:
        return None if xs is None else [xs[i] for i in keep]

    new_prior = dataclasses.replace(
        prior, charts=[prior.charts[k] for k in idx], pano_world_from_cam=[prior.pano_world_from_cam[i] for i in keep],
        pano_depth=pick(prior.pano_depth), pano_confidence=pick(prior.pano_confidence),
        pano_triangulated_depth=pick(prior.pano_triangulated_depth))
    return [dataclasses.replace(panos[i], index=new_index[i]) for i in keep], new_charts, new_prior


def run_completion_stage(panos: list[Panorama], charts: list[Chart], prior: PriorResult, cfg: PipelineConfig,
                         report: ProgressCallback, cancel: CancelToken | None,
                         timings: dict[str, float]) -> CompletionResult | None:
    """Ω2→Ω3: the completion stage's targets, or None when it is off or synthetic views are unused."""
    from panoimager_ros.completion.config import CompletionKind

    if cfg.completion.backend == CompletionKind.NONE or not cfg.splat.switches.use_synthetic:
        return None
    from panoimager_ros.completion.stage import run_completion

    t0 = time.perf_counter()
    result = run_completion(panos, charts, prior, cfg.completion, progress=report, cancel=cancel)
    timings["completion"] = time.perf_counter() - t0
    return result


MASK_ERP_HEIGHT = 512  # rows of the ERP ignore mask sampled into the charts (nearest)


def _chart_keep(chart: Chart, ignore: np.ndarray | None) -> np.ndarray | None:
    """(h, w) float32: 1 where the chart's pixel counts (from the panorama, not masked), or None for all."""
    from panoimager_ros.geometry.charts import Interp, resample_erp_to_pinhole

    keep = None if chart.valid is None else chart.valid.astype(np.float32)
    if ignore is None:
        return keep
    h, w = chart.image.shape[:2]
    masked = resample_erp_to_pinhole(ignore.astype(np.float32), chart.K, chart.pano_from_chart, h, w,
                                     Interp.NEAREST) > 0.5
    return (~masked).astype(np.float32) * (1.0 if keep is None else keep)


def train_views(charts: list[Chart], prior: PriorResult, completion: CompletionResult | None,
                 mask: Any = None) -> list[Any]:
    """Captured charts and synthesized targets as fit views. ``mask`` (prior.mask.MaskConfig): pixels
    of the capture rig (nadir cap, mask image) are kept out of the colour loss and the depth
    initialisation of the captured charts.
    """
    from panoimager_ros.prior.mask import ignore_mask
    from panoimager_ros.splat.views import TrainView

    ignore = None if mask is None else ignore_mask(mask, MASK_ERP_HEIGHT, 2 * MASK_ERP_HEIGHT)
    views = []
    for chart, geo in zip(charts, prior.charts):
        keep = _chart_keep(chart, ignore)
        conf = geo.confidence if ignore is None else geo.confidence * keep
        views.append(TrainView(
            image=chart.image.astype(np.float32) / 255.0, cam_from_world=geo.cam_from_world, K=geo.K,
            depth=geo.depth, depth_conf=conf, weight=1.0, synthetic=False,
            pixel_weight=keep,
            world_up=-np.asarray(prior.pano_world_from_cam[chart.pano_index], np.float64)[:3, 1],
            pano_index=int(chart.pano_index),
        ))
    for t in completion.targets if completion is not None else []:
        if t.omega <= 0.0:
            continue
        views.append(TrainView(
            image=t.image.astype(np.float32) / 255.0, cam_from_world=t.cam_from_world, K=t.K,
            depth=t.proxy_depth, depth_conf=(t.proxy_depth > 0).astype(np.float32), weight=float(t.omega),
            synthetic=True, pixel_weight=t.pixel_reliability,
        ))
    return views


def with_pose_refine_resolved(cfg: PipelineConfig, regime: Any, prior: PriorResult | None = None) -> PipelineConfig:
    """``splat.pose_refine.mode = auto`` -> on where the prior's translations are only partly measured, else off.

    That is a pure-rotation or weak-parallax regime, or a scan whose registered pairs are partly
    explained by a rotation alone (``prior.diagnostics.model_selection`` holds both models): those
    pairs pin their centres together, so a few centimetres of wobble are dropped there even when
    the regime is well conditioned (BENCHMARKS §8.3).
    """
    from panoimager_ros.prior.regime import MotionRegime
    from panoimager_ros.splat.pose_refine import PoseRefineMode

    pr = cfg.splat.pose_refine
    if pr.mode is not PoseRefineMode.AUTO:
        return cfg
    weak = regime.label in (MotionRegime.PURE_ROTATION, MotionRegime.WEAK_PARALLAX)
    models = set(prior.diagnostics.model_selection) if prior is not None else set()
    mode = PoseRefineMode.ON if weak or {"rotation", "essential"} <= models else PoseRefineMode.OFF
    splat = dataclasses.replace(cfg.splat, pose_refine=dataclasses.replace(pr, mode=mode))
    return dataclasses.replace(cfg, splat=splat)


def refined_prior(prior: PriorResult, charts: list[Chart], fit: Any) -> PriorResult:
    """The prior with the fit's pose corrections applied (splat/pose_refine.py), or unchanged.

    Each panorama's world_from_cam becomes ``inv(M) @ world_from_cam`` and each of its charts'
    cam_from_world ``cam_from_world @ M``. The size of every correction goes in the fit's
    diagnostics (``pose_refine``: degrees and world units per panorama).
    """
    from panoimager_ros.splat.pose_refine import pose_change, refine_world_from_cam

    corr = fit.pose_corrections
    if not corr:
        return prior
    poses = [refine_world_from_cam(p, corr.get(k)) for k, p in enumerate(prior.pano_world_from_cam)]
    geos = [geo if chart.pano_index not in corr else
            dataclasses.replace(geo, cam_from_world=np.asarray(geo.cam_from_world, np.float64) @ corr[chart.pano_index])
            for chart, geo in zip(charts, prior.charts)]
    sizes = {}
    for k, (before, after) in enumerate(zip(prior.pano_world_from_cam, poses)):
        if k in corr and np.all(np.isfinite(before)):
            deg, dist = pose_change(before, after)
            sizes[k] = {"rotation_deg": round(deg, 4), "centre_shift": round(dist, 5)}
    fit.diagnostics["pose_refine"] = sizes
    return dataclasses.replace(prior, charts=geos, pano_world_from_cam=poses)
