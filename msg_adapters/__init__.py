"""Conversions between ROS 2 messages (rclpy or rosbags classes) and numpy."""
