<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>panoimager_ros</name>
  <version>0.1.0</version>
  <description>SfM-free panoramic mapping fallback: buffers a few 360-degree panoramas when SLAM cannot
    initialise, and builds a refined map (poses, point cloud, 3D Gaussians) with the PanoImager pipeline.</description>
  <maintainer email="maintainers@panoimager.dev">PanoImager maintainers</maintainer>
  <license>Apache-2.0</license>
  <url type="website">https://panoimager.dev</url>
  <url type="repository">https://panoimager.dev/git/panoimager_ros</url>
  <url type="bugtracker">https://panoimager.dev/issues</url>

  <!-- Every key below resolves with rosdep for Jazzy on Ubuntu noble: the ROS packages are in
       jazzy/distribution.yaml, the system keys have apt rules in rosdep/base.yaml or python.yaml
       (snapshot: test/data/rosdistro_keys.yaml, checked by test/test_package_xml.py; refresh it
       with tools/rosdep_snapshot.py). -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>tf2_msgs</exec_depend>
  <exec_depend>tf2_ros_py</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-opencv</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-torch</exec_depend>
  <!-- the node compiles its C++ rasterizer on first start (into ~/.cache/panoimager/cpp) with torch's
       cpp_extension: ninja and the Python headers (g++ comes with any ROS 2 development install) -->
  <exec_depend>ninja-build</exec_depend>
  <exec_depend>python3-dev</exec_depend>
  <!-- rosbags and plyfile have no apt package and no rosdep rule but pip's: they are not keys here.
       They go into a virtual environment made with venv's system-site-packages option (so it
       sees apt's numpy, OpenCV, SciPy, torch and rclpy) and marked with COLCON_IGNORE, from
       requirements-ros.txt, as the ROS 2 guide "Using Python Packages with ROS 2" describes;
       the README's ROS 2 section gives the steps. -->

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
