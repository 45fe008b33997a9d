"""Write a :class:`~panoimager_ros.synthetic.scenes.SceneCapture` as a rosbag2 bag or an image folder.

Bag contents (ROS 2 Jazzy message types, CDR, written with ``rosbags``):

* panoramas on ``image_topic``: ``sensor_msgs/msg/Image`` (``rgb8``) or
  ``sensor_msgs/msg/CompressedImage`` (``jpeg``), header stamp = panorama stamp,
  ``frame_id`` = the optical frame of the panorama camera;
* SLAM status on ``status_topic``: ``std_msgs/msg/String``; the first entry of
  ``status_sequence`` just before the first panorama, entry k >= 1 just after panorama k;
* ground truth on ``gt_pose_topic``: ``geometry_msgs/msg/PoseStamped``, the
  world_from_cam pose of the optical frame, quaternion in ROS ``quat_xyzw`` order;
* with ``capture.odometry`` (e.g. synthetic/odometry.py's), ``nav_msgs/msg/Odometry`` on ``ODOM_TOPIC``.

Log times equal header stamps.
"""

from __future__ import annotations

import enum
import os
import shutil
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from panoimager_ros.core.errors import InputError
from panoimager_ros.core.odometry import OdometryTrack
from panoimager_ros.geometry.se3 import matrix_to_quat_wxyz, project_to_so3, quat_wxyz_to_xyzw
from panoimager_ros.io.atomic import atomic_write_png
from panoimager_ros.io.bag_io import typestore
from panoimager_ros.io.tum import write_tum
from panoimager_ros.synthetic.scenes import SceneCapture

RAW_IMAGE_TOPIC = "/camera/pano/image_raw"  # default topic of raw panoramas
JPEG_IMAGE_TOPIC = "/camera/pano/image_raw/compressed"  # default topic of JPEG panoramas
ODOM_TOPIC = "/odom"  # topic of the capture's odometry, if it has one
STATUS_BEFORE_S = 0.1  # the first status precedes the first panorama by this many seconds
STATUS_AFTER_S = 0.25  # later statuses follow their panorama by this many seconds


class BagStorage(enum.Enum):
    """rosbag2 storage plugin of a written bag."""

    MCAP = "mcap"  # rosbag2 mcap storage (readable by the mcap tools too)
    SQLITE3 = "sqlite3"  # rosbag2 sqlite3 storage (the ROS 2 default before Iron)


class ImageFormat(enum.Enum):
    """Message type of the written panoramas."""

    RAW = "raw"  # sensor_msgs/msg/Image, rgb8
    JPEG = "jpeg"  # sensor_msgs/msg/CompressedImage, format "jpeg"


@dataclass
class _Record:
    stamp_ns: int  # log time and header stamp, ns
    topic: str  # topic name
    msgtype: str  # ROS message type name
    msg: Any  # rosbags message instance


def stamp_to_ns(stamp: float) -> int:
    """Seconds (float) -> integer nanoseconds, rounded."""
    return int(round(float(stamp) * 1e9))


def _header(ts: Any, stamp_ns: int, frame_id: str) -> Any:
    t = ts.types["builtin_interfaces/msg/Time"](sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000)
    return ts.types["std_msgs/msg/Header"](stamp=t, frame_id=frame_id)


def _image_msg(ts: Any, rgb: np.ndarray, header: Any, fmt: ImageFormat, jpeg_quality: int) -> tuple[str, Any]:
    """(msgtype, message) for an RGB uint8 (H, W, 3) image."""
    if fmt is ImageFormat.RAW:
        h, w = rgb.shape[:2]
        data = np.ascontiguousarray(rgb, dtype=np.uint8).reshape(-1)
        msg = ts.types["sensor_msgs/msg/Image"](header=header, height=h, width=w, encoding="rgb8",
                                                is_bigendian=0, step=3 * w, data=data)
        return "sensor_msgs/msg/Image", msg
    import cv2

    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality])
    if not ok:
        raise InputError("panorama image", "could not encode it as JPEG")
    msg = ts.types["sensor_msgs/msg/CompressedImage"](header=header, format="jpeg",
                                                      data=np.asarray(buf, dtype=np.uint8).reshape(-1))
    return "sensor_msgs/msg/CompressedImage", msg


