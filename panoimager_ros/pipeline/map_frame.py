"""The published map frame: REP-103/105 z-up, metric where something says the scale (ROS-free).

The pipeline works in its own world: the first panorama's optical frame (y down) at the
prior's scale. Every output (poses.tum, the PLYs, the results bag, the node's topics) is written
in one map frame instead, reached by ONE similarity ``map_from_world`` applied at the output
boundary (pipeline/map_product.py), so the pipeline and its tested accuracy stay as they are:

* z up (gravity), x along the first keyframe's heading (its forward axis made level), y left;
* up and scale from the robot's odometry when there is one (``nav_msgs/Odometry`` at the image
  stamps, each camera at ``odom_from_base @ base_from_camera``, aligned by Sim(3) with the rotation
  from the cameras' orientations, geometry/sim3.py); the map is then the odometry frame turned
  about z and shifted so that the first camera sits at x = y = 0 (odometry heights kept), and
  ``map_from_odom`` is the TF;
* without odometry, up is the mean up axis of the registered panoramas (the upright prior's
  shared vertical, prior/layout_planes.scan_up) and the scale comes from ``camera_height``:
  the metres above the floor the cameras see, against the floor of the fitted map (the median
  height of the map points seen steeply below the cameras); the floor is then z = 0;
* with neither, the scale stays the prior's (``scale_source: none``) and the first camera is
  the origin.

An odometry that disagrees with the map beyond ``odom_tolerance`` (relative RMS of the camera
centres after the Sim(3)) gives a warning; one that cannot be used (no pose at a stamp, no
baseline) gives a warning and the fallback above, never a silently wrong scale.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from panoimager_ros.core.errors import InputError
from panoimager_ros.core.frames_config import FramesConfig, ScaleSource, UpSource
from panoimager_ros.core.odometry import OdometryTrack
from panoimager_ros.geometry.se3 import BODY_FROM_OPTICAL, make_pose
from panoimager_ros.geometry.sim3 import AlignmentError, Sim3, align_trajectories

Mat = NDArray[np.float64]

FLOOR_STEEP_DEG = 45.0  # map points this far below a camera's horizon measure the floor
FLOOR_MIN_POINTS = 30  # (point, camera) pairs needed to place the floor
BODY_FROM_OPTICAL_POSE: Mat = make_pose(BODY_FROM_OPTICAL, np.zeros(3))  # optical frame in the body frame


@dataclass
class MapFrame:
    """The map frame of one job's outputs (see the module docstring)."""

    map_from_world: Sim3  # pipeline world -> map (the one output transform)
    up_source: UpSource  # where z came from
    scale_source: ScaleSource  # where the scale came from
    map_from_odom: Mat | None = None  # (4, 4) rigid, the TF map -> odom (odometry only)
    odom_frame_id: str | None = None  # the odometry's frame (TF child of the map)
    odometry: dict[str, Any] | None = None  # the Sim(3) alignment's figures (method, rms_m, relative, ...)
    floor: dict[str, Any] | None = None  # the camera_height floor figures (points, height in world units)
    warnings: list[str] = field(default_factory=list)  # why an odometry / floor was not used or disagrees

    def map_from_camera(self, world_from_optical: Mat) -> Mat:
        """(4, 4) map_from_camera of the camera's REP-103 body frame from a pipeline world_from_cam (optical)."""
        out: Mat = self.map_from_world.apply_pose(world_from_optical) @ np.linalg.inv(BODY_FROM_OPTICAL_POSE)
        return out

    def to_dict(self) -> dict[str, Any]:
        """report.json's ``frames`` section."""
        s = self.map_from_world
        return {
            "map_frame": "z up (gravity), x along the first keyframe's heading, y left (REP-103)",
            "camera_frame": "body_rep103 (x forward, y left, z up); poses.tum says so in its header",
            "up_source": self.up_source.value,
            "scale_source": self.scale_source.value,
            "map_from_world": {"scale": s.scale, "rotation": s.rotation.tolist(),
                               "translation": s.translation.tolist()},
            "map_from_odom": None if self.map_from_odom is None else self.map_from_odom.tolist(),
            "odom_frame_id": self.odom_frame_id,
            "odometry": self.odometry,
            "floor": self.floor,
            "warnings": list(self.warnings),
        }


def _level_basis(up: Mat, forward: Mat) -> Mat:
    """(3, 3) rows x, y, z of a frame with z = up and x = forward made level (a map_from_src rotation)."""
    z = up / np.linalg.norm(up)
    x = forward - (forward @ z) * z
    if np.linalg.norm(x) < 1e-6:  # looking straight up / down: any level x
        x = np.cross(z, [1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.cross(z, [0.0, 1.0, 0.0])
    x = x / np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z])


def prior_up(world_from_cams: Sequence[Mat]) -> Mat:
    """The unit mean of the panoramas' up axes (optical -y) in the pipeline world."""
    m = np.mean([-np.asarray(p, np.float64)[:3, 1] for p in world_from_cams], axis=0)
    if np.linalg.norm(m) < 1e-6:
        raise InputError("panorama poses", "up axes that do not cancel out (expected roughly level panoramas)")
    out: Mat = m / np.linalg.norm(m)
    return out


