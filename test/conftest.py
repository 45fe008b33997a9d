"""Shared fixtures: tiny rosbag2 bags written with rosbags, for input and CLI tests."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest


def _image_msg(ts, arr: np.ndarray, stamp_s: float, encoding: str = "rgb8"):
    h, w = arr.shape[:2]
    ch = 1 if arr.ndim == 2 else arr.shape[2]
    Header = ts.types["std_msgs/msg/Header"]
    Time = ts.types["builtin_interfaces/msg/Time"]
    Image = ts.types["sensor_msgs/msg/Image"]
    sec = int(stamp_s)
    header = Header(stamp=Time(sec=sec, nanosec=int(round((stamp_s - sec) * 1e9))), frame_id="pano_optical")
    return Image(header=header, height=h, width=w, encoding=encoding, is_bigendian=0, step=w * ch * arr.itemsize,
                 data=np.ascontiguousarray(arr).view(np.uint8).reshape(-1))


@pytest.fixture
def make_bag(tmp_path: Path) -> Callable[..., Path]:
    """make_bag(images=[...], topic=..., encoding=..., strings=[...]) -> path of an mcap bag directory."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    counter = {"n": 0}

    def _make(images: list[np.ndarray] | None = None, topic: str = "/camera/pano/image_raw",
              encoding: str = "rgb8", strings: list[str] | None = None,
              extra_topics: dict[str, list[np.ndarray]] | None = None) -> Path:
        ts = get_typestore(Stores.ROS2_JAZZY)
        counter["n"] += 1
        path = tmp_path / f"bag{counter['n']}"
        with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
            if images:
                conn = writer.add_connection(topic, "sensor_msgs/msg/Image", typestore=ts)
                for i, img in enumerate(images):
                    msg = _image_msg(ts, img, 1.0 + 0.5 * i, encoding)
                    writer.write(conn, int((1.0 + 0.5 * i) * 1e9), ts.serialize_cdr(msg, "sensor_msgs/msg/Image"))
            for extra, extra_imgs in (extra_topics or {}).items():
                econn = writer.add_connection(extra, "sensor_msgs/msg/Image", typestore=ts)
                for i, img in enumerate(extra_imgs):
                    msg = _image_msg(ts, img, 1.0 + 0.5 * i)
                    writer.write(econn, int((1.0 + 0.5 * i) * 1e9), ts.serialize_cdr(msg, "sensor_msgs/msg/Image"))
            if strings:
                sconn = writer.add_connection("/slam/status", "std_msgs/msg/String", typestore=ts)
                String = ts.types["std_msgs/msg/String"]
                for i, s in enumerate(strings):
                    writer.write(sconn, int((1.0 + 0.5 * i) * 1e9), ts.serialize_cdr(String(data=s), "std_msgs/msg/String"))
        return path

    return _make


def smooth_pano(seed: int, height: int = 32) -> np.ndarray:
    """A smooth random 2:1 uint8 RGB panorama."""
    import cv2

    rng = np.random.default_rng(seed)
    small = rng.random((6, 12, 3)).astype(np.float32)
    return (cv2.resize(small, (2 * height, height), interpolation=cv2.INTER_CUBIC).clip(0, 1) * 255).astype(np.uint8)


@pytest.fixture
def pano() -> Callable[..., np.ndarray]:
    return smooth_pano
