"""sensor_msgs/PointCloud2 <-> numpy xyz + rgb (either message family).

Writing uses the layout RViz reads: x, y, z FLOAT32 at offsets 0, 4, 8 and ``rgb`` FLOAT32 at
offset 12 whose 32 bits hold ``0x00RRGGBB``; point_step 16, height 1, little-endian.
Reading handles any field offsets / point_step / row_step, either endianness, and ``rgb`` or
``rgba`` stored as FLOAT32 or UINT32.
"""

from __future__ import annotations

import enum
from typing import Any

import numpy as np

from msg_adapters._ros import byte_data, data_to_numpy, make_header, resolve_class
from msg_adapters.errors import MessageError


class PointFieldType(enum.IntEnum):
    """sensor_msgs/PointField datatype constants."""

    INT8 = 1
    UINT8 = 2
    INT16 = 3
    UINT16 = 4
    INT32 = 5
    UINT32 = 6
    FLOAT32 = 7
    FLOAT64 = 8


_NUMPY_CODE: dict[PointFieldType, str] = {
    PointFieldType.INT8: "i1", PointFieldType.UINT8: "u1", PointFieldType.INT16: "i2",
    PointFieldType.UINT16: "u2", PointFieldType.INT32: "i4", PointFieldType.UINT32: "u4",
    PointFieldType.FLOAT32: "f4", PointFieldType.FLOAT64: "f8",
}

POINT_STEP = 16  # bytes per point written by xyz_rgb_to_pointcloud2
XYZRGB_DTYPE = np.dtype({"names": ["x", "y", "z", "rgb"], "formats": ["<f4", "<f4", "<f4", "<u4"],
                         "offsets": [0, 4, 8, 12], "itemsize": POINT_STEP})


def pack_rgb(rgb: np.ndarray) -> np.ndarray:
    """(N, 3) uint8 -> (N,) uint32 ``0x00RRGGBB``."""
    c = np.asarray(rgb, dtype=np.uint32)
    return (c[:, 0] << 16) | (c[:, 1] << 8) | c[:, 2]


def unpack_rgb(packed: np.ndarray) -> np.ndarray:
    """(N,) uint32 ``0x00RRGGBB`` -> (N, 3) uint8."""
    p = np.asarray(packed, dtype=np.uint32)
    return np.stack([(p >> 16) & 0xFF, (p >> 8) & 0xFF, p & 0xFF], axis=1).astype(np.uint8)


def _point_fields(cls: type) -> list[Any]:
    field_cls = resolve_class("sensor_msgs/msg/PointField", cls)
    names = ("x", "y", "z", "rgb")
    return [field_cls(name=n, offset=4 * i, datatype=int(PointFieldType.FLOAT32), count=1)
            for i, n in enumerate(names)]


def xyz_rgb_to_pointcloud2(xyz: np.ndarray, rgb: np.ndarray | None, frame_id: str, stamp: float | Any = 0.0,
                           msg_cls: type | None = None) -> Any:
    """Points -> sensor_msgs/PointCloud2 (height 1, point_step 16, rgb as packed FLOAT32).

    Args:
        xyz: (N, 3) point positions in ``frame_id``.
        rgb: (N, 3) uint8 colours, or None for white.
        frame_id: header frame.
        stamp: seconds or a builtin_interfaces/Time.
        msg_cls: PointCloud2 class (rclpy by default, or a rosbags typestore class).
    """
    pts = np.asarray(xyz, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise MessageError(f"point array {pts.shape}", "an (N, 3) array of xyz positions")
    n = pts.shape[0]
    cols = np.full((n, 3), 255, np.uint8) if rgb is None else np.asarray(rgb)
    if cols.shape != (n, 3) or cols.dtype != np.uint8:
        raise MessageError(f"colour array {cols.shape} {cols.dtype}", f"an ({n}, 3) uint8 RGB array")
    cloud = np.zeros(n, dtype=XYZRGB_DTYPE)
    cloud["x"], cloud["y"], cloud["z"] = pts[:, 0], pts[:, 1], pts[:, 2]
    cloud["rgb"] = pack_rgb(cols)
    cls = msg_cls if msg_cls is not None else resolve_class("sensor_msgs/msg/PointCloud2")
    return cls(header=make_header(stamp, frame_id, cls), height=1, width=n, fields=_point_fields(cls),
               is_bigendian=False, point_step=POINT_STEP, row_step=POINT_STEP * n,
               data=byte_data(cloud.view(np.uint8), cls), is_dense=bool(np.isfinite(pts).all()))


def _field_dtype(msg: Any, names: tuple[str, ...], bits_field: str = "") -> np.dtype:
    """Structured dtype picking ``names`` at their offsets; ``bits_field`` (4-byte) is read as raw uint32."""
    order = ">" if bool(msg.is_bigendian) else "<"
    by_name = {f.name: f for f in msg.fields}
    formats, offsets = [], []
    for name in names:
        f = by_name[name]
        try:
            code = _NUMPY_CODE[PointFieldType(int(f.datatype))]
        except ValueError:
            raise MessageError(f"PointCloud2 field '{name}' datatype {f.datatype}",
                             "a PointField datatype in 1..8") from None
        if name == bits_field and code[1] == "4":
            code = "u4"  # packed colour: keep the 32 bits, never convert a float value
        formats.append(order + code)
        offsets.append(int(f.offset))
    return np.dtype({"names": list(names), "formats": formats, "offsets": offsets,
                     "itemsize": int(msg.point_step)})


def _points_array(msg: Any, dtype: np.dtype) -> np.ndarray:
    """(height * width,) structured array of the cloud, honouring row_step padding."""
    h, w, step = int(msg.height), int(msg.width), int(msg.point_step)
    row_step = int(msg.row_step) if int(msg.row_step) else w * step
    buf = data_to_numpy(msg.data)
    need = row_step * (h - 1) + w * step if h > 0 else 0
    if buf.size < need or row_step < w * step:
        raise MessageError(f"PointCloud2 data ({buf.size} bytes)",
                         f"at least {need} bytes for {w}x{h} points, point_step {step}, row_step {row_step}")
    if h == 0 or w == 0:
        return np.zeros(0, dtype=dtype)
    rows = np.ndarray(shape=(h, w * step), dtype=np.uint8, buffer=buf, strides=(row_step, 1))
    return np.ascontiguousarray(rows).view(dtype).reshape(-1)


def pointcloud2_to_xyz_rgb(msg: Any) -> tuple[np.ndarray, np.ndarray | None]:
    """sensor_msgs/PointCloud2 -> (xyz (N, 3) float32, rgb (N, 3) uint8 or None without colour)."""
    names = {f.name for f in msg.fields}
    if not {"x", "y", "z"} <= names:
        raise MessageError(f"PointCloud2 fields {sorted(names)}", "fields x, y and z")
    colour = "rgb" if "rgb" in names else ("rgba" if "rgba" in names else None)
    picked = ("x", "y", "z") + ((colour,) if colour else ())
    pts = _points_array(msg, _field_dtype(msg, picked, bits_field=colour or ""))
    xyz = np.stack([pts["x"], pts["y"], pts["z"]], axis=1).astype(np.float32)
    if colour is None:
        return xyz, None
    raw = pts[colour]
    return xyz, unpack_rgb(raw.astype(np.uint32))
