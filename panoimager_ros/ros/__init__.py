"""The ROS 2 side: the node, its rclpy-free logic, the job process and the bag replayer."""
