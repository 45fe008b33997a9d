"""A job's results as an mcap rosbag2 bag, so that Foxglove (or ``ros2 bag play``) opens them.

Topics (ROS 2 Jazzy types, CDR, written with ``rosbags`` and the ``ROS2_JAZZY`` typestore),
all in the z-up map frame ``frame_id`` of pipeline/map_frame.py (the frame of poses.tum and the PLYs):

* ``/panoimager/cloud`` — ``sensor_msgs/msg/PointCloud2`` (x, y, z, packed rgb) of the Gaussians
  at least ``cfg.output.cloud_min_opacity`` opaque (the same points as ``cloud.ply``);
* ``/panoimager/poses`` — ``geometry_msgs/msg/PoseArray``, map_from_camera of each panorama
  camera's REP-103 body frame (x forward, y left, z up; ``quat_xyzw``);
* ``/panoimager/path`` — ``nav_msgs/msg/Path``, the same poses, each stamped with its panorama's stamp;
* ``/panoimager/rendered/image`` — ``sensor_msgs/msg/Image`` (``rgb8``), the ERP render of the
  model at each pose (height ``cfg.output.render_height``), stamped with that panorama's stamp,
  in the camera frame ``camera_frame_id``;
* ``/tf`` — ``tf2_msgs/msg/TFMessage``: ``frame_id -> camera_frame_id`` at each panorama stamp
  (so the render has a place); with odometry, ``/tf_static`` holds ``frame_id -> odom`` (the map on the
  robot's odometry frame).

The map messages (cloud, poses, path) carry the last keyframe's stamp in their headers and are
logged at the first panorama stamp so that they are visible for the whole playback; renders
follow at their own stamps. Stamps below 0 are clamped.

``path`` ending in ``.mcap`` gives a single mcap file (what Foxglove opens; rosbags and
``ros2 bag`` read it too); any other ``path`` gives a rosbag2 directory (metadata.yaml + mcap).
Either way the bag is built in a temporary folder beside ``path`` and moved into place with
:func:`os.replace`, so a crash never leaves a half-written bag.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from msg_adapters.image import numpy_to_image
from msg_adapters.pointcloud import xyz_rgb_to_pointcloud2
from msg_adapters.poses import (
    PoseFrame,
    matrices_to_path,
    matrices_to_pose_array,
    matrix_to_transform_stamped,
    transforms_to_tf_message,
)
from panoimager_ros.core.errors import InputError
from panoimager_ros.core.odometry import OdometryTrack
from panoimager_ros.io.atomic import move_into_place
from panoimager_ros.io.bag_io import typestore
from panoimager_ros.pipeline.map_product import MapProduct

if TYPE_CHECKING:  # heavy imports (torch) only where the results are really built
    from panoimager_ros.core.config import PipelineConfig
    from panoimager_ros.pipeline.run import PipelineResult

WORLD_FRAME_ID = "panoimager_map"  # default world frame (the node's world_frame_id default)
CAMERA_FRAME_ID = "panoimager_camera"  # the renders' frame: the panorama camera's REP-103 body frame
TOPIC_CLOUD = "/panoimager/cloud"
TOPIC_POSES = "/panoimager/poses"
TOPIC_PATH = "/panoimager/path"
TOPIC_RENDER = "/panoimager/rendered/image"
TOPIC_TF = "/tf"
TOPIC_TF_STATIC = "/tf_static"


@dataclass
class BagMessage:
    """One message of the results bag, serialised."""

    topic: str  # e.g. "/panoimager/cloud"
    msgtype: str  # e.g. "sensor_msgs/msg/PointCloud2"
    stamp_ns: int  # log time (= header stamp), ns
    msg: Any  # rosbags message instance


def _bag_stamps(product: MapProduct) -> list[float]:
    """Per-pose log stamps (seconds): the panoramas' stamps, clamped at 0."""
    return [max(0.0, s) for s in product.stamps]


