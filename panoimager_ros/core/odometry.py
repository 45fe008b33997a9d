"""A robot's odometry as a time series, and its pose at the panoramas' stamps (ROS-free).

An :class:`OdometryTrack` holds ``odom_from_base`` poses (the ``nav_msgs/Odometry`` pose: the
child frame, usually ``base_link``, in the ``header.frame_id`` frame, usually ``odom``) at sorted
stamps. :meth:`OdometryTrack.pose_at` interpolates between the two samples around a stamp:
position linearly, rotation by slerp. A stamp outside the track (beyond ``max_extrapolation_s``)
or inside a gap longer than ``max_gap_s`` is refused with :class:`OdometryError`, never guessed.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from panoimager_ros.core.errors import InputError
from panoimager_ros.geometry.se3 import make_pose, quat_wxyz_to_matrix, slerp_quat_wxyz

Mat = NDArray[np.float64]

MAX_GAP_S = 1.0  # default: interpolate only between samples at most this far apart
MAX_EXTRAPOLATION_S = 0.05  # default: a stamp this close outside the track takes the end sample


class OdometryError(InputError):
    """The odometry cannot give a pose at a stamp (empty track, outside it, in a gap)."""


@dataclass(frozen=True)
class OdometryTrack:
    """``odom_from_base`` poses at sorted stamps."""

    stamps: Mat  # (N,) float64 seconds, strictly increasing
    positions: Mat  # (N, 3) base origin in the odometry frame
    quats_wxyz: Mat  # (N, 4) unit quaternions of odom_from_base, scalar first
    frame_id: str = "odom"  # the odometry frame (the message's header.frame_id)
    child_frame_id: str = "base_link"  # the moving frame (the message's child_frame_id)
    source: str = "odometry"  # where it came from, for errors (topic name)

    @classmethod
    def from_samples(cls, stamps: ArrayLike, positions: ArrayLike, quats_wxyz: ArrayLike, frame_id: str = "odom",
                     child_frame_id: str = "base_link", source: str = "odometry") -> OdometryTrack:
        """A track from unsorted samples; duplicates of a stamp keep the last one; errors name ``source``."""
        t = np.asarray(stamps, dtype=np.float64).reshape(-1)
        p = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
        q = np.asarray(quats_wxyz, dtype=np.float64).reshape(-1, 4)
        if not len(t) == len(p) == len(q):
            raise OdometryError(source, f"expected one position and quaternion per stamp, got {len(t)} stamps, "
                                        f"{len(p)} positions, {len(q)} quaternions")
        if len(t) == 0:
            raise OdometryError(source, "expected at least one odometry message, got none")
        norms = np.linalg.norm(q, axis=1)
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(p)) and np.all(np.isfinite(q))) or np.any(norms < 1e-9):
            raise OdometryError(source, "expected finite stamps, positions and non-zero quaternions")
        order = np.argsort(t, kind="stable")
        t, p, q = t[order], p[order], q[order] / norms[order, None]
        keep = np.append(np.diff(t) > 0, True)  # the last of equal stamps
        return cls(t[keep], p[keep], q[keep], frame_id, child_frame_id, source)

    def __len__(self) -> int:
        """Number of samples."""
        return int(len(self.stamps))

    def pose_at(self, stamp: float, max_gap_s: float = MAX_GAP_S,
                max_extrapolation_s: float = MAX_EXTRAPOLATION_S) -> Mat:
        """``odom_from_base`` (4, 4) at ``stamp`` seconds (position linear, rotation slerp)."""
        t = self.stamps
        s = float(stamp)
        if s < t[0] - max_extrapolation_s or s > t[-1] + max_extrapolation_s:
            raise OdometryError(f"{self.source} at stamp {s:.3f}",
                                f"expected a stamp within the odometry's {t[0]:.3f}-{t[-1]:.3f} s")
        k = int(np.searchsorted(t, s))
        if k == 0 or k == len(t):
            j = 0 if k == 0 else len(t) - 1
            return make_pose(quat_wxyz_to_matrix(self.quats_wxyz[j]), self.positions[j])
        t0, t1 = t[k - 1], t[k]
        if t1 - t0 > max_gap_s:
            raise OdometryError(f"{self.source} at stamp {s:.3f}",
                                f"expected odometry samples at most {max_gap_s:g} s apart around it, got a "
                                f"{t1 - t0:.3f} s gap")
        a = (s - t0) / (t1 - t0)
        pos = (1.0 - a) * self.positions[k - 1] + a * self.positions[k]
        q = slerp_quat_wxyz(self.quats_wxyz[k - 1], self.quats_wxyz[k], a)
        return make_pose(quat_wxyz_to_matrix(q), pos)

    def poses_at(self, stamps: Sequence[float], max_gap_s: float = MAX_GAP_S,
                 max_extrapolation_s: float = MAX_EXTRAPOLATION_S) -> list[Mat]:
        """``pose_at`` for each stamp."""
        return [self.pose_at(s, max_gap_s, max_extrapolation_s) for s in stamps]
