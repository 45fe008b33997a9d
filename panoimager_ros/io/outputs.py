"""The output contract of a refinement job (the CLI's ``OUT`` and the node's ``job_N/``).

``OUT`` holds:
  * ``poses.tum`` — one line per selected panorama, ``timestamp tx ty tz qx qy qz qw``: the
    map_from_camera pose of the panorama camera's REP-103 body frame (x forward, y left, z up;
    the header says ``# camera_frame: body_rep103``) in the z-up map frame (pipeline/map_frame.py);
  * ``gaussians.ply`` (INRIA 3DGS layout) and ``cloud.ply`` (xyz + uint8 rgb), in the same map frame;
  * ``renders/`` — an ERP render at each selected pose beside its input (``render_NNN.png``);
  * ``completed/`` — the completion stage's panoramas, for inspection;
  * ``inputs/`` — the panoramas as processed (``input_NNN.png``, poses.tum order), when
    ``output.photo_blend.enabled``: ``panoimager render`` blends them into novel views;
  * ``report.json`` — config, timings, counts, reliability, degeneracy flags, warnings, versions.

Everything is written into ``OUT.partial`` and renamed at the end (io_utils.atomic_dir), so a
crash or a cancellation never leaves a half-written PLY, TUM or folder. ``OUT`` also holds the
marker ``.panoimager-output``; an existing ``OUT`` is replaced only when it is a previous output
(output_contract.py), never a folder holding a user's files.
"""

from __future__ import annotations

import platform
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from panoimager_ros import __version__
from panoimager_ros.core.config import PipelineConfig
from panoimager_ros.core.config_tree import to_dict
from panoimager_ros.core.odometry import OdometryTrack
from panoimager_ros.io.atomic import atomic_dir, atomic_write_json, atomic_write_png
from panoimager_ros.pipeline.map_product import MapProduct, gaussians_in_map
from panoimager_ros.pipeline.run import PipelineResult
from panoimager_ros.splat.model import model_arrays


@dataclass
class OutputPaths:
    """Where each part of an output folder is."""

    root: Path
    poses_tum: Path
    gaussians_ply: Path
    cloud_ply: Path
    renders: Path
    report_json: Path


def write_outputs(result: PipelineResult, cfg: PipelineConfig, out_dir: str | Path,
                  extra_report: dict[str, Any] | None = None, force: bool = False,
                  odometry: OdometryTrack | None = None) -> OutputPaths:
    """Write the whole output folder atomically; returns where each part is.

    ``out_dir`` must be new, empty or a previous output (output_contract; ``force``: see there).
    ``odometry`` (the robot's, if any) gives the map frame its scale and up (pipeline/map_frame.py).
    """
    from panoimager_ros.io.blend_inputs import write_inputs
    from panoimager_ros.io.tum import TumCameraFrame, write_tum
    from panoimager_ros.splat.export import write_cloud_ply, write_gaussians_ply

    out = Path(out_dir)
    product = MapProduct.from_result(result, cfg.output.cloud_min_opacity, cfg.output.render_height,
                                     frames=cfg.frames, odometry=odometry)
    arrays = gaussians_in_map(model_arrays(result.fit.model), product.frame.map_from_world)
    with atomic_dir(out, force) as tmp:
        write_tum(tmp / "poses.tum", product.stamps, product.map_from_camera, TumCameraFrame.BODY_REP103, "map")
        write_gaussians_ply(tmp / "gaussians.ply", arrays["means"], arrays["quats_wxyz"], arrays["log_scales"],
                            arrays["opacity_logits"], arrays["colors"])
        write_cloud_ply(tmp / "cloud.ply", product.xyz, product.rgb)
        _write_renders(result, product, tmp / "renders")
        if cfg.output.photo_blend.enabled:  # what `panoimager render --blend photos` blends (io/blend_inputs.py)
            write_inputs(tmp, [p.image for p in result.panoramas])
        if cfg.output.write_completed and result.completion is not None:
            for i, pano in enumerate(result.completion.completed_panoramas):
                atomic_write_png(tmp / "completed" / f"completed_{i:03d}.png", pano)
        report = build_report(result, cfg, product.num_points)
        report["frames"] = frames_report(product)
        report["warnings"] = list(report["warnings"]) + product.frame.warnings
        report.update(extra_report or {})
        atomic_write_json(tmp / "report.json", report)
    return OutputPaths(out, out / "poses.tum", out / "gaussians.ply", out / "cloud.ply", out / "renders",
                       out / "report.json")


