"""The pose pass: the poses refined on a small, coarse map before the fit, and the depth measured again.

Where the fit refines the poses (``splat.pose_refine.mode`` resolved to on) and the prior's poses are
known to be partly unmeasured (``pre_pass.mode: auto``: some registered pairs explained by a
rotation alone, whose centres the prior pinned together, or a pure rotation), the fit's own
refinement starts from the prior's depth, which the prior triangulated with its uncorrected
poses: the depth anchors, the initial Gaussians and the completion's warps all agree with the
poses being corrected away. On a scan that wobbles by 2-7 cm the fit then keeps a panorama that
is the odd one out misplaced (BENCHMARKS §8.6). The pass (``splat.pose_refine.pre_pass``):

1. a short fit on the captured views only, reduced by ``image_downscale``, with a small budget
   (coarse views keep the photometric gradient of a pose coherent, §8.4); its map is dropped,
   its pose corrections applied to the prior (:func:`pipeline.stages.refined_prior`);
2. where the prior had triangulated its depth from its poses, that depth swept again with the
   corrected poses (:mod:`prior.remeasure`), then free-space checked as in the prior stage.

The fit that follows starts from those poses and depth and goes on refining the poses. Where the
prior measured no depth at all (a pure rotation: the fit would seed a median-depth shell), the fit
starts from the pass's map instead (``pre_pass.warm_start``, :func:`warm_start_wanted`), its floor
and ceiling first swept as planes with the pass's poses and the map moved onto them
(``pre_pass.layout_planes``, :func:`layout_start`). Where it starts from the re-measured depth instead,
the walls are swept as facets with the pass's poses, and the fit's fallback puts the walls' still
unmeasured pixels on them (``pre_pass.layout_walls``, :func:`sweep_walls`).
ROS-free; torch only through the fit.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from panoimager_ros.core.config import PipelineConfig
from panoimager_ros.core.types import CancelToken, Chart, Panorama, PriorResult, ProgressCallback

if TYPE_CHECKING:
    from panoimager_ros.prior.regime import RegimeResult


@dataclass
class PosePassResult:
    """What the pass hands the fit: the prior (corrected poses, re-measured depth), a report, a start map."""

    prior: PriorResult
    info: dict[str, Any] = field(default_factory=lambda: {"ran": False})  # report.json's splat.pose_pass
    start: Any = None  # GaussianModel (world units) the fit starts from, or None: seeded from the prior's depth
    walls: Any = None  # prior.layout_walls.WallFacets (world units) for the seeding's fallback, or None
    planes: Any = None  # prior.layout_planes.LayoutPlanes swept with the pass's poses (a warm start), or None


def pass_config(cfg: PipelineConfig) -> PipelineConfig:
    """The pass's fit: the pre-pass settings on the fit's (never a larger map), captured views only."""
    sp = cfg.splat
    pp = sp.pose_refine.pre_pass
    steps = pass_steps(cfg)
    splat = dataclasses.replace(
        sp, iterations=max(steps, 1), init_budget=min(pp.init_budget, sp.init_budget),
        max_gaussians=min(pp.max_gaussians, sp.max_gaussians), image_downscale=sp.image_downscale * pp.image_downscale,
        coarse_fraction=0.0, densify=dataclasses.replace(sp.densify, start_iter=max(1, steps // 3)),
        switches=dataclasses.replace(sp.switches, use_synthetic=False))
    return dataclasses.replace(cfg, splat=splat)


def pass_steps(cfg: PipelineConfig) -> int:
    """The pass's number of steps: ``pre_pass.fraction`` of ``splat.iterations``."""
    return int(round(cfg.splat.pose_refine.pre_pass.fraction * cfg.splat.iterations))


def wanted(cfg: PipelineConfig, prior: PriorResult | None = None) -> bool:
    """True when the pass runs: refinement resolved on, a pass of at least one step, and ``pre_pass.mode``
    on, or auto with some of the prior's registered pairs explained by a rotation alone.
    """
    from panoimager_ros.splat.pose_refine import PosePassMode, PoseRefineMode

    pr = cfg.splat.pose_refine
    if pr.mode is not PoseRefineMode.ON or pass_steps(cfg) <= 0 or pr.pre_pass.mode is PosePassMode.OFF:
        return False
    if pr.pre_pass.mode is PosePassMode.ON:
        return True
    return prior is not None and ("rotation" in prior.diagnostics.model_selection or prior.diagnostics.pure_rotation)


