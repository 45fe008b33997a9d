"""The offline refinement pipeline: Ω1 panoramas → Ω2 charts → prior → completion → Gaussians.

:func:`run_pipeline` is ROS-free and used by the CLI, the node, the tests and
the benchmarks alike. It reports progress through a callback
``(stage, fraction, message)`` and checks a :class:`CancelToken` between steps.
For a fixed ``seed`` it is deterministic.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np

from panoimager_ros.core.config import PipelineConfig
from panoimager_ros.core.errors import InputError
from panoimager_ros.core.types import (
    CancelToken,
    Chart,
    CompletionResult,
    Panorama,
    PriorResult,
    ProgressCallback,
)
from panoimager_ros.geometry.charts import decompose
from panoimager_ros.geometry.erp import check_erp_shape
from panoimager_ros.pipeline.pose_pass import PosePassResult, run_pose_pass
from panoimager_ros.pipeline.stages import (
    prior_stage,
    refined_prior,
    run_completion_stage,
    train_views,
    with_pose_refine_resolved,
)
from panoimager_ros.prior.rig_check import rig_mask

if TYPE_CHECKING:
    from panoimager_ros.pipeline.selfcheck import SelfCheckResult
    from panoimager_ros.prior.regime import RegimeResult
    from panoimager_ros.splat.train import FitResult

STAGES = ("charts", "prior", "completion", "splat")


@dataclass
class PipelineResult:
    """Everything one pipeline run produced, stage by stage."""

    panoramas: list[Panorama]  # the (downscaled) inputs, in keyframe order
    charts: list[Chart]  # Ω2 charts, panorama-major
    prior: PriorResult
    completion: CompletionResult | None  # None when completion is switched off
    fit: FitResult  # model + diagnostics
    timings: dict[str, float] = field(default_factory=dict)  # seconds per stage
    warnings: list[str] = field(default_factory=list)
    regime: RegimeResult | None = None  # the motion regime of the registered panoramas
    selfcheck: SelfCheckResult | None = None  # the fitted map re-rendered at the input poses, or None when off
    config: PipelineConfig | None = None  # what the stages ran with: the caller's, with a rig mask it set itself


def _noop_progress(stage: str, fraction: float, message: str) -> None:
    return None


def prepare_panoramas(panoramas: list[Panorama], max_height: int) -> list[Panorama]:
    """Check sizes (typed errors name the panorama) and downscale to ``max_height``."""
    if len(panoramas) < 2:
        raise InputError("panoramas", f"need at least 2 panoramas, got {len(panoramas)}")
    for i, p in enumerate(panoramas):
        check_erp_shape(p.image, f"panorama {i}")
        if p.image.dtype != np.uint8 or p.image.ndim != 3 or p.image.shape[2] != 3:
            raise InputError(f"panorama {i}", f"expected (H, W, 3) uint8 RGB, got {p.image.dtype} {p.image.shape}")
        if p.image.shape != panoramas[0].image.shape:
            raise InputError(f"panorama {i}", f"all panoramas must share one size: {p.image.shape[1]}x"
                                              f"{p.image.shape[0]} vs {panoramas[0].image.shape[1]}x"
                                              f"{panoramas[0].image.shape[0]} for panorama 0")
    out = [_downscale(p, max_height, i) for i, p in enumerate(panoramas)]
    return out


def _downscale(p: Panorama, max_height: int, index: int) -> Panorama:
    if p.image.shape[0] <= max_height:
        return dataclasses.replace(p, index=index)
    size = (2 * max_height, max_height)

    def nearest(d: np.ndarray | None) -> np.ndarray | None:
        return None if d is None else cv2.resize(np.asarray(d, np.float32), size, interpolation=cv2.INTER_NEAREST)

    full = p.image if p.feature_image is None else p.feature_image  # the classical prior's features use it
    return dataclasses.replace(p, image=cv2.resize(p.image, size, interpolation=cv2.INTER_AREA), index=index,
                               feature_image=full,
                               depth_gt=nearest(p.depth_gt), depth=nearest(p.depth))


def run_pipeline(
    panoramas: list[Panorama],
    cfg: PipelineConfig,
    progress: ProgressCallback | None = None,
    cancel: CancelToken | None = None,
) -> PipelineResult:
    """Run every stage; raises CancelledError when ``cancel`` fires, typed errors on bad input."""
    report = progress or _noop_progress
    cancel = cancel or CancelToken()
    timings: dict[str, float] = {}
    warnings: list[str] = []

    t0 = time.perf_counter()
    report("charts", 0.0, f"decomposing {len(panoramas)} panoramas")
    panos = prepare_panoramas(panoramas, cfg.max_pano_height)
    charts = [c for p in panos for c in decompose(p.image, p.index, cfg.charts)]
    mask, rig = rig_mask([p.image for p in panos], cfg.prior.mask)
    if rig is not None:
        warnings.append(rig)
    if mask is not cfg.prior.mask:  # a rig found and masked: every later stage, and the report, use the mask
        cfg = dataclasses.replace(cfg, prior=dataclasses.replace(cfg.prior, mask=mask))
    timings["charts"] = time.perf_counter() - t0
    report("charts", 1.0, f"{len(charts)} charts")
    cancel.raise_if_cancelled("charts")

    panos, charts, prior = prior_stage(panos, charts, cfg, report, timings, warnings)
    if prior.diagnostics.degenerate:
        warnings.append(f"prior: {prior.diagnostics.degenerate}")
    warnings.extend(f"prior: {w}" for w in prior.diagnostics.warnings)
    regime = _motion_regime(prior, cfg, warnings)
    cancel.raise_if_cancelled("prior")

    fit_cfg = with_pose_refine_resolved(cfg, regime, prior)
    pose_pass = run_pose_pass(panos, charts, prior, fit_cfg, report, cancel, timings)
    prior = pose_pass.prior
    regime = _regime_after_pass(regime, pose_pass, cfg, warnings)
    cancel.raise_if_cancelled("pose pass")

    completion = run_completion_stage(panos, charts, prior, cfg, report, cancel, timings)
    cancel.raise_if_cancelled("completion")

    fit = _run_splat(charts, prior, completion, fit_cfg, report, cancel, timings, pose_pass.start, pose_pass.walls)
    fit.diagnostics["pose_pass"] = pose_pass.info
    warnings.extend(f"splat: {w}" for w in fit.diagnostics.get("warnings", []))
    prior = refined_prior(prior, charts, fit)
    result = PipelineResult(panos, charts, prior, completion, fit, timings, warnings, regime, config=cfg)
    _self_check(result, cfg, report, cancel)
    return result


def _motion_regime(prior: PriorResult, cfg: PipelineConfig, warnings: list[str]) -> RegimeResult:
    from panoimager_ros.prior.regime import MotionRegime, prior_regime

    regime = prior_regime(prior, cfg.regime)
    if regime.label is MotionRegime.WEAK_PARALLAX:
        warnings.append(regime_warning(regime))
    return regime


def _regime_after_pass(regime: RegimeResult, pose_pass: PosePassResult, cfg: PipelineConfig,
                       warnings: list[str]) -> RegimeResult:
    """The regime once the pose pass has swept the floor / ceiling (:func:`pipeline.pose_pass.regime_after_pass`)."""
    from panoimager_ros.pipeline.pose_pass import regime_after_pass
    from panoimager_ros.prior.regime import MotionRegime

    after = regime_after_pass(regime, pose_pass, cfg)
    if after is not regime and after.label is MotionRegime.WEAK_PARALLAX and regime.label is not after.label:
        warnings.append(regime_warning(after))
    return after


def regime_warning(regime: RegimeResult) -> str:
    """The warning line of a weak-parallax regime (a note of what to expect, not a failure)."""
    return f"prior: {regime.implication}"


def _self_check(result: PipelineResult, cfg: PipelineConfig, report: ProgressCallback, cancel: CancelToken) -> None:
    from panoimager_ros.pipeline.selfcheck import pipeline_self_check

    check = pipeline_self_check(result.panoramas, result.prior, result.fit.model, cfg, cancel)
    if check is None:
        return
    result.selfcheck = check  # its time is check.time_s (timings keeps the four stages)
    result.warnings.extend(check.warnings)
    report("selfcheck", 1.0, check.summary_line())


def _run_splat(charts: list[Chart], prior: PriorResult, completion: CompletionResult | None, cfg: PipelineConfig,
               report: ProgressCallback, cancel: CancelToken | None, timings: dict[str, float],
               start: Any = None, walls: Any = None) -> FitResult:
    """The fit; ``start``: a GaussianModel (world units) to start from instead of seeding from the prior's depth;
    ``walls``: WallFacets (world units) for the seeding's fallback (:func:`pipeline.pose_pass.sweep_walls`).
    """
    from panoimager_ros.splat.train import fit_gaussians

    t0 = time.perf_counter()
    views = train_views(charts, prior, completion, cfg.prior.mask)
    report("splat", 0.0, f"fitting Gaussians to {len(views)} views")
    fit = fit_gaussians(views, cfg.splat, progress=report, cancel=cancel, init=start, walls=walls)
    fit.diagnostics["pose_refine_mode"] = cfg.splat.pose_refine.mode.value  # as resolved for this regime
    timings["splat"] = time.perf_counter() - t0
    return fit
