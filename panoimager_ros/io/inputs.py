"""Read panoramas from a rosbag2 bag (mcap or sqlite3) or a folder of ERP images.

ROS-free: bags are read with ``rosbags`` and decoded with :mod:`msg_adapters`.
Every failure is an :class:`InputError` naming the input and what was expected.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from msg_adapters.errors import MessageError
from msg_adapters.image import IMAGE_TYPES
from panoimager_ros.core.errors import InputError
from panoimager_ros.io.bag_io import open_bag

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png")
MIN_PANO_HEIGHT = 32  # px (width 64): smaller frames hold too little image to register or fit
MIN_SIZE_REASON = ("smaller panoramas hold too little image for the perspective charts and feature matching "
                   "that register them")


@dataclass
class Frame:
    """One decoded input frame."""

    image: np.ndarray  # (H, W, 3) uint8 RGB, ERP
    stamp: float  # seconds: the message header stamp, or the image index for folders
    source: str  # topic name or file name


def is_bag(path: Path) -> bool:
    """True for a rosbag2 bag: a .mcap / .db3 file or a folder with metadata.yaml."""
    if path.is_file():
        return path.suffix in (".mcap", ".db3")
    return path.is_dir() and (path / "metadata.yaml").exists()


def read_frames(path: str | Path, image_topic: str | None = None) -> list[Frame]:
    """All ERP frames of ``path`` (bag or folder), in time order; errors name the input."""
    p = Path(path)
    if not p.exists():
        raise InputError(str(p),
                         "path does not exist; expected a rosbag2 bag (directory, .mcap or .db3) or an image folder")
    frames = list(_bag_frames(p, image_topic)) if is_bag(p) else _folder_frames(p)
    for f in frames:
        h, w = f.image.shape[:2]
        if w != 2 * h:
            raise InputError(f"{f.source} frame at {f.stamp:.3f}s",
                             f"expected a 2:1 equirectangular image, got {w}x{h}")
        if h < MIN_PANO_HEIGHT:
            raise InputError(f"{f.source} frame at {f.stamp:.3f}s",
                             f"expected a panorama of at least {2 * MIN_PANO_HEIGHT}x{MIN_PANO_HEIGHT}, got {w}x{h} "
                             f"({MIN_SIZE_REASON})")
    return frames


def _folder_frames(p: Path) -> list[Frame]:
    if not p.is_dir():
        raise InputError(str(p),
                         "expected a rosbag2 bag (directory with metadata.yaml, .mcap or .db3) or a folder of jpg/png")
    files = sorted(f for f in p.iterdir() if f.suffix.lower() in IMAGE_SUFFIXES)
    if not files:
        raise InputError(str(p), "folder holds no .jpg/.jpeg/.png images")
    frames = []
    for i, f in enumerate(files):
        bgr = cv2.imread(str(f), cv2.IMREAD_COLOR)
        if bgr is None:
            raise InputError(str(f), "could not decode the image (expected jpg or png)")
        frames.append(Frame(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), float(i), f.name))
    return frames


def list_image_topics(path: str | Path) -> dict[str, str]:
    """{topic: msgtype} of the image topics in a bag."""
    reader = open_bag(Path(path))
    try:
        return {c.topic: c.msgtype for c in reader.connections if c.msgtype in IMAGE_TYPES}
    finally:
        reader.close()


def _bag_frames(p: Path, image_topic: str | None) -> Iterator[Frame]:
    from msg_adapters.image import msg_to_numpy

    reader = open_bag(p)
    try:
        conns = _select_connections(reader, p, image_topic)
        try:
            for conn, _t, raw in reader.messages(connections=conns):
                msg = reader.deserialize(raw, conn.msgtype)
                stamp = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
                yield Frame(msg_to_numpy(msg), stamp, conn.topic)
        except InputError:
            raise
        except MessageError as exc:  # the adapters' own error: the same line, as this package's error
            raise InputError(exc.input_name, exc.expected) from exc
        except Exception as exc:
            raise InputError(str(p), f"bag is truncated or corrupt while reading {conns[0].topic}: {exc}") from exc
    finally:
        reader.close()


def _select_connections(reader: Any, p: Path, image_topic: str | None) -> list[Any]:  # reader: rosbags AnyReader
    images = [c for c in reader.connections if c.msgtype in IMAGE_TYPES]
    if image_topic is not None:
        named = [c for c in reader.connections if c.topic == image_topic]
        if not named:
            have = sorted({c.topic for c in images}) or ["none"]
            raise InputError(f"topic {image_topic}", f"not in bag {p}; image topics there: {', '.join(have)}")
        if named[0].msgtype not in IMAGE_TYPES:
            raise InputError(f"topic {image_topic}",
                             f"has type {named[0].msgtype}; expected one of {', '.join(IMAGE_TYPES)}")
        return named
    if not images:
        raise InputError(str(p), f"bag has no image topic ({' or '.join(IMAGE_TYPES)})")
    reasons = []
    for topic in sorted({c.topic for c in images}):
        conns = [c for c in images if c.topic == topic]
        reason = _first_frame_problem(reader, conns)
        if reason is None:
            return conns
        reasons.append(f"{topic}: {reason}")
    raise InputError(str(p), f"no image topic carries 2:1 equirectangular frames ({'; '.join(reasons)}); "
                             "pass --image-topic")


def _first_frame_problem(reader: Any, conns: list[Any]) -> str | None:
    """None if the topic's first frame is a decodable 2:1 ERP image, else why not."""
    from msg_adapters.image import msg_to_numpy

    for conn, _t, raw in reader.messages(connections=conns):
        try:
            img = msg_to_numpy(reader.deserialize(raw, conn.msgtype), source=conn.topic)
        except (InputError, MessageError) as exc:
            return str(exc)
        h, w = img.shape[:2]
        return None if w == 2 * h else f"frames are {w}x{h}, not 2:1"
    return "no messages"
