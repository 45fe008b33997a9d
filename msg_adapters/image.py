"""sensor_msgs/Image and sensor_msgs/CompressedImage <-> numpy RGB (either message family).

Reading is duck-typed (any object with the message's fields). Every reader returns an
(H, W, 3) uint8 RGB array, the image convention of the core (:mod:`panoimager_ros.types`).
``mono16`` is scaled to 8 bits with ``round(v / 257)`` (0 -> 0, 65535 -> 255).
"""

from __future__ import annotations

import enum
from typing import Any, Optional

import cv2
import numpy as np

from msg_adapters._ros import byte_data, data_to_numpy, make_header, resolve_class
from panoimager_ros.errors import InputError


class ImageEncoding(enum.Enum):
    """Raw encodings understood by :func:`image_to_numpy` / :func:`numpy_to_image`."""

    RGB8 = "rgb8"
    BGR8 = "bgr8"
    RGBA8 = "rgba8"
    BGRA8 = "bgra8"
    MONO8 = "mono8"
    MONO16 = "mono16"


class ImageCodec(enum.Enum):
    """Codecs of sensor_msgs/CompressedImage."""

    JPEG = "jpeg"
    PNG = "png"


# encoding -> (channels, bytes per channel)
_LAYOUT: dict[ImageEncoding, tuple[int, int]] = {
    ImageEncoding.RGB8: (3, 1),
    ImageEncoding.BGR8: (3, 1),
    ImageEncoding.RGBA8: (4, 1),
    ImageEncoding.BGRA8: (4, 1),
    ImageEncoding.MONO8: (1, 1),
    ImageEncoding.MONO16: (1, 2),
}
SUPPORTED_ENCODINGS: tuple[str, ...] = tuple(e.value for e in ImageEncoding)


def parse_encoding(encoding: ImageEncoding | str, source: str = "image") -> ImageEncoding:
    """Encoding string (case-insensitive) or enum -> :class:`ImageEncoding`."""
    if isinstance(encoding, ImageEncoding):
        return encoding
    try:
        return ImageEncoding(str(encoding).strip().lower())
    except ValueError:
        raise InputError(f"{source} encoding '{encoding}'",
                         f"one of the supported encodings {list(SUPPORTED_ENCODINGS)}") from None


# ------------------------------------------------------------------ raw Image

def _rows(msg: Any, enc: ImageEncoding, source: str) -> np.ndarray:
    """The (H, row_bytes) uint8 pixel rows of an Image, skipping the row padding of ``step``."""
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    channels, depth = _LAYOUT[enc]
    row_bytes = w * channels * depth
    if h <= 0 or w <= 0:
        raise InputError(f"{source} size {w}x{h}", "a non-empty image (width, height > 0)")
    if step < row_bytes:
        raise InputError(f"{source} step {step}",
                         f"step >= width * {channels * depth} bytes = {row_bytes} for {enc.value}")
    buf = data_to_numpy(msg.data)
    need = step * (h - 1) + row_bytes
    if buf.size < need:
        raise InputError(f"{source} data ({buf.size} bytes)",
                         f"at least {need} bytes for {w}x{h} {enc.value} with step {step}")
    return np.ndarray(shape=(h, row_bytes), dtype=np.uint8, buffer=buf, strides=(step, 1)).copy()


