"""The map a job produces, in one place: what ``cloud.ply``, the results bag and the node publish.

:meth:`MapProduct.from_result` turns a :class:`~panoimager_ros.pipeline.run.PipelineResult` into
  * the cloud: the centres of the Gaussians at least ``min_opacity`` opaque (opacity =
    sigmoid(opacity logit)) with their colours as uint8 RGB;
  * the panorama poses and their stamps: ``map_from_camera`` of each camera's REP-103 body frame
    (x forward, y left, z up) in the map frame, and the pipeline's own ``world_from_cam``
    (optical) that the renders use;
  * ERP renders of the model at some of those poses (uint8 RGB, height ``render_height``);
  * the :class:`~panoimager_ros.pipeline.map_frame.MapFrame`: the one similarity from the pipeline's
    world into the published z-up map frame (pipeline/map_frame.py), its up and scale sources.

Every consumer (outputs.py, results_bag.py, ros/job.py) takes these arrays from here, so the
written cloud, the bag's cloud and the published cloud are the same points, in the same frame.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from panoimager_ros.core.errors import InputError
from panoimager_ros.core.frames_config import FramesConfig
from panoimager_ros.core.odometry import OdometryTrack
from panoimager_ros.geometry.se3 import matrix_to_quat_wxyz
from panoimager_ros.geometry.sim3 import Sim3
from panoimager_ros.pipeline.map_frame import MapFrame, estimate_map_frame

if TYPE_CHECKING:
    from panoimager_ros.pipeline.run import PipelineResult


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


def quat_multiply_wxyz(q_a: np.ndarray, q_b: np.ndarray) -> np.ndarray:
    """Hamilton product ``q_a * q_b`` of (..., 4) scalar-first quaternions (rotation a after b)."""
    aw, ax, ay, az = np.moveaxis(np.asarray(q_a, np.float64), -1, 0)
    bw, bx, by, bz = np.moveaxis(np.asarray(q_b, np.float64), -1, 0)
    return np.stack([aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw], axis=-1)


def gaussians_in_map(arrays: dict[str, np.ndarray], map_from_world: Sim3) -> dict[str, np.ndarray]:
    """``model_arrays`` of Gaussians mapped by a similarity: means moved, rotations turned, log scales shifted."""
    q_r = matrix_to_quat_wxyz(map_from_world.rotation)
    out = dict(arrays)
    out["means"] = map_from_world.apply_points(arrays["means"]).astype(np.float32)
    out["quats_wxyz"] = quat_multiply_wxyz(q_r, arrays["quats_wxyz"]).astype(np.float32)
    out["log_scales"] = (np.asarray(arrays["log_scales"], np.float64) + np.log(map_from_world.scale)).astype(np.float32)
    return out


@dataclass
class MapProduct:
    """The published / written map of one job (see the module docstring)."""

    xyz: np.ndarray  # (N, 3) float32 map frame: the confident Gaussian centres
    rgb: np.ndarray  # (N, 3) uint8: their colours
    world_from_cam: list[np.ndarray]  # one (4, 4) float64 per panorama: the pipeline's world, optical frame
    stamps: list[float]  # seconds, one per pose (the panoramas' stamps)
    frame: MapFrame  # the map frame: pipeline world -> published map, its up and scale sources
    renders: dict[int, np.ndarray] = field(default_factory=dict)  # pose index -> (H, 2H, 3) uint8 ERP render

    @property
    def map_from_optical(self) -> list[np.ndarray]:
        """One (4, 4) pose per panorama: the camera's optical frame in the map (msg_adapters convert it)."""
        return [self.frame.map_from_world.apply_pose(p) for p in self.world_from_cam]

    @property
    def map_from_camera(self) -> list[np.ndarray]:
        """One (4, 4) pose per panorama: the camera's REP-103 body frame (x fwd, y left, z up) in the map."""
        return [self.frame.map_from_camera(p) for p in self.world_from_cam]

    @property
    def last_stamp(self) -> float:
        """The last keyframe's stamp (seconds): the cloud's and the map's stamp."""
        return float(max(self.stamps))

    @classmethod
    def from_result(cls, result: PipelineResult, min_opacity: float, render_height: int,
                    render_poses: Sequence[int] | None = None, frames: FramesConfig | None = None,
                    odometry: OdometryTrack | None = None) -> MapProduct:
        """The map of a PipelineResult; renders at ``render_poses`` (pose indices, negative from the
        end; None = every pose). ``min_opacity``/``render_height`` are usually ``cfg.output``'s,
        ``frames`` ``cfg.frames``; ``odometry`` (the robot's, if any) sets the map's scale and up.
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
        xyz_world = arrays["means"][keep]
        frame = estimate_map_frame(poses, stamps, xyz_world, frames or FramesConfig(), odometry)
        xyz = frame.map_from_world.apply_points(xyz_world).astype(np.float32)
        return cls(xyz, colors_to_rgb8(arrays["colors"][keep]), poses, stamps, frame, renders)

    @property
    def num_points(self) -> int:
        """Number of points in the published cloud."""
        return int(len(self.xyz))
