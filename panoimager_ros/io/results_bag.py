"""A job's results as an mcap rosbag2 bag, so that Foxglove (or ``ros2 bag play``) opens them.

Topics (ROS 2 Jazzy types, CDR, written with ``rosbags`` and the ``ROS2_JAZZY`` typestore),
all in the world frame ``frame_id`` of the reconstruction:

* ``/panoimager/cloud`` — ``sensor_msgs/msg/PointCloud2`` (x, y, z, packed rgb) of the Gaussians
  at least ``cfg.output.cloud_min_opacity`` opaque (the same points as ``cloud.ply``);
* ``/panoimager/poses`` — ``geometry_msgs/msg/PoseArray``, world_from_cam of each panorama's
  optical frame (``quat_xyzw``);
* ``/panoimager/path`` — ``nav_msgs/msg/Path``, the same poses stamped with the panorama stamps;
* ``/panoimager/rendered/image`` — ``sensor_msgs/msg/Image`` (``rgb8``), the ERP render of the
  model at each pose (height ``cfg.output.render_height``), stamped with that panorama's stamp.

The map messages (cloud, poses, path) are logged at the first panorama stamp so that they are
visible for the whole playback; renders follow at their own stamps. Stamps below 0 are clamped.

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
from msg_adapters.poses import matrices_to_path, matrices_to_pose_array
from panoimager_ros.core.errors import InputError
from panoimager_ros.io.atomic import move_into_place
from panoimager_ros.io.bag_io import typestore
from panoimager_ros.pipeline.map_product import MapProduct

if TYPE_CHECKING:  # heavy imports (torch) only where the results are really built
    from panoimager_ros.core.config import PipelineConfig
    from panoimager_ros.pipeline.run import PipelineResult

WORLD_FRAME_ID = "panoimager_map"  # default world frame (the node's world_frame_id default)
TOPIC_CLOUD = "/panoimager/cloud"
TOPIC_POSES = "/panoimager/poses"
TOPIC_PATH = "/panoimager/path"
TOPIC_RENDER = "/panoimager/rendered/image"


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


def results_messages(result: PipelineResult, cfg: PipelineConfig, frame_id: str = WORLD_FRAME_ID) -> list[BagMessage]:
    """The bag's messages (rosbags classes) for a PipelineResult, in log-time order."""
    product = MapProduct.from_result(result, cfg.output.cloud_min_opacity, cfg.output.render_height)
    ts = typestore()
    types = ts.types
    poses, xyz, rgb = product.world_from_cam, product.xyz, product.rgb
    stamps = _bag_stamps(product)
    t0 = min(stamps)
    t0_ns = int(round(t0 * 1e9))
    out = [
        BagMessage(TOPIC_CLOUD, "sensor_msgs/msg/PointCloud2", t0_ns,
                   xyz_rgb_to_pointcloud2(xyz, rgb, frame_id, t0, msg_cls=types["sensor_msgs/msg/PointCloud2"])),
        BagMessage(TOPIC_POSES, "geometry_msgs/msg/PoseArray", t0_ns,
                   matrices_to_pose_array(poses, frame_id, t0, msg_cls=types["geometry_msgs/msg/PoseArray"])),
        BagMessage(TOPIC_PATH, "nav_msgs/msg/Path", t0_ns,
                   matrices_to_path(poses, frame_id, t0, stamps=stamps, msg_cls=types["nav_msgs/msg/Path"])),
    ]
    for i, stamp in enumerate(stamps):
        img8 = product.renders[i]
        out.append(BagMessage(TOPIC_RENDER, "sensor_msgs/msg/Image", int(round(stamp * 1e9)),
                              numpy_to_image(img8, "rgb8", stamp, frame_id, msg_cls=types["sensor_msgs/msg/Image"])))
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
                      frame_id: str = WORLD_FRAME_ID) -> Path:
    """Write a job's results (a PipelineResult under a PipelineConfig) as an mcap bag at ``path``.

    Args:
        result: pipeline.PipelineResult (uses ``fit.model``, ``prior.pano_world_from_cam``,
            ``panoramas[i].stamp``).
        cfg: config.PipelineConfig (uses ``output.cloud_min_opacity``, ``output.render_height``).
        path: ``*.mcap`` for a single mcap file, anything else for a rosbag2 directory.
        frame_id: world frame of every message.

    Returns:
        ``path``.
    """
    dst = Path(path)
    if dst.exists() and dst.is_dir() != (dst.suffix != ".mcap"):
        raise InputError(f"results bag path {dst}", "a new path, or an existing bag of the same form (file/dir)")
    messages = results_messages(result, cfg, frame_id)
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