def _write_renders(result: PipelineResult, product: MapProduct, folder: Path) -> None:
    """``render_NNN.png``: each input (resized) beside the render at its pose."""
    import cv2

    for i, pano in enumerate(result.panoramas):
        render = product.renders[i]  # (h, 2h, 3) uint8
        h = render.shape[0]
        src = cv2.resize(pano.image, (2 * h, h), interpolation=cv2.INTER_AREA)
        atomic_write_png(folder / f"render_{i:03d}.png", np.concatenate([src, render], axis=1))


def frames_report(product: MapProduct) -> dict[str, Any]:
    """report.json's ``frames``: the map frame, where its up and scale came from, each camera's tilt."""
    from panoimager_ros.geometry.se3 import rotation_angle_deg

    tilts = []
    for pose in product.map_from_camera:  # the body z axis against the map's z
        tilts.append(float(np.degrees(np.arccos(np.clip(pose[2, 2], -1.0, 1.0)))))
    out = product.frame.to_dict()
    out["camera_tilt_deg"] = tilts
    out["map_from_world"]["rotation_deg"] = rotation_angle_deg(product.frame.map_from_world.rotation)
    return out


def build_report(result: PipelineResult, cfg: PipelineConfig, cloud_points: int) -> dict[str, Any]:
    """The report.json dictionary."""
    prior = result.prior
    comp = result.completion
    fit_diag = {k: v for k, v in result.fit.diagnostics.items() if k not in ("loss_history", "logged_steps")}
    history = result.fit.diagnostics.get("loss_history", {})
    fit_diag["final_losses"] = {k: float(v[-1]) for k, v in history.items() if len(v)}
    return {
        "config": to_dict(result.config if result.config is not None else cfg),  # a rig mask the run set, too
        "timings_s": result.timings,
        "counts": {
            "panoramas": len(result.panoramas),
            "charts": len(result.charts),
            "targets": 0 if comp is None else len(comp.targets),
            "gaussians": int(result.fit.model.num_gaussians),
            "cloud_points": cloud_points,
        },
        "prior": {
            "scale": prior.scale.value,
            "degenerate": prior.diagnostics.degenerate,
            "inlier_counts": prior.diagnostics.inlier_counts,
            "residuals_deg": prior.diagnostics.residuals,
            "model_selection": prior.diagnostics.model_selection,
            "mean_confidence": float(np.mean([c.confidence.mean() for c in prior.charts])),
            "registration": prior.diagnostics.extra.get("registration"),  # per panorama / pair, input positions
        },
        "completion": None if comp is None else {
            "mean_omega": float(np.mean([t.omega for t in comp.targets])) if comp.targets else 0.0,
            "omega": [float(t.omega) for t in comp.targets],
            "coverage": [float(t.coverage) for t in comp.targets],
        },
        "splat": fit_diag,
        "regime": None if result.regime is None else result.regime.to_dict(),
        "selfcheck": None if result.selfcheck is None else result.selfcheck.to_dict(),
        "stamps": [p.stamp for p in result.panoramas],
        "warnings": result.warnings,
        "versions": software_versions(),
    }


def software_versions() -> dict[str, str]:
    """Versions of the software that made an output (report.json ``versions``)."""
    import cv2
    import scipy

    return {"panoimager_ros": __version__, "python": platform.python_version(), "numpy": np.__version__,
            "torch": torch.__version__, "opencv": cv2.__version__, "scipy": scipy.__version__}
