"""Launch the panoimager node with the package's parameter file (for real ROS 2 installs)."""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch_ros.actions import Node


def generate_launch_description() -> LaunchDescription:
    params = os.path.join(get_package_share_directory("panoimager_ros"), "config", "panoimager.yaml")
    return LaunchDescription([
        Node(package="panoimager_ros", executable="panoimager_node", name="panoimager",
             parameters=[params], output="screen"),
    ])
