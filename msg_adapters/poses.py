"""Core poses (``world_from_cam`` 4x4, camera OPTICAL frame) <-> geometry_msgs / nav_msgs.

Messages carry ``quat_xyzw`` (ROS order). The ``frame`` option says which camera frame the
message pose describes: :attr:`PoseFrame.OPTICAL` (x right, y down, z forward, as in the core)
or :attr:`PoseFrame.BODY_REP103` (x forward, y left, z up), converted with
:func:`msg_adapters._rotation.optical_to_body_pose`.
"""

from __future__ import annotations

import enum
from collections.abc import Sequence
from typing import Any

import numpy as np

from msg_adapters import _rotation as rot
from msg_adapters._ros import make_header, ns_to_stamp, resolve_class, seconds_to_stamp, stamp_to_ns, stamp_to_seconds
from msg_adapters.errors import MessageError

__all__ = [
    "PoseFrame", "matrix_to_pose", "matrix_to_pose_stamped", "matrices_to_pose_array", "matrices_to_path",
    "pose_msg_to_matrix", "pose_array_to_matrices", "path_to_matrices",
    "matrix_to_transform_stamped", "transforms_to_tf_message", "transform_msg_to_matrix",
    "seconds_to_stamp", "ns_to_stamp", "stamp_to_seconds", "stamp_to_ns",
]


class PoseFrame(enum.Enum):
    """Which camera frame a message pose describes."""

    OPTICAL = "optical"  # message pose is world_from_optical (OpenCV camera frame)
    BODY_REP103 = "body_rep103"  # message pose is world_from_body (REP-103 x forward, y left, z up)


def _check_pose(world_from_cam: np.ndarray, name: str = "world_from_cam") -> np.ndarray:
    m = np.asarray(world_from_cam, dtype=np.float64)
    if m.shape != (4, 4) or not np.isfinite(m).all():
        raise MessageError(f"{name} {m.shape}", "a finite (4, 4) rigid transform")
    r = m[:3, :3]
    if not np.allclose(r.T @ r, np.eye(3), atol=1e-4) or np.linalg.det(r) < 0:
        raise MessageError(f"{name} rotation", "an orthonormal (3, 3) rotation with det +1")
    return m


def matrix_to_pose(world_from_cam: np.ndarray, frame: PoseFrame = PoseFrame.OPTICAL,
                   msg_cls: type | None = None) -> Any:
    """world_from_cam (4, 4) optical -> geometry_msgs/Pose in ``frame`` (quat_xyzw)."""
    m = _check_pose(world_from_cam)
    if frame is PoseFrame.BODY_REP103:
        m = rot.optical_to_body_pose(m)
    cls = msg_cls if msg_cls is not None else resolve_class("geometry_msgs/msg/Pose")
    point_cls = resolve_class("geometry_msgs/msg/Point", cls)
    quat_cls = resolve_class("geometry_msgs/msg/Quaternion", cls)
    x, y, z, w = (float(v) for v in rot.matrix_to_quat_xyzw(m[:3, :3]))
    t = m[:3, 3]
    return cls(position=point_cls(x=float(t[0]), y=float(t[1]), z=float(t[2])),
               orientation=quat_cls(x=x, y=y, z=z, w=w))


def matrix_to_pose_stamped(world_from_cam: np.ndarray, frame_id: str, stamp: float | Any = 0.0,
                           frame: PoseFrame = PoseFrame.OPTICAL, msg_cls: type | None = None) -> Any:
    """world_from_cam (4, 4) -> geometry_msgs/PoseStamped with header (frame_id = world frame)."""
    cls = msg_cls if msg_cls is not None else resolve_class("geometry_msgs/msg/PoseStamped")
    pose = matrix_to_pose(world_from_cam, frame, resolve_class("geometry_msgs/msg/Pose", cls))
    return cls(header=make_header(stamp, frame_id, cls), pose=pose)


def matrices_to_pose_array(world_from_cams: Sequence[np.ndarray], frame_id: str, stamp: float | Any = 0.0,
                           frame: PoseFrame = PoseFrame.OPTICAL, msg_cls: type | None = None) -> Any:
    """List of world_from_cam (4, 4) -> geometry_msgs/PoseArray."""
    cls = msg_cls if msg_cls is not None else resolve_class("geometry_msgs/msg/PoseArray")
    pose_cls = resolve_class("geometry_msgs/msg/Pose", cls)
    poses = [matrix_to_pose(m, frame, pose_cls) for m in world_from_cams]
    return cls(header=make_header(stamp, frame_id, cls), poses=poses)


