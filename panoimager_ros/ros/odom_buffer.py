"""The robot's odometry as the node receives it: a bounded, thread-safe buffer of samples (ROS-free).

The node's ``odom_topic`` subscription hands each ``nav_msgs/Odometry`` to :meth:`OdometryBuffer.add`;
a job takes :meth:`OdometryBuffer.track` (an :class:`~panoimager_ros.core.odometry.OdometryTrack`)
when it starts, so each keyframe gets its odometry pose at its own image stamp (interpolated,
core/odometry.py). Samples older than ``max_age_s`` behind the newest one are dropped (a keyframe
buffer spans minutes at most), and at most ``max_samples`` are kept.
"""

from __future__ import annotations

import threading
from collections import deque
from typing import Any

import numpy as np

from panoimager_ros.core.odometry import OdometryTrack
from panoimager_ros.io.odometry import odometry_msg_sample

MAX_AGE_S = 900.0  # samples kept behind the newest one (s)
MAX_SAMPLES = 50_000  # ~40 min at 20 Hz


class OdometryBuffer:
    """The latest odometry samples of one topic (see the module docstring)."""

    def __init__(self, topic: str, max_age_s: float = MAX_AGE_S, max_samples: int = MAX_SAMPLES) -> None:
        self.topic = topic
        self.max_age_s = float(max_age_s)
        self._samples: deque[tuple[float, np.ndarray, np.ndarray]] = deque(maxlen=max_samples)
        self._frames = ("odom", "base_link")
        self._lock = threading.Lock()
        self.rejected = 0  # messages without a usable pose (non-finite, zero quaternion)

    def add(self, msg: Any) -> None:
        """One nav_msgs/Odometry (rclpy or rosbags class); a malformed one is counted, not kept."""
        stamp, pos, quat = odometry_msg_sample(msg)
        if not (np.isfinite(stamp) and np.all(np.isfinite(pos)) and np.all(np.isfinite(quat))
                and np.linalg.norm(quat) > 1e-9):
            self.rejected += 1
            return
        with self._lock:
            self._samples.append((stamp, pos, quat))
            self._frames = (str(msg.header.frame_id) or "odom", str(msg.child_frame_id) or "base_link")
            newest = max(self._samples[-1][0], stamp)
            while self._samples and self._samples[0][0] < newest - self.max_age_s:
                self._samples.popleft()

    def __len__(self) -> int:
        """Samples held."""
        with self._lock:
            return len(self._samples)

    def track(self) -> OdometryTrack | None:
        """The samples as a track (sorted, duplicates dropped), or None before the first one."""
        with self._lock:
            samples = list(self._samples)
            frame_id, child = self._frames
        if not samples:
            return None
        stamps, positions, quats = zip(*samples)
        return OdometryTrack.from_samples(stamps, positions, quats, frame_id, child, self.topic)
