"""panoimager_ros: SfM-free panoramic mapping fallback (PanoImager pipeline) for ROS 2.

The core (geometry, prior, completion, splat, pipeline) is ROS-free; only
``node`` and ``replay`` import rclpy.
"""

__version__ = "0.1.0"
