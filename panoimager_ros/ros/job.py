"""The node's pipeline job (ROS-free, importable in a spawned child process).

It runs the same pipeline, with the same output layout, as ``panoimager refine``, then
returns what the node publishes, all in the z-up map frame of pipeline/map_frame.py (metric and on
the robot's odometry when ``odometry`` is given): the confident Gaussian centres with colours,
the panorama poses (``map_from_optical``: the node publishes them for the REP-103 body frame)
with their stamps, an ERP render at the latest pose, ``map_from_odom`` (the TF) and a summary
of where the map's scale came from.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from panoimager_ros.core.odometry import OdometryTrack
from panoimager_ros.core.types import CancelToken, Panorama, ProgressCallback
from panoimager_ros.ros.config import NodeConfig, pipeline_config


def pipeline_job(cfg: NodeConfig, panos: list[Panorama], out_dir: Path, odometry: OdometryTrack | None = None, *,
                 cancel: CancelToken, progress: ProgressCallback) -> dict[str, Any]:
    """Run the pipeline, write ``out_dir`` atomically, return the map to publish."""
    from panoimager_ros.io.outputs import write_outputs
    from panoimager_ros.pipeline.map_product import MapProduct
    from panoimager_ros.pipeline.run import run_pipeline

    pcfg = pipeline_config(cfg, num_panoramas=len(panos))
    result = run_pipeline(panos, pcfg, progress=progress, cancel=cancel)
    cancel.raise_if_cancelled("writing outputs")
    write_outputs(result, pcfg, out_dir, odometry=odometry)
    product = MapProduct.from_result(result, pcfg.output.cloud_min_opacity, cfg.render_height, render_poses=[-1],
                                     frames=pcfg.frames, odometry=odometry)
    if cfg.odom_topic.strip() and odometry is None:  # asked for, never came: say so, never a silent scale
        product.frame.warnings.append(f"odom_topic {cfg.odom_topic}: no odometry received before the job; the "
                                      f"map's scale is from {product.frame.scale_source.value}")
    verdict = job_verdict(result)
    verdict["degraded_reasons"] = list(verdict["degraded_reasons"]) + product.frame.warnings
    return {
        "xyz": product.xyz,
        "rgb": product.rgb,
        "poses": product.map_from_optical,  # optical frames in the map; published as REP-103 body frames
        "stamps": product.stamps,
        "render": product.renders[len(product.world_from_cam) - 1],  # at the latest pose
        "map_from_odom": product.frame.map_from_odom,  # (4, 4) or None without odometry
        "odom_frame_id": product.frame.odom_frame_id,
        "frames": frames_summary(product.frame),
        "warnings": list(result.warnings) + product.frame.warnings,
        **verdict,
    }


def frames_summary(frame: Any) -> dict[str, Any]:
    """What ~/status says of a job's map frame: where its up and scale came from, how well odometry agreed."""
    odom = frame.odometry
    agreement = None if odom is None else {k: odom[k] for k in ("relative", "rms_m", "rotation_rms_deg",
                                                                "tolerance", "agrees", "source")}
    return {"up_source": frame.up_source.value, "scale_source": frame.scale_source.value,
            "scale": frame.map_from_world.scale, "odometry": agreement, "warnings": list(frame.warnings)}


def job_verdict(result: Any) -> dict[str, Any]:
    """What ~/status says of a finished job: the motion regime, and why the map is degraded.

    The self-check's failures and every other pipeline warning make a job ``degraded``; the
    weak-parallax note of the regime alone does not (it says what to expect, not that the map
    failed its check), and it is shown as ``regime`` instead.
    """
    from panoimager_ros.pipeline.run import regime_warning

    regime = getattr(result, "regime", None)
    note = regime_warning(regime) if regime is not None else None
    reasons = [w for w in result.warnings if w != note]
    selfcheck = getattr(result, "selfcheck", None)
    if selfcheck is not None:  # its warnings are in result.warnings already; keep them first
        reasons = list(selfcheck.warnings) + [w for w in reasons if w not in selfcheck.warnings]
    return {
        "regime": None if regime is None else {"label": regime.label.value, "implication": regime.implication},
        "degraded_reasons": reasons,
    }
