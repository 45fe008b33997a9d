"""The view-completion stage: targets -> conditions -> backend -> TargetViews + completed panoramas."""

from __future__ import annotations

import time

import numpy as np

from panoimager_ros.completion.blend import blend_completed_panoramas
from panoimager_ros.completion.conditions import (
    attach_reference,
    build_conditions,
    build_reference_clouds,
    fill_from_coincident_reference,
)
from panoimager_ros.completion.config import CompletionConfig, CompletionKind
from panoimager_ros.completion.targets import TargetCamera, position_frames, sample_targets
from panoimager_ros.completion.warp_inpaint import PassThroughBackend, WarpInpaintBackend
from panoimager_ros.core.errors import InputError
from panoimager_ros.core.types import (
    CancelToken,
    Chart,
    CompletionBackend,
    CompletionResult,
    Panorama,
    PriorResult,
    ProgressCallback,
    TargetView,
)

STAGE = "completion"


def make_backend(cfg: CompletionConfig) -> CompletionBackend:
    """The backend of ``cfg.backend`` (the diffusion one loads its checkpoint here)."""
    if cfg.backend is CompletionKind.WARP_INPAINT:
        return WarpInpaintBackend(cfg)
    if cfg.backend is CompletionKind.NONE:
        return PassThroughBackend()
    from panoimager_ros.completion.diffusion import DiffusionBackend

    return DiffusionBackend(cfg)


def _check_inputs(panoramas: list[Panorama], prior: PriorResult) -> None:
    if not panoramas:
        raise InputError("panoramas", "expected at least one panorama")
    if len(prior.pano_world_from_cam) != len(panoramas):
        raise InputError("prior.pano_world_from_cam",
                         f"expected {len(panoramas)} poses, got {len(prior.pano_world_from_cam)}")


def _frames_of(targets: list[TargetCamera]) -> list[np.ndarray]:
    frames: dict[int, np.ndarray] = {}
    for t in targets:
        frames.setdefault(t.spline_index, t.world_from_position)
    return [frames[k] for k in sorted(frames)]


def run_completion(
    panoramas: list[Panorama],
    charts: list[Chart],
    prior: PriorResult,
    cfg: CompletionConfig | None = None,
    progress: ProgressCallback | None = None,
    cancel: CancelToken | None = None,
    backend: CompletionBackend | None = None,
    targets: list[TargetCamera] | None = None,
) -> CompletionResult:
    """Synthesize ``cfg.num_targets`` views along the input path and blend them into panoramas.

    ``backend`` / ``targets`` override the configured backend and the spline targets
    (benchmarks, tests). Cancellation is checked between targets.
    """
    cfg = cfg or CompletionConfig()
    _check_inputs(panoramas, prior)
    report = progress or (lambda stage, frac, msg: None)
    t_start = time.perf_counter()
    backend = backend or make_backend(cfg)
    targets = targets if targets is not None else sample_targets(prior.pano_world_from_cam, cfg)
    clouds = build_reference_clouds(panoramas, charts, prior, cfg)
    report(STAGE, 0.0, f"{len(targets)} targets, backend {backend.name}")
    views, diags, times = [], [], []
    for i, target in enumerate(targets):
        if cancel is not None:
            cancel.raise_if_cancelled(f"{STAGE} target {i}")
        t0 = time.perf_counter()
        cond = build_conditions(clouds, target, i, cfg)
        fill_from_coincident_reference(cond, panoramas, prior, cfg)
        if cfg.backend is CompletionKind.DIFFUSION:
            attach_reference(cond, panoramas, prior)
        image, rel = backend.complete(cond)
        views.append(TargetView(
            cam_from_world=target.cam_from_world.copy(), K=target.K.copy(), image=image,
            proxy_depth=cond.warp_depth.copy(), pixel_reliability=rel, omega=cond.omega_t,
            coverage=cond.coverage, spline_index=target.spline_index,
        ))
        diags.extend(cond.diagnostics)
        times.append(time.perf_counter() - t0)
        report(STAGE, (i + 1) / len(targets), f"target {i + 1}/{len(targets)} coverage {cond.coverage:.2f}")
    panos = blend_completed_panoramas(views, _frames_of(targets), cfg.pano_height, cfg.blend_sigma, cfg.blend_eps)
    omegas = [v.omega for v in views]
    return CompletionResult(targets=views, completed_panoramas=panos, diagnostics={
        "backend": backend.name,
        "num_targets": len(views),
        "mean_omega": float(np.mean(omegas)) if omegas else 0.0,
        "omega": omegas,
        "coverage": [v.coverage for v in views],
        "time_per_target_s": times,
        "total_time_s": time.perf_counter() - t_start,
        "warnings": diags,
        "depth_source": "pano_depth" if prior.pano_depth is not None else "chart_depth",
    })


__all__ = ["run_completion", "make_backend", "position_frames"]
