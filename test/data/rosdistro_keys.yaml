# How package.xml's keys resolve for ROS 2 jazzy on ubuntu noble
# (ros/rosdistro: jazzy/distribution.yaml, rosdep/base.yaml, rosdep/python.yaml).
# Written by tools/rosdep_snapshot.py; checked by test/test_package_xml.py.
ros_packages:
  ament_index_python: 1.8.4-1
  builtin_interfaces: 2.0.4-1
  diagnostic_msgs: 5.3.8-1
  geometry_msgs: 5.3.8-1
  launch: 3.4.11-1
  launch_ros: 0.26.12-1
  nav_msgs: 5.3.8-1
  rcl_interfaces: 2.0.4-1
  rclpy: 7.1.11-1
  rosgraph_msgs: 2.0.4-1
  sensor_msgs: 5.3.8-1
  std_msgs: 5.3.8-1
  std_srvs: 5.3.8-1
  tf2_msgs: 0.36.22-1
  tf2_ros_py: 0.36.22-1
rosdistro_commit: 8468e88ccd523427f9131e39d2af0938f1c298b2
system:
  ninja-build:
  - ninja-build
  python3-dev:
  - python3-dev
  python3-numpy:
  - python3-numpy
  python3-opencv:
  - python3-opencv
  python3-pytest:
  - python3-pytest
  python3-scipy:
  - python3-scipy
  python3-torch:
  - python3-torch
  python3-yaml:
  - python3-yaml
unresolved: []
