"""panoimager_ros.ros.odom_buffer: the node's odometry samples, bounded, as a track for a job (ROS-free)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from panoimager_ros.ros.odom_buffer import OdometryBuffer


def odom_msg(stamp: float, x: float, yaw: float = 0.0, frame: str = "odom", child: str = "base_link",
             w: float | None = None) -> SimpleNamespace:
    """A nav_msgs/Odometry look-alike (the fields the buffer reads)."""
    sec = int(np.floor(stamp))
    q = SimpleNamespace(w=np.cos(yaw / 2) if w is None else w, x=0.0, y=0.0, z=np.sin(yaw / 2))
    pose = SimpleNamespace(position=SimpleNamespace(x=x, y=0.0, z=0.0), orientation=q)
    header = SimpleNamespace(stamp=SimpleNamespace(sec=sec, nanosec=int(round((stamp - sec) * 1e9))), frame_id=frame)
    return SimpleNamespace(header=header, child_frame_id=child, pose=SimpleNamespace(pose=pose))


def test_samples_become_a_track_with_the_messages_frames() -> None:
    buf = OdometryBuffer("/robot/odom")
    assert buf.track() is None and len(buf) == 0
    for i in (2, 0, 1):  # out of order: the track sorts them
        buf.add(odom_msg(100.0 + i, x=0.5 * i, yaw=0.1 * i, frame="wheel_odom", child="base_footprint"))
    track = buf.track()
    assert track is not None and len(track) == 3 and list(track.stamps) == [100.0, 101.0, 102.0]
    assert (track.frame_id, track.child_frame_id, track.source) == ("wheel_odom", "base_footprint", "/robot/odom")
    np.testing.assert_allclose(track.pose_at(101.5)[:3, 3], [0.75, 0.0, 0.0], atol=1e-9)  # interpolated


def test_old_and_malformed_samples_are_dropped() -> None:
    buf = OdometryBuffer("odom", max_age_s=10.0, max_samples=100)
    for i in range(30):
        buf.add(odom_msg(float(i), x=float(i)))
    track = buf.track()
    assert track is not None and track.stamps[0] == pytest.approx(19.0) and track.stamps[-1] == 29.0
    buf.add(odom_msg(30.0, x=np.nan))
    buf.add(odom_msg(31.0, x=1.0, w=0.0, yaw=0.0))  # zero quaternion
    assert buf.rejected == 2 and len(buf) == 11
    small = OdometryBuffer("odom", max_samples=5)
    for i in range(8):
        small.add(odom_msg(float(i), x=0.0))
    assert len(small) == 5
