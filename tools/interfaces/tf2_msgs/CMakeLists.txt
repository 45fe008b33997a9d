# tf2_msgs as released for ROS 2 Jazzy (ros2/geometry2, branch jazzy), built from its interface
# text by tools/build_ros_interfaces.py where no ROS install provides it. Upstream's file less
# the linter tests (ament_lint_common is not among the registry's wheels) and the ros1_bridge
# mapping rule.
cmake_minimum_required(VERSION 3.5)
project(tf2_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(geometry_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/TF2Error.msg"
  "msg/TFMessage.msg"
  "srv/FrameGraph.srv"
  "action/LookupTransform.action"
  DEPENDENCIES builtin_interfaces geometry_msgs
)

ament_package()
