"""Launch the panoimager node with the package's parameter file (for real ROS 2 installs).

    ros2 launch panoimager_ros panoimager.launch.py                      # Fast DDS defaults
    ros2 launch panoimager_ros panoimager.launch.py large_messages:=true  # config/fastdds_large_messages.xml

``large_messages:=true`` loads the package's Fast DDS profile for the node only: the camera
driver or bag player must load it too (``FASTRTPS_DEFAULT_PROFILES_FILE``, see README.md).
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch.actions import DeclareLaunchArgument, SetEnvironmentVariable
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from launch import LaunchDescription


def generate_launch_description() -> LaunchDescription:
    """The node with config/panoimager.yaml and the Fast DDS profile for large messages."""
    share = get_package_share_directory("panoimager_ros")
    params = os.path.join(share, "config", "panoimager.yaml")
    profile = os.path.join(share, "config", "fastdds_large_messages.xml")
    return LaunchDescription([
        DeclareLaunchArgument("large_messages", default_value="false",
                              description="load config/fastdds_large_messages.xml (SHM segment for large images)"),
        SetEnvironmentVariable("FASTRTPS_DEFAULT_PROFILES_FILE", profile,
                               condition=IfCondition(LaunchConfiguration("large_messages"))),
        Node(package="panoimager_ros", executable="panoimager_node", name="panoimager",
             parameters=[params], output="screen"),
    ])
