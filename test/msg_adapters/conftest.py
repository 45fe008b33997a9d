"""Message-class families shared by the adapter tests: rclpy classes and rosbags classes."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def typestore():
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


@pytest.fixture(params=["rclpy", "rosbags"])
def family(request, typestore):
    """A function type_name -> class of the family under test."""
    if request.param == "rosbags":
        return lambda name: typestore.types[name]
    pytest.importorskip("rclpy")
    from msg_adapters._ros import rclpy_class

    return rclpy_class
