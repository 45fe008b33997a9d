"""msg_adapters.pointcloud: PointCloud2 pack / unpack for rclpy and rosbags classes."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from msg_adapters._ros import byte_data, data_to_numpy, make_header
from msg_adapters.errors import MessageError
from msg_adapters.pointcloud import (
    POINT_STEP,
    PointFieldType,
    pack_rgb,
    pointcloud2_to_xyz_rgb,
    unpack_rgb,
    xyz_rgb_to_pointcloud2,
)

RNG = np.random.default_rng(1)


def test_round_trip(family):
    xyz = RNG.normal(size=(50, 3)).astype(np.float32)
    rgb = RNG.integers(0, 256, (50, 3), dtype=np.uint8)
    msg = xyz_rgb_to_pointcloud2(xyz, rgb, "map", 4.25, msg_cls=family("sensor_msgs/msg/PointCloud2"))
    assert isinstance(msg, family("sensor_msgs/msg/PointCloud2"))
    assert (msg.height, msg.width, msg.point_step, msg.row_step) == (1, 50, POINT_STEP, 50 * POINT_STEP)
    assert msg.is_dense and msg.header.frame_id == "map"
    xyz2, rgb2 = pointcloud2_to_xyz_rgb(msg)
    assert xyz2.shape == (50, 3) and xyz2.dtype == np.float32
    np.testing.assert_array_equal(xyz2, xyz)
    np.testing.assert_array_equal(rgb2, rgb)


def test_exact_byte_layout_of_one_point(family):
    msg = xyz_rgb_to_pointcloud2(np.array([[1.0, -2.5, 3.0]]), np.array([[0x12, 0x34, 0x56]], np.uint8), "map",
                                 msg_cls=family("sensor_msgs/msg/PointCloud2"))
    assert data_to_numpy(msg.data).tobytes() == struct.pack("<fffI", 1.0, -2.5, 3.0, 0x00123456)
    layout = [(f.name, f.offset, f.datatype, f.count) for f in msg.fields]
    assert layout == [("x", 0, 7, 1), ("y", 4, 7, 1), ("z", 8, 7, 1), ("rgb", 12, 7, 1)]
    assert not msg.is_bigendian


def test_pack_unpack_rgb_known_value():
    assert pack_rgb(np.array([[255, 0, 1]], np.uint8))[0] == 0xFF0001
    np.testing.assert_array_equal(unpack_rgb(np.array([0xABCDEF], np.uint32)), [[0xAB, 0xCD, 0xEF]])


def _custom_cloud(cls_of, bigendian: bool, rgb_type: PointFieldType, with_rgb: bool = True):
    """Two points, point_step 32, fields at unusual offsets, optional big-endian; 2 x 1 organised cloud."""
    order = ">" if bigendian else "<"
    xyz = np.array([[1.5, 2.5, -3.5], [4.0, 5.0, 6.0]])
    rgb = np.array([[1, 2, 3], [200, 100, 50]], np.uint8)
    buf = np.zeros((2, 32), np.uint8)
    for i in range(2):
        row = bytearray(32)
        struct.pack_into(order + "d", row, 16, xyz[i, 0])  # x as FLOAT64 at 16
        struct.pack_into(order + "f", row, 4, xyz[i, 1])
        struct.pack_into(order + "f", row, 24, xyz[i, 2])
        struct.pack_into(order + "I", row, 8, int(pack_rgb(rgb[i:i + 1])[0]))
        buf[i] = np.frombuffer(bytes(row), np.uint8)
    cls = cls_of("sensor_msgs/msg/PointCloud2")
    field_cls = cls_of("sensor_msgs/msg/PointField")
    spec = [("x", 16, PointFieldType.FLOAT64), ("y", 4, PointFieldType.FLOAT32), ("z", 24, PointFieldType.FLOAT32)]
    if with_rgb:
        spec.append(("rgb", 8, rgb_type))
    fields = [field_cls(name=n, offset=o, datatype=int(t), count=1) for n, o, t in spec]
    msg = cls(header=make_header(0.0, "f", cls), height=2, width=1, fields=fields, is_bigendian=bigendian,
              point_step=32, row_step=32, data=byte_data(buf, cls), is_dense=True)
    return msg, xyz, rgb


@pytest.mark.parametrize("bigendian", [False, True])
@pytest.mark.parametrize("rgb_type", [PointFieldType.FLOAT32, PointFieldType.UINT32])
def test_unpack_arbitrary_layout(family, bigendian, rgb_type):
    msg, xyz, rgb = _custom_cloud(family, bigendian, rgb_type)
    xyz2, rgb2 = pointcloud2_to_xyz_rgb(msg)
    np.testing.assert_allclose(xyz2, xyz, rtol=1e-6)
    np.testing.assert_array_equal(rgb2, rgb)


def test_unpack_without_colour(family):
    msg, xyz, _ = _custom_cloud(family, False, PointFieldType.FLOAT32, with_rgb=False)
    xyz2, rgb2 = pointcloud2_to_xyz_rgb(msg)
    assert rgb2 is None
    np.testing.assert_allclose(xyz2, xyz, rtol=1e-6)


def test_nan_points_are_not_dense_and_white_default(family):
    xyz = np.array([[0.0, 0.0, 1.0], [np.nan, 0.0, 0.0]])
    msg = xyz_rgb_to_pointcloud2(xyz, None, "map", msg_cls=family("sensor_msgs/msg/PointCloud2"))
    assert not msg.is_dense
    _, rgb = pointcloud2_to_xyz_rgb(msg)
    assert (rgb == 255).all()


def test_empty_cloud(family):
    msg = xyz_rgb_to_pointcloud2(np.zeros((0, 3)), np.zeros((0, 3), np.uint8), "map",
                                 msg_cls=family("sensor_msgs/msg/PointCloud2"))
    xyz, rgb = pointcloud2_to_xyz_rgb(msg)
    assert xyz.shape == (0, 3) and rgb.shape == (0, 3)


def test_bad_inputs_raise(family):
    cls = family("sensor_msgs/msg/PointCloud2")
    with pytest.raises(MessageError, match=r"\(N, 3\)"):
        xyz_rgb_to_pointcloud2(np.zeros((4, 2)), None, "map", msg_cls=cls)
    with pytest.raises(MessageError, match="uint8"):
        xyz_rgb_to_pointcloud2(np.zeros((4, 3)), np.zeros((4, 3)), "map", msg_cls=cls)
    msg, _, _ = _custom_cloud(family, False, PointFieldType.FLOAT32, with_rgb=False)
    msg.fields = [f for f in msg.fields if f.name != "z"]
    with pytest.raises(MessageError, match="x, y and z"):
        pointcloud2_to_xyz_rgb(msg)


def test_rosbags_cloud_reads_in_rclpy(typestore):
    pytest.importorskip("rclpy")
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import PointCloud2

    xyz = RNG.normal(size=(10, 3)).astype(np.float32)
    rgb = RNG.integers(0, 256, (10, 3), dtype=np.uint8)
    msg = xyz_rgb_to_pointcloud2(xyz, rgb, "map", msg_cls=typestore.types["sensor_msgs/msg/PointCloud2"])
    raw = bytes(typestore.serialize_cdr(msg, "sensor_msgs/msg/PointCloud2"))
    xyz2, rgb2 = pointcloud2_to_xyz_rgb(deserialize_message(raw, PointCloud2))
    np.testing.assert_array_equal(xyz2, xyz)
    np.testing.assert_array_equal(rgb2, rgb)
