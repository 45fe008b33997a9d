<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>panoimager_ros</name>
  <version>0.1.0</version>
  <description>SfM-free panoramic mapping fallback: buffers a few 360-degree panoramas when SLAM cannot
    initialise, and builds a refined map (poses, point cloud, 3D Gaussians) with the PanoImager pipeline.</description>
  <maintainer email="panoimager@example.com">PanoImager maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-opencv</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- not in rosdep's default keys: installed with pip (see README) -->
  <exec_depend>python3-torch-pip</exec_depend>
  <exec_depend>python3-rosbags-pip</exec_depend>
  <exec_depend>python3-plyfile-pip</exec_depend>

  <!-- No ament_copyright / ament_flake8 / ament_pep257: the style is held by ruff (pycodestyle,
       pyflakes, pydocstyle and more) and mypy, configured in pyproject.toml and run by `make test`
       before pytest. The ament linters are ROS apt packages, not installable in the pip venv CI
       uses, and flake8 / pep257 defaults (79-99 columns, pep257 conventions) would contradict the
       project's own settings. -->
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
