"""panoimager_ros: SfM-free panoramic mapping fallback (PanoImager pipeline) for ROS 2.

The core (geometry, prior, completion, splat, pipeline) is ROS-free; only
``node`` and ``replay`` import rclpy.
"""

import os as _os

# Our numpy work is many tall-skinny products ((N, 3) @ (3, 3)); OpenBLAS's threading makes
# them ~10x slower on small shared machines. A user's explicit setting wins.
_os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

__version__ = "0.1.0"
