"""Launch the panoimager node (for real ROS 2 installs).

    ros2 launch panoimager_ros panoimager.launch.py
    ros2 launch panoimager_ros panoimager.launch.py namespace:=robot1 use_sim_time:=true log_level:=debug
    ros2 launch panoimager_ros panoimager.launch.py params_file:=/path/to/my_panoimager.yaml
    ros2 launch panoimager_ros panoimager.launch.py large_messages:=true  # config/fastdds_large_messages.xml

Arguments: ``namespace`` (the node and its relative topics live there: ``/robot1/camera/pano/image_raw``,
``/robot1/panoimager/cloud``), ``params_file`` (default: the package's config/panoimager.yaml, keyed ``/**``
so it applies in any namespace), ``use_sim_time`` (the ROS clock follows ``/clock``, e.g.
``panoimager_replay BAG --clock``), ``log_level`` (debug, info, warn, error, fatal) and ``large_messages``.

``large_messages:=true`` sets ``FASTRTPS_DEFAULT_PROFILES_FILE`` in the node's own environment only, so a
launch file that includes this one keeps its environment; the camera driver or bag player must load the
profile too (``FASTRTPS_DEFAULT_PROFILES_FILE``, see README.md).
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.launch_context import LaunchContext
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue

from launch import LaunchDescription

PACKAGE = "panoimager_ros"
LOG_LEVELS = ["debug", "info", "warn", "error", "fatal"]
BOOLEANS = ["true", "false", "True", "False"]


def node_action(context: LaunchContext) -> list[Node]:
    """The node, with the Fast DDS profile in its own environment when ``large_messages`` is true."""
    profile = os.path.join(get_package_share_directory(PACKAGE), "config", "fastdds_large_messages.xml")
    large = LaunchConfiguration("large_messages").perform(context).lower() == "true"
    return [Node(package=PACKAGE, executable="panoimager_node", name="panoimager",
                 namespace=LaunchConfiguration("namespace"),
                 parameters=[LaunchConfiguration("params_file"),
                             {"use_sim_time": ParameterValue(LaunchConfiguration("use_sim_time"), value_type=bool)}],
                 ros_arguments=["--log-level", LaunchConfiguration("log_level")],
                 additional_env={"FASTRTPS_DEFAULT_PROFILES_FILE": profile} if large else None,
                 output="screen", emulate_tty=True)]


def generate_launch_description() -> LaunchDescription:
    """The launch arguments, then the node."""
    params = os.path.join(get_package_share_directory(PACKAGE), "config", "panoimager.yaml")
    return LaunchDescription([
        DeclareLaunchArgument("namespace", default_value="",
                              description="namespace of the node and its relative topics (e.g. robot1)"),
        DeclareLaunchArgument("params_file", default_value=params,
                              description="parameter file of the node (keyed /** or by the node's name)"),
        DeclareLaunchArgument("use_sim_time", default_value="false", choices=BOOLEANS,
                              description="use the /clock topic as the ROS clock (bags replayed with --clock)"),
        DeclareLaunchArgument("log_level", default_value="info", choices=LOG_LEVELS,
                              description="the node's logging level"),
        DeclareLaunchArgument("large_messages", default_value="false", choices=BOOLEANS,
                              description="load config/fastdds_large_messages.xml in the node (SHM for large images)"),
        OpaqueFunction(function=node_action),
    ])
