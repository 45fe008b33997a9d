"""Tests of panoimager_ros/ros/replay_checks.py and the type guard of msg_adapters._ros.rclpy_class."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from panoimager_ros.ros.replay_checks import message_type_problem, publishable_topics, topic_name_problem

NAMES = ["/a", "/a/b", "/a_b", "/_a", "/a__b", "/A9_z", "/tf_static", "/camera/pano/image_raw",
         "/1a", "/a/1b", "a", "/a/", "//a", "/a//b", "/bad topic!", "/\u00e4", "/", "/a~", "/{x}", "/a" * 130]


@pytest.mark.parametrize("name", NAMES)
def test_topic_names_agree_with_rclpy(name) -> None:
    """Our ROS-free check says what rclpy's validator says (where rclpy is installed)."""
    validator = pytest.importorskip("rclpy.validate_full_topic_name")
    from rclpy.exceptions import InvalidTopicNameException

    try:
        validator.validate_full_topic_name(name)
        rclpy_ok = True
    except InvalidTopicNameException:
        rclpy_ok = False
    assert (topic_name_problem(name) is None) == rclpy_ok, topic_name_problem(name)


def test_known_types_only() -> None:
    assert message_type_problem("sensor_msgs/msg/Image") is None
    assert message_type_problem("rosgraph_msgs/msg/Clock") is None
    assert "not a known" in message_type_problem("this/msg/Zen")
    assert "pkg/msg/Name" in message_type_problem("os")
    assert "pkg/msg/Name" in message_type_problem("../x/msg/Y")
    ok, skipped = publishable_topics({"/cam": "sensor_msgs/msg/Image", "/z": "this/msg/Zen", "/bad name": "std_msgs/msg/String"})
    assert ok == {"/cam": "sensor_msgs/msg/Image"} and len(skipped) == 2
    assert any("/z" in s and "this/msg/Zen" in s for s in skipped) and any("topic name" in s for s in skipped)


NO_IMPORT = """
import sys
from msg_adapters._ros import rclpy_class
from msg_adapters.errors import MessageError
try:
    rclpy_class("this/msg/Zen")
except MessageError as exc:
    print("refused:", exc)
print("imported this:", "this" in sys.modules)
"""


def test_rclpy_class_never_imports_an_unknown_package() -> None:
    repo = str(Path(__file__).resolve().parents[2])
    proc = subprocess.run([sys.executable, "-c", NO_IMPORT], capture_output=True, text=True, timeout=120,
                          env={**os.environ, "PYTHONPATH": repo})
    assert "refused: message type 'this/msg/Zen'" in proc.stdout and "imported this: False" in proc.stdout
    assert "Beautiful is better" not in proc.stdout + proc.stderr
