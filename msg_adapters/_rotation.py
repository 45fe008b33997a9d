"""The rotation arithmetic of the pose messages, so that msg_adapters needs nothing of panoimager_ros.

The same formulas as panoimager_ros/geometry/se3.py (test/msg_adapters/test_poses.py checks
that both agree bit for bit): ``quat_xyzw`` is the ROS order, ``quat_wxyz`` scalar first.
"""

from __future__ import annotations

import numpy as np

# rotation taking OPTICAL-frame coordinates (x right, y down, z forward) to REP-103 BODY (x forward, y left, z up)
BODY_FROM_OPTICAL: np.ndarray = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
OPTICAL_FROM_BODY: np.ndarray = BODY_FROM_OPTICAL.T.copy()


def make_pose(rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """(3, 3) rotation and (3,) translation -> (4, 4) rigid transform."""
    m = np.eye(4)
    m[:3, :3] = rotation
    m[:3, 3] = np.asarray(translation, dtype=np.float64).reshape(3)
    return m


def quat_xyzw_to_matrix(q_xyzw: np.ndarray) -> np.ndarray:
    """Quaternion, scalar last (x, y, z, w), normalised here -> (3, 3) rotation."""
    q = np.asarray(q_xyzw, dtype=np.float64)
    q_wxyz = np.concatenate([q[..., 3:], q[..., :3]], axis=-1)
    w, x, y, z = q_wxyz / np.linalg.norm(q_wxyz)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def matrix_to_quat_xyzw(r: np.ndarray) -> np.ndarray:
    """(3, 3) rotation -> unit quaternion (x, y, z, w) with w >= 0."""
    m = np.asarray(r, dtype=np.float64)
    tr = np.trace(m)
    if tr > 0:
        s = np.sqrt(tr + 1.0) * 2
        q = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        q = [(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s]
    elif m[1, 1] > m[2, 2]:
        s = np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        q = [(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s]
    else:
        s = np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        q = [(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s]
    q_wxyz = np.array(q)
    q_wxyz /= np.linalg.norm(q_wxyz)
    q_wxyz = -q_wxyz if q_wxyz[0] < 0 else q_wxyz
    return np.concatenate([q_wxyz[1:], q_wxyz[:1]])


def optical_to_body_pose(world_from_optical: np.ndarray) -> np.ndarray:
    """world_from_optical (4, 4) -> world_from_body (4, 4), REP-103 body axes."""
    return world_from_optical @ make_pose(OPTICAL_FROM_BODY, np.zeros(3))


def body_to_optical_pose(world_from_body: np.ndarray) -> np.ndarray:
    """world_from_body (4, 4) -> world_from_optical (4, 4)."""
    return world_from_body @ make_pose(BODY_FROM_OPTICAL, np.zeros(3))
