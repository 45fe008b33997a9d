"""Read a robot's ``nav_msgs/msg/Odometry`` from a rosbag2 bag into an OdometryTrack (ROS-free).

Each message gives one sample at its header stamp: the pose of ``child_frame_id`` in
``header.frame_id`` (``odom_from_base``). ``panoimager refine --odom-topic`` uses it to give the
map metric scale and gravity (pipeline/map_frame.py). :func:`odometry_msg_sample` is shared with the
node, whose rclpy messages have the same fields.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from panoimager_ros.core.errors import InputError
from panoimager_ros.core.odometry import OdometryTrack
from panoimager_ros.io.bag_io import open_bag

ODOMETRY_TYPE = "nav_msgs/msg/Odometry"


def odometry_msg_sample(msg: Any) -> tuple[float, np.ndarray, np.ndarray]:
    """(stamp s, position (3,), quat_wxyz (4,)) of one nav_msgs/Odometry (rosbags or rclpy class)."""
    stamp = float(msg.header.stamp.sec) + 1e-9 * float(msg.header.stamp.nanosec)
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    return stamp, np.array([p.x, p.y, p.z], np.float64), np.array([q.w, q.x, q.y, q.z], np.float64)


def read_odometry(path: str | Path, topic: str) -> OdometryTrack:
    """Every ``nav_msgs/msg/Odometry`` message on ``topic`` in the bag at ``path``, as a track."""
    p = Path(path)
    reader = open_bag(p)
    try:
        conns = [c for c in reader.connections if c.topic == topic]
        if not conns:
            have = sorted({c.topic for c in reader.connections if c.msgtype == ODOMETRY_TYPE}) or ["none"]
            raise InputError(f"--odom-topic {topic}", f"not in bag {p}; odometry topics there: {', '.join(have)}")
        if conns[0].msgtype != ODOMETRY_TYPE:
            raise InputError(f"--odom-topic {topic}", f"has type {conns[0].msgtype}; expected {ODOMETRY_TYPE}")
        stamps, positions, quats = [], [], []
        frame_id = child = ""
        try:
            for conn, _t, raw in reader.messages(connections=conns):
                msg = reader.deserialize(raw, conn.msgtype)
                s, pos, q = odometry_msg_sample(msg)
                stamps.append(s)
                positions.append(pos)
                quats.append(q)
                frame_id, child = str(msg.header.frame_id), str(msg.child_frame_id)
        except Exception as exc:
            raise InputError(str(p), f"bag is truncated or corrupt while reading {topic}: {exc}") from exc
    finally:
        reader.close()
    return OdometryTrack.from_samples(stamps, positions, quats, frame_id or "odom", child or "base_link", topic)