def results_messages(result: PipelineResult, cfg: PipelineConfig, frame_id: str = WORLD_FRAME_ID,
                     odometry: OdometryTrack | None = None,
                     camera_frame_id: str = CAMERA_FRAME_ID) -> list[BagMessage]:
    """The bag's messages (rosbags classes) for a PipelineResult, in log-time order."""
    product = MapProduct.from_result(result, cfg.output.cloud_min_opacity, cfg.output.render_height,
                                     frames=cfg.frames, odometry=odometry)
    types = typestore().types
    poses, xyz, rgb = product.map_from_optical, product.xyz, product.rgb
    stamps = _bag_stamps(product)
    t0, last = min(stamps), max(stamps)
    t0_ns = int(round(t0 * 1e9))
    body = PoseFrame.BODY_REP103
    out = [
        BagMessage(TOPIC_CLOUD, "sensor_msgs/msg/PointCloud2", t0_ns,
                   xyz_rgb_to_pointcloud2(xyz, rgb, frame_id, last, msg_cls=types["sensor_msgs/msg/PointCloud2"])),
        BagMessage(TOPIC_POSES, "geometry_msgs/msg/PoseArray", t0_ns,
                   matrices_to_pose_array(poses, frame_id, last, frame=body,
                                          msg_cls=types["geometry_msgs/msg/PoseArray"])),
        BagMessage(TOPIC_PATH, "nav_msgs/msg/Path", t0_ns,
                   matrices_to_path(poses, frame_id, last, stamps=stamps, frame=body,
                                    msg_cls=types["nav_msgs/msg/Path"])),
    ]
    tf_cls, ts_cls = types["tf2_msgs/msg/TFMessage"], types["geometry_msgs/msg/TransformStamped"]
    if product.frame.map_from_odom is not None:
        odom_tf = matrix_to_transform_stamped(product.frame.map_from_odom, frame_id, product.frame.odom_frame_id or
                                              "odom", t0, msg_cls=ts_cls)
        out.append(BagMessage(TOPIC_TF_STATIC, "tf2_msgs/msg/TFMessage", t0_ns,
                              transforms_to_tf_message([odom_tf], tf_cls)))
    for i, (stamp, cam) in enumerate(zip(stamps, product.map_from_camera)):
        ns = int(round(stamp * 1e9))
        cam_tf = matrix_to_transform_stamped(cam, frame_id, camera_frame_id, stamp, msg_cls=ts_cls)
        out.append(BagMessage(TOPIC_TF, "tf2_msgs/msg/TFMessage", ns, transforms_to_tf_message([cam_tf], tf_cls)))
        out.append(BagMessage(TOPIC_RENDER, "sensor_msgs/msg/Image", ns,
                              numpy_to_image(product.renders[i], "rgb8", stamp, camera_frame_id,
                                             msg_cls=types["sensor_msgs/msg/Image"])))
    out.sort(key=lambda m: m.stamp_ns)  # stable: the map messages stay first at equal times
    return out


def _write_bag_dir(bag_dir: Path, messages: list[BagMessage]) -> None:
    from rosbags.rosbag2 import StoragePlugin, Writer

    ts = typestore()
    with Writer(bag_dir, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        conns: dict[str, Any] = {}
        for m in messages:
            if m.topic not in conns:
                conns[m.topic] = writer.add_connection(m.topic, m.msgtype, typestore=ts)
            writer.write(conns[m.topic], m.stamp_ns, ts.serialize_cdr(m.msg, m.msgtype))


def write_results_bag(result: PipelineResult, cfg: PipelineConfig, path: str | os.PathLike[str],
                      frame_id: str = WORLD_FRAME_ID, odometry: OdometryTrack | None = None) -> Path:
    """Write a job's results (a PipelineResult under a PipelineConfig) as an mcap bag at ``path``.

    Args:
        result: pipeline.PipelineResult (uses ``fit.model``, ``prior.pano_world_from_cam``,
            ``panoramas[i].stamp``).
        cfg: config.PipelineConfig (uses ``output.cloud_min_opacity``, ``output.render_height``).
        path: ``*.mcap`` for a single mcap file, anything else for a rosbag2 directory.
        frame_id: the map frame of every message.
        odometry: the robot's odometry, if any: the map's scale and up (pipeline/map_frame.py).

    Returns:
        ``path``.
    """
    dst = Path(path)
    if dst.exists() and dst.is_dir() != (dst.suffix != ".mcap"):
        raise InputError(f"results bag path {dst}", "a new path, or an existing bag of the same form (file/dir)")
    messages = results_messages(result, cfg, frame_id, odometry)
    dst.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=dst.parent, prefix=f".{dst.name}.", suffix=".tmp"))
    try:
        bag_dir = tmp / dst.stem
        _write_bag_dir(bag_dir, messages)
        if dst.suffix == ".mcap":
            files = sorted(bag_dir.glob("*.mcap"))
            if len(files) != 1:
                raise InputError(f"bag written in {bag_dir}", f"exactly one .mcap file, found {len(files)}")
            move_into_place(files[0], dst)
        else:
            move_into_place(bag_dir, dst)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return dst
