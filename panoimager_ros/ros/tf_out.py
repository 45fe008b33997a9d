"""The node's transforms on ``/tf``: tf2_ros where installed, else tf2_msgs directly, else none (one warning).

After a job the node broadcasts ``world_frame_id -> odom`` (the map on the robot's odometry
frame, when the job had odometry; re-sent at each status tick with the current time, as a
localiser's ``map -> odom`` is) and ``world_frame_id -> camera_frame_id`` at the latest
keyframe's stamp (where the rendered image was taken). ``tf2_ros.TransformBroadcaster`` is used
when importable; otherwise a plain ``tf2_msgs/msg/TFMessage`` publisher on ``/tf`` with tf2_ros's
QoS (reliable, volatile, depth 100); with neither, one warning line and no TF.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

from msg_adapters.poses import matrix_to_transform_stamped

TF_TOPIC = "/tf"
TF_QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)


class TfOut:
    """Sends TransformStamped lists on /tf by the best means available (see the module docstring)."""

    def __init__(self, node: Any, warn: Callable[[str], None]) -> None:
        self.mode = "none"  # tf2_ros | tf2_msgs | none
        self._send: Callable[[list[Any]], None] | None = None
        try:
            from tf2_ros import TransformBroadcaster

            broadcaster = TransformBroadcaster(node)
            self._send, self.mode = broadcaster.sendTransform, "tf2_ros"
            return
        except ImportError:
            pass
        try:
            from tf2_msgs.msg import TFMessage
        except ImportError:
            warn("publish_tf: neither tf2_ros nor tf2_msgs can be imported; no TF is broadcast "
                 "(build tf2_msgs: tools/build_ros_interfaces.py)")
            return
        pub = node.create_publisher(TFMessage, TF_TOPIC, TF_QOS)
        self._send, self.mode = (lambda transforms: pub.publish(TFMessage(transforms=transforms))), "tf2_msgs"

    def send(self, transforms: Sequence[tuple[np.ndarray, str, str, float]]) -> bool:
        """Broadcast ``(parent_from_child (4, 4), parent, child, stamp s)`` items; False when TF is unavailable."""
        if self._send is None or not transforms:
            return False
        self._send([matrix_to_transform_stamped(m, parent, child, stamp) for m, parent, child, stamp in transforms])
        return True
