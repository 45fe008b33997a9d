"""panoimager_ros: SfM-free panoramic mapping fallback (PanoImager pipeline) for ROS 2.

Packages by layer (docs/DEVELOPING.md has the map): ``core`` (data, errors, config, the
pipeline), ``io`` (files in and out), the stages ``geometry``, ``prior``, ``completion`` and
``splat``, ``ros`` (the node and the replayer: the only product package that imports rclpy),
``synthetic`` (ground-truth scenes) and ``eval`` (metrics and benchmarks). ``cli`` and ``demo``
are the entry points of the ``panoimager`` command and ``make demo``.
"""

import os as _os

# Our numpy work is many tall-skinny products ((N, 3) @ (3, 3)); OpenBLAS's threading makes
# them ~10x slower on small shared machines. A user's explicit setting wins.
_os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

__version__ = "0.1.0"