def _mono16_to_8(values: np.ndarray) -> np.ndarray:
    """uint16 -> uint8 with round(v / 257)."""
    return ((values.astype(np.uint32) + 128) // 257).astype(np.uint8)


def image_to_numpy(msg: Any, source: str = "image") -> np.ndarray:
    """sensor_msgs/Image -> (H, W, 3) uint8 RGB.

    Args:
        msg: an Image of either family (rgb8, bgr8, rgba8, bgra8, mono8, mono16).
        source: name used in errors (the topic).
    """
    enc = parse_encoding(msg.encoding, source)
    rows = _rows(msg, enc, source)
    h, w = int(msg.height), int(msg.width)
    if enc is ImageEncoding.MONO16:
        order = ">" if int(msg.is_bigendian) else "<"
        gray = _mono16_to_8(rows.view(np.dtype(f"{order}u2")).reshape(h, w))
        return np.repeat(gray[:, :, None], 3, axis=2)
    channels, _ = _LAYOUT[enc]
    px = rows.reshape(h, w, channels)
    if enc is ImageEncoding.MONO8:
        return np.repeat(px, 3, axis=2)
    rgb = px[:, :, :3]
    if enc in (ImageEncoding.BGR8, ImageEncoding.BGRA8):
        rgb = rgb[:, :, ::-1]
    return np.ascontiguousarray(rgb)


def _pixels_for(arr: np.ndarray, enc: ImageEncoding) -> np.ndarray:
    """RGB/RGBA/gray input -> the pixel array laid out as ``enc``."""
    a = np.asarray(arr)
    if enc in (ImageEncoding.MONO8, ImageEncoding.MONO16):
        if a.ndim != 2:
            raise InputError(f"array {a.shape} for {enc.value}", "an (H, W) single-channel array")
        return a.astype(np.uint16 if enc is ImageEncoding.MONO16 else np.uint8)
    if a.ndim != 3 or a.shape[2] not in (3, 4) or a.dtype != np.uint8:
        raise InputError(f"array {a.shape} {a.dtype} for {enc.value}", "an (H, W, 3) or (H, W, 4) uint8 RGB(A) array")
    rgb = a[:, :, :3]
    if enc in (ImageEncoding.RGB8, ImageEncoding.BGR8):
        return rgb if enc is ImageEncoding.RGB8 else rgb[:, :, ::-1]
    alpha = a[:, :, 3:] if a.shape[2] == 4 else np.full(a.shape[:2] + (1,), 255, np.uint8)
    color = rgb if enc is ImageEncoding.RGBA8 else rgb[:, :, ::-1]
    return np.concatenate([color, alpha], axis=2)


def numpy_to_image(arr: np.ndarray, encoding: ImageEncoding | str = ImageEncoding.RGB8, stamp: float | Any = 0.0,
                   frame_id: str = "", msg_cls: Optional[type] = None) -> Any:
    """Numpy image -> sensor_msgs/Image (little-endian, unpadded rows).

    Args:
        arr: (H, W, 3|4) uint8 RGB(A) for colour encodings, (H, W) uint8 / uint16 for mono8 / mono16.
        encoding: output encoding; colour channels are reordered for bgr8 / bgra8.
        stamp: seconds or a builtin_interfaces/Time.
        frame_id: header frame.
        msg_cls: Image class (rclpy by default, or a rosbags typestore class).
    """
    enc = parse_encoding(encoding, "numpy_to_image")
    cls = msg_cls if msg_cls is not None else resolve_class("sensor_msgs/msg/Image")
    px = np.ascontiguousarray(_pixels_for(arr, enc))
    if enc is ImageEncoding.MONO16:
        px = px.astype("<u2")
    h, w = px.shape[:2]
    channels, depth = _LAYOUT[enc]
    return cls(header=make_header(stamp, frame_id, cls), height=h, width=w, encoding=enc.value,
               is_bigendian=0, step=w * channels * depth, data=byte_data(px.view(np.uint8), cls))


# ---------------------------------------------------------- CompressedImage

def parse_codec(fmt: str, source: str = "compressed image") -> ImageCodec:
    """CompressedImage.format ('jpeg', 'png', 'rgb8; jpeg compressed bgr8') -> codec."""
    text = str(fmt).lower()
    if "png" in text:
        return ImageCodec.PNG
    if "jpeg" in text or "jpg" in text:
        return ImageCodec.JPEG
    raise InputError(f"{source} format '{fmt}'",
                     "a jpeg or png CompressedImage ('jpeg', 'png', '<enc>; jpeg compressed bgr8')")


def compressed_to_numpy(msg: Any, source: str = "compressed image") -> np.ndarray:
    """sensor_msgs/CompressedImage (jpeg or png) -> (H, W, 3) uint8 RGB."""
    parse_codec(msg.format, source)
    buf = data_to_numpy(msg.data)
    decoded = cv2.imdecode(buf, cv2.IMREAD_COLOR) if buf.size else None
    if decoded is None:
        raise InputError(f"{source} data ({buf.size} bytes, format '{msg.format}')",
                         "a decodable jpeg or png byte stream")
    return cv2.cvtColor(decoded, cv2.COLOR_BGR2RGB)


def numpy_to_compressed(arr: np.ndarray, stamp: float | Any = 0.0, frame_id: str = "",
                        fmt: ImageCodec = ImageCodec.JPEG, quality: int = 90,
                        msg_cls: Optional[type] = None) -> Any:
    """(H, W, 3) uint8 RGB -> sensor_msgs/CompressedImage, format 'rgb8; <codec> compressed bgr8'.

    ``quality`` is the JPEG quality (0-100); PNG is lossless.
    """
    a = np.asarray(arr)
    if a.ndim != 3 or a.shape[2] != 3 or a.dtype != np.uint8:
        raise InputError(f"array {a.shape} {a.dtype}", "an (H, W, 3) uint8 RGB array to compress")
    cls = msg_cls if msg_cls is not None else resolve_class("sensor_msgs/msg/CompressedImage")
    params = [int(cv2.IMWRITE_JPEG_QUALITY), int(quality)] if fmt is ImageCodec.JPEG else []
    ok, enc = cv2.imencode(f".{'jpg' if fmt is ImageCodec.JPEG else 'png'}", a[:, :, ::-1], params)
    if not ok:
        raise InputError(f"array {a.shape}", f"an image OpenCV can encode as {fmt.value}")
    return cls(header=make_header(stamp, frame_id, cls), format=f"rgb8; {fmt.value} compressed bgr8",
               data=byte_data(enc.reshape(-1), cls))


def is_compressed(msg: Any) -> bool:
    """True for a CompressedImage (has ``format``, no ``encoding``)."""
    return hasattr(msg, "format") and not hasattr(msg, "encoding")


def msg_to_numpy(msg: Any, source: str = "image") -> np.ndarray:
    """Image or CompressedImage (dispatch on fields) -> (H, W, 3) uint8 RGB."""
    if is_compressed(msg):
        return compressed_to_numpy(msg, source)
    if hasattr(msg, "encoding") and hasattr(msg, "step"):
        return image_to_numpy(msg, source)
    raise InputError(f"{source} message of type {type(msg).__name__}",
                     "a sensor_msgs/Image or sensor_msgs/CompressedImage")
