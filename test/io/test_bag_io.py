"""panoimager_ros.io.bag_io: the one way bags are opened (rosbags, Jazzy typestore) by inputs.py and ros/replay_reader.py."""

from __future__ import annotations

import sqlite3
from pathlib import Path

import numpy as np
import pytest

from panoimager_ros.core.errors import InputError
from panoimager_ros.io.bag_io import open_bag, typestore

SRC = Path(__file__).resolve().parents[2] / "panoimager_ros"


@pytest.fixture
def bag_without_definitions(tmp_path: Path) -> Path:
    """A sqlite3 rosbag2 bag of two 2:1 Image frames whose message definitions were stripped
    (as older recorders write them): only a default typestore can read it."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    ts = typestore()
    bag = tmp_path / "old_bag"
    img = np.zeros((32, 64, 3), np.uint8)
    with Writer(bag, version=8, storage_plugin=StoragePlugin.SQLITE3) as writer:
        conn = writer.add_connection("/camera/pano/image_raw", "sensor_msgs/msg/Image", typestore=ts)
        for i in range(2):
            header = ts.types["std_msgs/msg/Header"](stamp=ts.types["builtin_interfaces/msg/Time"](sec=1 + i, nanosec=0),
                                                    frame_id="pano")
            msg = ts.types["sensor_msgs/msg/Image"](header=header, height=32, width=64, encoding="rgb8",
                                                    is_bigendian=0, step=192, data=img.reshape(-1) + i)
            writer.write(conn, (1 + i) * 10**9, ts.serialize_cdr(msg, "sensor_msgs/msg/Image"))
    with sqlite3.connect(next(bag.glob("*.db3"))) as con:
        con.execute("DELETE FROM message_definitions")
    return bag


def test_typestore_is_a_fresh_jazzy_store() -> None:
    a, b = typestore(), typestore()
    assert a is not b and "sensor_msgs/msg/CompressedImage" in a.types


def test_a_bag_without_definitions_reads_with_the_jazzy_types(bag_without_definitions) -> None:
    from panoimager_ros.io.inputs import read_frames
    from panoimager_ros.ros.replay_reader import BagReplayer

    reader = open_bag(bag_without_definitions)
    try:
        assert [c.msgtype for c in reader.connections] == ["sensor_msgs/msg/Image"]
    finally:
        reader.close()
    frames = read_frames(bag_without_definitions)  # the CLI's reader
    assert [f.stamp for f in frames] == [1.0, 2.0] and int(frames[1].image[0, 0, 0]) == 1
    with BagReplayer(bag_without_definitions) as replayer:  # the replayer
        assert replayer.all_topics == {"/camera/pano/image_raw": "sensor_msgs/msg/Image"}


def test_unreadable_bag_is_one_error_naming_it(tmp_path) -> None:
    from panoimager_ros.io.inputs import read_frames
    from panoimager_ros.ros.replay_reader import BagReplayer

    broken = tmp_path / "broken.mcap"
    broken.write_bytes(b"\x89MCAP0\r\n" + b"\0" * 20)
    with pytest.raises(InputError, match="^the bag:") as info:
        open_bag(broken, "the bag")
    assert info.value.input_name == "the bag" and "could not open as a rosbag2 bag" in info.value.expected
    with pytest.raises(InputError, match="could not open as a rosbag2 bag"):
        read_frames(broken)
    with pytest.raises(InputError, match="could not open as a rosbag2 bag"):
        BagReplayer(broken).open()


def test_no_other_module_opens_bags_or_builds_typestores() -> None:
    """One way to open a bag: every AnyReader and typestore of the package comes from bag_io.py."""
    offenders = [str(p.relative_to(SRC)) for p in SRC.rglob("*.py") if p.name != "bag_io.py"
                 and any(s in p.read_text() for s in ("AnyReader(", "get_typestore("))]
    assert offenders == []