def warm_start_wanted(cfg: PipelineConfig, prior: PriorResult) -> bool:
    """True when the fit starts from the pass's map: ``warm_start`` on, or auto and no measured depth."""
    from panoimager_ros.splat.pose_refine import PassWarmStart

    mode = cfg.splat.pose_refine.pre_pass.warm_start
    return mode is PassWarmStart.ON or (mode is PassWarmStart.AUTO and prior.diagnostics.pure_rotation)


def run_pose_pass(panos: list[Panorama], charts: list[Chart], prior: PriorResult, cfg: PipelineConfig,
                  report: ProgressCallback, cancel: CancelToken | None, timings: dict[str, float]) -> PosePassResult:
    """The prior with the pass's poses and, where it applies, re-measured depth; what the pass did; its map
    when the fit is to start from it (:func:`warm_start_wanted`).

    ``cfg`` has the refinement mode resolved (:func:`pipeline.stages.with_pose_refine_resolved`); when
    :func:`wanted` is False the prior comes back unchanged with ``{"ran": False}`` and no map.
    """
    from panoimager_ros.pipeline import stages
    from panoimager_ros.splat.train import fit_gaussians

    if not wanted(cfg, prior):
        return PosePassResult(prior)
    t0 = time.perf_counter()
    pcfg = pass_config(cfg)
    views = stages.train_views(charts, prior, None, cfg.prior.mask)
    report("pose_pass", 0.0, f"pose pass: {pcfg.splat.iterations} coarse steps on {len(views)} captured views")
    fit = fit_gaussians(views, pcfg.splat, progress=lambda _stage, f, msg: report("pose_pass", f, msg), cancel=cancel)
    prior = stages.refined_prior(prior, charts, fit)
    info: dict[str, Any] = {"ran": True, "steps": fit.diagnostics["steps_run"],
                            "corrections": fit.diagnostics.get("pose_refine", {}), "remeasured": False}
    start = planes = None
    if warm_start_wanted(cfg, prior):
        start = fit.model
        start.init_info = {"init": "pose_pass", "n_gaussians": start.num_gaussians}
        if prior.diagnostics.pure_rotation and cfg.splat.pose_refine.pre_pass.layout_planes.enabled:
            start, info["layout_planes"], planes = layout_start(panos, prior, start, cfg, report)
    info["warm_start"] = start is not None
    if cfg.splat.pose_refine.pre_pass.remeasure_depth:
        prior, info["remeasured"] = _remeasure(panos, charts, prior, cfg, report, timings)
    walls = None
    if start is None and info["remeasured"] and walls_wanted(cfg):
        walls, info["layout_walls"] = sweep_walls(panos, prior, cfg, report)
    info["time_s"] = round(time.perf_counter() - t0, 3)
    timings["pose_pass"] = time.perf_counter() - t0
    report("pose_pass", 1.0, f"pose pass done ({info['time_s']:.1f} s, depth re-measured: {info['remeasured']}, "
                             f"the fit starts from its map: {info['warm_start']})")
    return PosePassResult(prior, info, start, walls, planes)


def regime_after_pass(regime: RegimeResult, result: PosePassResult, cfg: PipelineConfig) -> RegimeResult:
    """The prior's regime, or the one the pass's swept floor / ceiling show where they find more of the
    directions observable (a pure rotation by the prior whose floor does show parallax: weak parallax).
    """
    from panoimager_ros.prior.regime import with_measured_depth

    if regime is None or result.planes is None or not result.planes.accepted():
        return regime
    poses = result.prior.pano_world_from_cam
    lcfg = cfg.splat.pose_refine.pre_pass.layout_planes
    depths = result.planes.depth_maps(poses, cfg.regime.grid_height, lcfg.min_elevation_deg)
    return with_measured_depth(regime, poses, depths, cfg.regime, "the pose pass's floor / ceiling sweep")


