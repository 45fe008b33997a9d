"""The map a job produces, in one place: what ``cloud.ply``, the results bag and the node publish.

:meth:`MapProduct.from_result` turns a :class:`~panoimager_ros.pipeline.run.PipelineResult` into
  * the cloud: the centres of the Gaussians at least ``min_opacity`` opaque (opacity =
    sigmoid(opacity logit)) with their colours as uint8 RGB;
  * the panorama poses (world_from_cam of each panorama's optical frame) and their stamps;
  * ERP renders of the model at some of those poses (uint8 RGB, height ``render_height``).

Every consumer (outputs.py, results_bag.py, ros/job.py) takes these arrays from here, so the
written cloud, the bag's cloud and the published cloud are the same points.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from panoimager_ros.core.errors import InputError


def to_rgb8(image: np.ndarray) -> np.ndarray:
    """An RGB image in [0, 1] (any float dtype; NaN = 0) as uint8, rounded as ``io_utils.atomic_write_png``."""
    out: np.ndarray = (np.clip(np.nan_to_num(np.asarray(image).astype(np.float64)), 0.0, 1.0) * 255.0 + 0.5
                       ).astype(np.uint8)
    return out


def confident_mask(opacity_logits: np.ndarray, min_opacity: float) -> np.ndarray:
    """(N,) bool: the Gaussians whose opacity sigmoid(logit) is at least ``min_opacity``."""
    return np.asarray(1.0 / (1.0 + np.exp(-opacity_logits)) >= min_opacity, dtype=bool)


def colors_to_rgb8(colors: np.ndarray) -> np.ndarray:
    """(N, 3) colours in [0, 1] as uint8 RGB (the cloud's colours)."""
    out: np.ndarray = (np.clip(colors, 0, 1) * 255 + 0.5).astype(np.uint8)
    return out


@dataclass
class MapProduct:
    """The published / written map of one job (see the module docstring)."""

    xyz: np.ndarray  # (N, 3) float32 world: the confident Gaussian centres
    rgb: np.ndarray  # (N, 3) uint8: their colours
    world_from_cam: list[np.ndarray]  # one (4, 4) float64 per panorama, optical frame
    stamps: list[float]  # seconds, one per pose (the panoramas' stamps)
    renders: dict[int, np.ndarray] = field(default_factory=dict)  # pose index -> (H, 2H, 3) uint8 ERP render

    @classmethod
    def from_result(cls, result: Any, min_opacity: float, render_height: int,
                    render_poses: Sequence[int] | None = None) -> MapProduct:
        """The map of a PipelineResult; renders at ``render_poses`` (pose indices, negative from the
        end; None = every pose). ``min_opacity``/``render_height`` are usually ``cfg.output``'s.
        """
        from panoimager_ros.splat.erp_render import render_panorama
        from panoimager_ros.splat.model import model_arrays

        poses = [np.asarray(p, dtype=np.float64) for p in result.prior.pano_world_from_cam]
        stamps = [float(p.stamp) for p in result.panoramas]
        if not poses:
            raise InputError("result poses", "at least one panorama pose")
        if len(stamps) != len(poses):
            raise InputError(f"result with {len(stamps)} panoramas", f"one panorama per pose ({len(poses)} poses)")
        arrays = model_arrays(result.fit.model)
        keep = confident_mask(arrays["opacity_logits"], min_opacity)
        indices = range(len(poses)) if render_poses is None else [i % len(poses) for i in render_poses]
        renders = {i: to_rgb8(render_panorama(result.fit.model, poses[i], int(render_height))[0]) for i in indices}
        return cls(arrays["means"][keep].astype(np.float32), colors_to_rgb8(arrays["colors"][keep]), poses, stamps,
                   renders)

    @property
    def num_points(self) -> int:
        """Number of points in the published cloud."""
        return int(len(self.xyz))
