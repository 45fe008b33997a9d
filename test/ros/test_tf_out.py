"""panoimager_ros.ros.tf_out: /tf by tf2_ros, else a tf2_msgs publisher, else one warning and nothing."""

from __future__ import annotations

import builtins
from typing import Any

import numpy as np
import pytest

pytest.importorskip("rclpy")
pytest.importorskip("geometry_msgs.msg")

from panoimager_ros.ros.tf_out import TF_TOPIC, TfOut

MAP_FROM_ODOM = np.array([[0.0, -1.0, 0.0, 1.5], [1.0, 0.0, 0.0, -0.5], [0.0, 0.0, 1.0, 0.2], [0, 0, 0, 1.0]])


class FakeNode:
    def __init__(self) -> None:
        self.published: list[Any] = []
        self.topics: list[str] = []

    def create_publisher(self, cls: type, topic: str, qos: Any) -> Any:
        self.topics.append(topic)
        node = self

        class Pub:
            def publish(self, msg: Any) -> None:
                node.published.append(msg)

        return Pub()


def _without(monkeypatch, *names: str) -> None:
    real = builtins.__import__

    def fake(name: str, *args: Any, **kwargs: Any) -> Any:
        if name.split(".")[0] in names:
            raise ImportError(f"no {name}")
        return real(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", fake)


def test_without_tf2_ros_a_tf2_msgs_publisher_sends_the_transform(monkeypatch) -> None:
    pytest.importorskip("tf2_msgs.msg", reason="tf2_msgs is not built (tools/build_ros_interfaces.py)")
    from msg_adapters.poses import transform_msg_to_matrix

    _without(monkeypatch, "tf2_ros")
    node, warnings = FakeNode(), []
    tf = TfOut(node, warnings.append)
    assert tf.mode == "tf2_msgs" and node.topics == [TF_TOPIC] and warnings == []
    assert tf.send([(MAP_FROM_ODOM, "panoimager_map", "odom", 12.25)])
    (msg,) = node.published
    (ts,) = msg.transforms
    assert (ts.header.frame_id, ts.child_frame_id) == ("panoimager_map", "odom")
    assert (ts.header.stamp.sec, ts.header.stamp.nanosec) == (12, 250_000_000)
    np.testing.assert_allclose(transform_msg_to_matrix(ts), MAP_FROM_ODOM, atol=1e-12)
    assert not tf.send([])  # nothing to send


def test_without_either_one_warning_and_no_tf(monkeypatch) -> None:
    _without(monkeypatch, "tf2_ros", "tf2_msgs")
    node, warnings = FakeNode(), []
    tf = TfOut(node, warnings.append)
    assert tf.mode == "none" and len(warnings) == 1 and "no TF is broadcast" in warnings[0]
    assert not tf.send([(MAP_FROM_ODOM, "panoimager_map", "odom", 1.0)]) and node.published == []