def walls_wanted(cfg: PipelineConfig) -> bool:
    """True when the wall sweep can serve the fit: ``layout_walls`` on and a fallback that places walls."""
    fb = cfg.splat.fallback
    return cfg.splat.pose_refine.pre_pass.layout_walls.enabled and fb.enabled and fb.layout


def sweep_walls(panos: list[Panorama], prior: PriorResult, cfg: PipelineConfig,
                report: ProgressCallback) -> tuple[Any, dict[str, Any]]:
    """(WallFacets swept with the pass's poses in ``prior``, or None without confident depth; what was done).

    The sweep is centred on the median confident depth of the (re-measured) panorama depth.
    """
    import numpy as np

    from panoimager_ros.prior.layout_walls import sweep_layout_walls
    from panoimager_ros.prior.remeasure import confident_pano_depth

    t0 = time.perf_counter()
    vals = confident_pano_depth(prior, cfg.splat.loss.depth_conf_threshold)
    if vals.size == 0:
        return None, {"why": "no confident depth to centre the sweep on", "time_s": 0.0}
    poses = [np.asarray(p, np.float64) for p in prior.pano_world_from_cam]
    walls = sweep_layout_walls([p.image for p in panos], poses, float(np.median(vals)),
                               cfg.splat.pose_refine.pre_pass.layout_walls)
    info = {**walls.as_dict(), "time_s": round(time.perf_counter() - t0, 3)}
    report("pose_pass", 1.0, f"layout walls: {len(walls.accepted())} of {walls.sectors} facets accepted"
                             + (f" ({walls.why})" if walls.why else ""))
    return (walls if walls.accepted() else None), info


def layout_start(panos: list[Panorama], prior: PriorResult, start: Any, cfg: PipelineConfig,
                 report: ProgressCallback) -> tuple[Any, dict[str, Any], Any]:
    """(the pass's map with its floor / ceiling Gaussians moved onto the swept planes, what was done, the
    LayoutPlanes).

    ``prior`` holds the pass's poses; ``start`` its map, in world units. The sweep is centred on the
    map's median distance from the panoramas (the shell it started as).
    """
    import numpy as np

    from panoimager_ros.prior.layout_planes import sweep_layout_planes
    from panoimager_ros.splat.plane_snap import snap_to_planes

    t0 = time.perf_counter()
    lcfg = cfg.splat.pose_refine.pre_pass.layout_planes
    poses = [np.asarray(p, np.float64) for p in prior.pano_world_from_cam]
    centre = np.mean([p[:3, 3] for p in poses], axis=0)
    ref = float(np.median(np.linalg.norm(start.means.detach().cpu().numpy() - centre, axis=1)))
    planes = sweep_layout_planes([p.image for p in panos], poses, ref, lcfg)
    snapped, moved = snap_to_planes(start, planes, lcfg.min_elevation_deg)
    info: dict[str, Any] = {**planes.as_dict(), "moved": moved, "time_s": round(time.perf_counter() - t0, 3)}
    report("pose_pass", 1.0, "layout planes: " + ", ".join(
        f"{p.side.value} at {p.distance:.3g}" if p.distance is not None else f"no {p.side.value} ({p.why})"
        for p in planes.planes))
    return snapped, info, planes


def _remeasure(panos: list[Panorama], charts: list[Chart], prior: PriorResult, cfg: PipelineConfig,
               report: ProgressCallback, timings: dict[str, float]) -> tuple[PriorResult, bool]:
    """The classical prior's depth swept again under the pass's poses, free-space checked; (prior, done)."""
    from panoimager_ros.pipeline import stages
    from panoimager_ros.prior.factory import PriorKind
    from panoimager_ros.prior.remeasure import remeasure_depth

    if cfg.prior.kind is not PriorKind.CLASSICAL:
        return prior, False
    again = remeasure_depth(prior, panos, charts, cfg.prior.classical, cfg.splat.loss.depth_conf_threshold)
    if again is None:
        return prior, False
    return stages.free_space_checked(again, charts, cfg, report, {}), True
