"""The node's pipeline job (ROS-free, importable in a spawned child process).

It runs the same pipeline, with the same output layout, as ``panoimager refine``, then
returns what the node publishes: the confident Gaussian centres with colours, the panorama
poses (world_from_cam, optical frame) and an ERP render at the latest pose.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from panoimager_ros.core.types import CancelToken, Panorama, ProgressCallback
from panoimager_ros.ros.config import NodeConfig, pipeline_config


def pipeline_job(cfg: NodeConfig, panos: list[Panorama], out_dir: Path, *, cancel: CancelToken,
                 progress: ProgressCallback) -> dict[str, Any]:
    """Run the pipeline, write ``out_dir`` atomically, return the map to publish."""
    from panoimager_ros.io.outputs import write_outputs
    from panoimager_ros.pipeline.map_product import MapProduct
    from panoimager_ros.pipeline.run import run_pipeline

    pcfg = pipeline_config(cfg, num_panoramas=len(panos))
    result = run_pipeline(panos, pcfg, progress=progress, cancel=cancel)
    cancel.raise_if_cancelled("writing outputs")
    write_outputs(result, pcfg, out_dir)
    product = MapProduct.from_result(result, pcfg.output.cloud_min_opacity, cfg.render_height, render_poses=[-1])
    return {
        "xyz": product.xyz,
        "rgb": product.rgb,
        "poses": product.world_from_cam,
        "stamps": product.stamps,
        "render": product.renders[len(product.world_from_cam) - 1],  # at the latest pose
        "warnings": list(result.warnings),
        **job_verdict(result),
    }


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
