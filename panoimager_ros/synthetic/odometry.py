"""A robot's odometry made from a capture's ground truth, for the frames and scale benchmarks and tests.

The odometry's child frame is the panorama camera's REP-103 body frame (``base_from_camera`` =
identity); its frame starts at the first camera's pose (a level camera, so z stays up), as a
wheel odometry does. Samples come at ``rate_hz``, offset from the image stamps, interpolated along
the ground-truth poses (position linear, rotation slerp), with optional Gaussian noise.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from panoimager_ros.core.odometry import OdometryTrack
from panoimager_ros.geometry.se3 import (
    OPTICAL_FROM_BODY,
    axis_angle_to_matrix,
    invert_pose,
    make_pose,
    matrix_to_quat_wxyz,
)

SAMPLE_OFFSET_S = 0.013  # odometry samples fall between image stamps, not on them
MARGIN_S = 0.2  # samples start this long before the first image and end after the last


def odometry_from_gt(world_from_cams: Sequence[np.ndarray], stamps: Sequence[float], rate_hz: float = 20.0,
                     noise_m: float = 0.0, noise_deg: float = 0.0, seed: int = 0) -> OdometryTrack:
    """odom_from_base samples of ground-truth world_from_cam (4, 4, optical) poses at ``stamps``."""
    bases = [np.asarray(p, np.float64) @ make_pose(OPTICAL_FROM_BODY, np.zeros(3)) for p in world_from_cams]
    odom_from_world = invert_pose(bases[0])
    gt = OdometryTrack.from_samples(
        stamps, [(odom_from_world @ b)[:3, 3] for b in bases],
        [matrix_to_quat_wxyz((odom_from_world @ b)[:3, :3]) for b in bases], source="ground truth")
    t = np.arange(stamps[0] - MARGIN_S + SAMPLE_OFFSET_S, stamps[-1] + MARGIN_S, 1.0 / rate_hz)
    rng = np.random.default_rng(seed)
    positions, quats = [], []
    for s in t:
        pose = gt.pose_at(float(s), max_gap_s=np.inf, max_extrapolation_s=np.inf)
        turn = axis_angle_to_matrix(rng.normal(0.0, np.radians(noise_deg), 3)) if noise_deg > 0 else np.eye(3)
        positions.append(pose[:3, 3] + (rng.normal(0.0, noise_m, 3) if noise_m > 0 else 0.0))
        quats.append(matrix_to_quat_wxyz(turn @ pose[:3, :3]))
    return OdometryTrack.from_samples(t, positions, quats, "odom", "base_link", "synthetic odometry")