def matrices_to_path(world_from_cams: Sequence[np.ndarray], frame_id: str, stamp: float | Any = 0.0,
                     stamps: Sequence[float] | None = None, frame: PoseFrame = PoseFrame.OPTICAL,
                     msg_cls: type | None = None) -> Any:
    """List of world_from_cam (4, 4) -> nav_msgs/Path; ``stamps`` (seconds) per pose, else ``stamp``."""
    if stamps is not None and len(stamps) != len(world_from_cams):
        raise MessageError(f"path stamps ({len(stamps)})", f"one stamp per pose ({len(world_from_cams)})")
    cls = msg_cls if msg_cls is not None else resolve_class("nav_msgs/msg/Path")
    ps_cls = resolve_class("geometry_msgs/msg/PoseStamped", cls)
    per = list(stamps) if stamps is not None else [stamp] * len(world_from_cams)
    poses = [matrix_to_pose_stamped(m, frame_id, s, frame, ps_cls) for m, s in zip(world_from_cams, per)]
    return cls(header=make_header(stamp, frame_id, cls), poses=poses)


def pose_msg_to_matrix(msg: Any, frame: PoseFrame = PoseFrame.OPTICAL) -> np.ndarray:
    """geometry_msgs/Pose or PoseStamped (pose in ``frame``) -> world_from_cam (4, 4) OPTICAL."""
    pose = msg.pose if hasattr(msg, "pose") and not hasattr(msg, "position") else msg
    if hasattr(pose, "pose") and hasattr(pose, "covariance"):  # PoseWithCovariance
        pose = pose.pose
    q = pose.orientation
    q_xyzw = np.array([q.x, q.y, q.z, q.w], dtype=np.float64)
    if not np.isfinite(q_xyzw).all() or np.linalg.norm(q_xyzw) < 1e-9:
        raise MessageError("pose orientation", f"a finite non-zero quaternion (x, y, z, w), got {q_xyzw.tolist()}")
    p = pose.position
    m = rot.make_pose(rot.quat_xyzw_to_matrix(q_xyzw), np.array([p.x, p.y, p.z]))
    return rot.body_to_optical_pose(m) if frame is PoseFrame.BODY_REP103 else m


def pose_array_to_matrices(msg: Any, frame: PoseFrame = PoseFrame.OPTICAL) -> list[np.ndarray]:
    """geometry_msgs/PoseArray -> list of world_from_cam (4, 4) OPTICAL."""
    return [pose_msg_to_matrix(p, frame) for p in msg.poses]


def path_to_matrices(msg: Any, frame: PoseFrame = PoseFrame.OPTICAL) -> tuple[list[np.ndarray], list[float]]:
    """nav_msgs/Path -> (world_from_cam list (4, 4) OPTICAL, stamps in seconds)."""
    mats = [pose_msg_to_matrix(ps, frame) for ps in msg.poses]
    return mats, [stamp_to_seconds(ps.header.stamp) for ps in msg.poses]


def matrix_to_transform_stamped(parent_from_child: np.ndarray, parent_frame: str, child_frame: str,
                                stamp: float | Any = 0.0, msg_cls: type | None = None) -> Any:
    """A rigid (4, 4) ``parent_from_child`` -> geometry_msgs/TransformStamped (the TF ``parent -> child``).

    TF's transform from ``parent`` to ``child`` is the child frame's pose in the parent: it maps
    child coordinates into parent ones, as ``parent_from_child`` does. No camera convention applies.
    """
    m = _check_pose(parent_from_child, "parent_from_child")
    cls = msg_cls if msg_cls is not None else resolve_class("geometry_msgs/msg/TransformStamped")
    tf_cls = resolve_class("geometry_msgs/msg/Transform", cls)
    vec_cls = resolve_class("geometry_msgs/msg/Vector3", cls)
    quat_cls = resolve_class("geometry_msgs/msg/Quaternion", cls)
    x, y, z, w = (float(v) for v in rot.matrix_to_quat_xyzw(m[:3, :3]))
    t = m[:3, 3]
    transform = tf_cls(translation=vec_cls(x=float(t[0]), y=float(t[1]), z=float(t[2])),
                       rotation=quat_cls(x=x, y=y, z=z, w=w))
    return cls(header=make_header(stamp, parent_frame, cls), child_frame_id=str(child_frame), transform=transform)


def transforms_to_tf_message(transforms: Sequence[Any], msg_cls: type | None = None) -> Any:
    """TransformStamped messages -> tf2_msgs/TFMessage (what ``/tf`` and ``/tf_static`` carry)."""
    cls = msg_cls if msg_cls is not None else resolve_class("tf2_msgs/msg/TFMessage")
    return cls(transforms=list(transforms))


def transform_msg_to_matrix(msg: Any) -> np.ndarray:
    """geometry_msgs/TransformStamped or Transform -> rigid (4, 4) ``parent_from_child``."""
    tf = msg.transform if hasattr(msg, "transform") else msg
    q = tf.rotation
    q_xyzw = np.array([q.x, q.y, q.z, q.w], dtype=np.float64)
    if not np.isfinite(q_xyzw).all() or np.linalg.norm(q_xyzw) < 1e-9:
        raise MessageError("transform rotation", f"a finite non-zero quaternion (x, y, z, w), got {q_xyzw.tolist()}")
    t = tf.translation
    return rot.make_pose(rot.quat_xyzw_to_matrix(q_xyzw), np.array([t.x, t.y, t.z]))
