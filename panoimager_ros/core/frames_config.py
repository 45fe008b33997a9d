"""The published map frame's configuration (``frames.*``) and where its up and scale came from.

The estimation itself is pipeline/map_frame.py; this module is what the config tree, the node's
parameters and the reports import.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from panoimager_ros.core.errors import ConfigError
from panoimager_ros.geometry.se3 import make_pose, quat_wxyz_to_matrix, quat_xyzw_to_wxyz

Mat = NDArray[np.float64]


class UpSource(enum.Enum):
    """Where the map's z axis (gravity) came from."""

    ODOMETRY = "odometry"  # the odometry frame's z (REP-105: odom is gravity-aligned)
    PRIOR_CAMERAS = "prior_cameras"  # mean up axis of the registered panoramas (the upright prior)


class ScaleSource(enum.Enum):
    """Where the map's scale came from."""

    ODOMETRY = "odometry"  # Sim(3) alignment to the odometry's camera centres (metres)
    CAMERA_HEIGHT = "camera_height"  # the floor below the cameras at frames.camera_height metres
    NONE = "none"  # the prior's own scale (arbitrary units)


@dataclass
class FramesConfig:
    """``frames``: the published map frame, its scale and the camera's extrinsic."""

    camera_height: float = 0.0  # metres of the cameras above the floor they see (0 = unknown): scale without odometry
    base_from_camera: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)  # camera in odom child: xyz, qxyzw
    odom_tolerance: float = 0.05  # camera-centre RMS / extent after Sim(3) above which odometry disagrees
    odom_max_gap_s: float = 1.0  # odometry samples around an image stamp may be at most this far apart

    def __post_init__(self) -> None:  # validated on construction (and by config_tree.revalidate)
        self.validate()

    def validate(self) -> None:
        """Range checks of every field."""
        if not np.isfinite(self.camera_height) or self.camera_height < 0:
            raise ConfigError("frames.camera_height", f"must be >= 0 metres (0 = unknown), got {self.camera_height}")
        b = tuple(self.base_from_camera)
        if len(b) != 7 or not np.all(np.isfinite(b)) or np.linalg.norm(b[3:]) < 1e-9:
            raise ConfigError("frames.base_from_camera", f"must be 7 finite numbers 'tx ty tz qx qy qz qw' with a "
                                                         f"non-zero quaternion, got {list(b)}")
        if not self.odom_tolerance > 0:
            raise ConfigError("frames.odom_tolerance", f"must be > 0, got {self.odom_tolerance}")
        if not self.odom_max_gap_s > 0:
            raise ConfigError("frames.odom_max_gap_s", f"must be > 0 s, got {self.odom_max_gap_s}")

    def base_from_camera_pose(self) -> Mat:
        """(4, 4) base_from_camera (camera REP-103 body frame in the odometry child frame)."""
        b = np.asarray(self.base_from_camera, dtype=np.float64)
        return make_pose(quat_wxyz_to_matrix(quat_xyzw_to_wxyz(b[3:])), b[:3])