def pose_stamped_msg(ts: Any, world_from_cam: np.ndarray, header: Any) -> Any:
    """geometry_msgs/msg/PoseStamped of a world_from_cam (4, 4) pose (ROS quat_xyzw)."""
    pose = np.asarray(world_from_cam, dtype=np.float64)
    qx, qy, qz, qw = quat_wxyz_to_xyzw(matrix_to_quat_wxyz(project_to_so3(pose[:3, :3])))
    pt = ts.types["geometry_msgs/msg/Point"](x=float(pose[0, 3]), y=float(pose[1, 3]), z=float(pose[2, 3]))
    q = ts.types["geometry_msgs/msg/Quaternion"](x=float(qx), y=float(qy), z=float(qz), w=float(qw))
    return ts.types["geometry_msgs/msg/PoseStamped"](header=header, pose=ts.types["geometry_msgs/msg/Pose"](
        position=pt, orientation=q))


def odometry_records(ts: Any, odometry: OdometryTrack, topic: str) -> list[_Record]:
    """One nav_msgs/msg/Odometry record per sample of a track (pose only, zero covariance and twist)."""
    out = []
    types = ts.types
    for s, p, q in zip(odometry.stamps, odometry.positions, odometry.quats_wxyz):
        ns = stamp_to_ns(float(s))
        pose = types["geometry_msgs/msg/Pose"](
            position=types["geometry_msgs/msg/Point"](x=float(p[0]), y=float(p[1]), z=float(p[2])),
            orientation=types["geometry_msgs/msg/Quaternion"](x=float(q[1]), y=float(q[2]), z=float(q[3]),
                                                              w=float(q[0])))
        zero = types["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
        msg = types["nav_msgs/msg/Odometry"](
            header=_header(ts, ns, odometry.frame_id), child_frame_id=odometry.child_frame_id,
            pose=types["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
            twist=types["geometry_msgs/msg/TwistWithCovariance"](
                twist=types["geometry_msgs/msg/Twist"](linear=zero, angular=zero), covariance=np.zeros(36)))
        out.append(_Record(ns, topic, "nav_msgs/msg/Odometry", msg))
    return out


def status_times_ns(stamps: Sequence[float], count: int) -> list[int]:
    """Log times (ns) of ``count`` status messages: before panorama 0, then after panoramas 1, 2, ..."""
    base = [stamp_to_ns(s) for s in stamps]
    out = []
    for k in range(count):
        if k == 0:
            out.append(base[0] - stamp_to_ns(STATUS_BEFORE_S))
        else:
            j = min(k, len(base) - 1)
            out.append(base[j] + (1 + k - j) * stamp_to_ns(STATUS_AFTER_S))
    return out


def _records(capture: SceneCapture, ts: Any, image_format: ImageFormat, image_topic: str,
             status_topic: str | None, status_sequence: Sequence[str], gt_pose_topic: str | None,
             frame_id: str, world_frame_id: str, jpeg_quality: int) -> list[_Record]:
    recs: list[_Record] = []
    stamps = [p.stamp for p in capture.panoramas]
    for i, pano in enumerate(capture.panoramas):
        ns = stamp_to_ns(pano.stamp)
        msgtype, msg = _image_msg(ts, pano.image, _header(ts, ns, frame_id), image_format, jpeg_quality)
        recs.append(_Record(ns, image_topic, msgtype, msg))
        if gt_pose_topic is not None:
            if pano.world_from_cam_gt is None:
                raise InputError(f"panorama {i}", "expected world_from_cam_gt for the ground-truth topic")
            recs.append(_Record(ns, gt_pose_topic, "geometry_msgs/msg/PoseStamped",
                                pose_stamped_msg(ts, pano.world_from_cam_gt, _header(ts, ns, world_frame_id))))
    if status_topic is not None and status_sequence:
        for text, ns in zip(status_sequence, status_times_ns(stamps, len(status_sequence))):
            recs.append(_Record(ns, status_topic, "std_msgs/msg/String",
                                ts.types["std_msgs/msg/String"](data=str(text))))
    recs.sort(key=lambda r: r.stamp_ns)  # stable: ties keep insertion order
    return recs


def write_bag(
    capture: SceneCapture,
    path: str | os.PathLike[str],
    storage: BagStorage = BagStorage.MCAP,
    image_format: ImageFormat = ImageFormat.RAW,
    image_topic: str | None = None,
    status_topic: str | None = "/slam/status",
    status_sequence: Sequence[str] = ("INITIALIZING", "LOST"),
    gt_pose_topic: str | None = "/ground_truth/pose",
    frame_id: str = "pano_camera_optical",
    world_frame_id: str = "world",
    jpeg_quality: int = 90,
    overwrite: bool = False,
) -> Path:
    """Write a rosbag2 bag directory at ``path`` (metadata.yaml + one storage file); returns ``path``.

    ``image_topic`` defaults to RAW_IMAGE_TOPIC or JPEG_IMAGE_TOPIC by format; ``None`` for
    ``status_topic`` or ``gt_pose_topic`` leaves that topic out.
    """
    from rosbags.rosbag2 import StoragePlugin, Writer

    if not capture.panoramas:
        raise InputError("capture", "expected at least one panorama")
    out = Path(path)
    if out.exists():
        if not overwrite:
            raise InputError(f"bag path {out}", "expected a path that does not exist yet (or overwrite=True)")
        shutil.rmtree(out) if out.is_dir() else out.unlink()
    topic = image_topic or (RAW_IMAGE_TOPIC if image_format is ImageFormat.RAW else JPEG_IMAGE_TOPIC)
    ts = typestore()
    recs = _records(capture, ts, image_format, topic, status_topic, status_sequence, gt_pose_topic,
                    frame_id, world_frame_id, jpeg_quality)
    if capture.odometry is not None:
        recs = sorted(recs + odometry_records(ts, capture.odometry, ODOM_TOPIC), key=lambda r: r.stamp_ns)
    plugin = StoragePlugin.MCAP if storage is BagStorage.MCAP else StoragePlugin.SQLITE3
    out.parent.mkdir(parents=True, exist_ok=True)
    try:
        with Writer(out, version=9, storage_plugin=plugin) as writer:
            conns: dict[str, Any] = {}
            for r in recs:
                if r.topic not in conns:
                    conns[r.topic] = writer.add_connection(r.topic, r.msgtype, typestore=ts)
                writer.write(conns[r.topic], r.stamp_ns, ts.serialize_cdr(r.msg, r.msgtype))
    except BaseException:
        shutil.rmtree(out, ignore_errors=True)
        raise
    return out


def write_folder(capture: SceneCapture, directory: str | os.PathLike[str], with_depth: bool = False) -> Path:
    """Write ``pano_000.png ...`` and ``poses.tum`` (ground truth, world_from_cam) into ``directory``.

    ``with_depth`` also writes ``depth_000.npy ...`` (float32 ray depth, metres).
    """
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    for i, pano in enumerate(capture.panoramas):
        atomic_write_png(d / f"pano_{i:03d}.png", pano.image)
        if with_depth and pano.depth_gt is not None:
            np.save(d / f"depth_{i:03d}.npy", pano.depth_gt.astype(np.float32))
    gts = [p.world_from_cam_gt for p in capture.panoramas]
    if all(g is not None for g in gts):
        write_tum(d / "poses.tum", [p.stamp for p in capture.panoramas], gts)  # type: ignore[arg-type]
    return d