def floor_height(xyz: Mat, centres: Mat, up: Mat) -> tuple[float, int]:
    """(median camera height above the floor in world units, pairs used) from points seen steeply below."""
    d = np.asarray(xyz, np.float64)[None, :, :] - centres[:, None, :]  # (C, N, 3)
    below = -(d @ up)  # (C, N) drop under each camera
    dist = np.linalg.norm(d, axis=-1)
    steep = below > np.sin(np.radians(FLOOR_STEEP_DEG)) * np.maximum(dist, 1e-12)
    return (float(np.median(below[steep])) if steep.any() else 0.0), int(steep.sum())


def estimate_map_frame(world_from_cams: Sequence[Mat], stamps: Sequence[float], xyz: Mat, cfg: FramesConfig,
                       odometry: OdometryTrack | None = None) -> MapFrame:
    """The map frame of a job: pipeline poses (optical world_from_cam), their stamps, the map's points."""
    poses = [np.asarray(p, np.float64) for p in world_from_cams]
    warnings: list[str] = []
    if odometry is not None:
        try:
            return _odometry_frame(poses, stamps, cfg, odometry)
        except (AlignmentError, InputError) as exc:
            warnings.append(f"odometry {odometry.source} not used for the map frame: {exc}")
    frame = _prior_frame(poses, np.asarray(xyz, np.float64).reshape(-1, 3), cfg)
    frame.warnings[:0] = warnings
    return frame


def _odometry_frame(poses: list[Mat], stamps: Sequence[float], cfg: FramesConfig, odom: OdometryTrack) -> MapFrame:
    base_from_optical = cfg.base_from_camera_pose() @ BODY_FROM_OPTICAL_POSE
    odom_cams = [p @ base_from_optical for p in odom.poses_at(stamps, max_gap_s=cfg.odom_max_gap_s)]
    al = align_trajectories(poses, odom_cams, method="rotations")  # orientations: robust to short baselines
    odom_from_world = al.dst_from_src
    first = odom_cams[0]
    basis = _level_basis(np.array([0.0, 0.0, 1.0]), first[:3, 2])  # optical z = the camera's forward
    origin = np.array([first[0, 3], first[1, 3], 0.0])
    map_from_odom = make_pose(basis, -basis @ origin)
    warnings = []
    if al.relative > cfg.odom_tolerance:
        warnings.append(f"odometry {odom.source} disagrees with the map: camera centres {al.relative:.1%} of the "
                        f"trajectory's extent apart after Sim(3) (tolerance {cfg.odom_tolerance:.1%}); the scale "
                        "may be wrong")
    figures = {"source": odom.source, "frame_id": odom.frame_id, "child_frame_id": odom.child_frame_id,
               "method": al.method, "cameras": len(poses), "rms_m": al.rms, "relative": al.relative,
               "rotation_rms_deg": al.rotation_rms_deg, "tolerance": cfg.odom_tolerance,
               "agrees": al.relative <= cfg.odom_tolerance}
    return MapFrame(Sim3.from_rigid(map_from_odom).compose(odom_from_world), UpSource.ODOMETRY, ScaleSource.ODOMETRY,
                    map_from_odom, odom.frame_id, figures, None, warnings)


def _prior_frame(poses: list[Mat], xyz: Mat, cfg: FramesConfig) -> MapFrame:
    up = prior_up(poses)
    basis = _level_basis(up, poses[0][:3, 2])
    c0 = poses[0][:3, 3]
    rotate = Sim3(1.0, basis, -basis @ c0)  # first camera at the origin, z up, unit scale
    if cfg.camera_height <= 0:
        return MapFrame(rotate, UpSource.PRIOR_CAMERAS, ScaleSource.NONE)
    centres = np.asarray([p[:3, 3] for p in poses])
    height, pairs = floor_height(xyz, centres, up)
    floor = {"pairs": pairs, "camera_height_world": height, "camera_height_m": cfg.camera_height}
    if pairs < FLOOR_MIN_POINTS or height <= 0:
        why = (f"frames.camera_height {cfg.camera_height:g} m not used: the map has {pairs} points steeply below "
               f"the cameras (expected at least {FLOOR_MIN_POINTS}); the scale stays the prior's")
        return MapFrame(rotate, UpSource.PRIOR_CAMERAS, ScaleSource.NONE, floor=floor, warnings=[why])
    s = cfg.camera_height / height
    mean_height = float(np.mean((centres - c0) @ up))  # the cameras' mean height over the first one
    lift = np.array([0.0, 0.0, cfg.camera_height - s * mean_height])  # the floor at z = 0
    scaled = Sim3(s, basis, -s * basis @ c0 + lift)
    return MapFrame(scaled, UpSource.PRIOR_CAMERAS, ScaleSource.CAMERA_HEIGHT, floor=floor)
