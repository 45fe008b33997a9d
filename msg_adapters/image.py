"""sensor_msgs/Image and sensor_msgs/CompressedImage <-> numpy RGB (either message family).

Reading is duck-typed (any object with the message's fields). Every reader returns an
(H, W, 3) uint8 RGB array, the image convention of the core (:mod:`panoimager_ros.core.types`).
``mono16`` is scaled to 8 bits with ``round(v / 257)`` (0 -> 0, 65535 -> 255).
"""

from __future__ import annotations

import enum
from typing import Any

import cv2
import numpy as np

from msg_adapters._ros import byte_data, data_to_numpy, make_header, resolve_class
from msg_adapters.errors import MessageError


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


IMAGE_MSGTYPE = "sensor_msgs/msg/Image"  # raw image
COMPRESSED_IMAGE_MSGTYPE = "sensor_msgs/msg/CompressedImage"  # jpeg / png image
IMAGE_TYPES: tuple[str, ...] = (IMAGE_MSGTYPE, COMPRESSED_IMAGE_MSGTYPE)  # the message types msg_to_numpy reads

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
        raise MessageError(f"{source} encoding '{encoding}'",
                         f"one of the supported encodings {list(SUPPORTED_ENCODINGS)}") from None


# ------------------------------------------------------------------ raw Image

def _rows(msg: Any, enc: ImageEncoding, source: str, max_pixels: int = 0) -> np.ndarray:
    """The (H, row_bytes) uint8 pixel rows of an Image, skipping the row padding of ``step`` (a view)."""
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    channels, depth = _LAYOUT[enc]
    row_bytes = w * channels * depth
    if h <= 0 or w <= 0:
        raise MessageError(f"{source} size {w}x{h}", "a non-empty image (width, height > 0)")
    check_pixels(w, h, max_pixels, source)
    if step < row_bytes:
        raise MessageError(f"{source} step {step}",
                         f"step >= width * {channels * depth} bytes = {row_bytes} for {enc.value}")
    buf = data_to_numpy(msg.data)
    need = step * (h - 1) + row_bytes
    if buf.size < need:
        raise MessageError(f"{source} data ({buf.size} bytes)",
                         f"at least {need} bytes for {w}x{h} {enc.value} with step {step}")
    return np.ndarray(shape=(h, row_bytes), dtype=np.uint8, buffer=buf, strides=(step, 1))


def check_pixels(width: int, height: int, max_pixels: int, source: str) -> None:
    """Refuse an image of more than ``max_pixels`` pixels (0 = no cap) before it is decoded or copied."""
    if max_pixels > 0 and width * height > max_pixels:
        raise ImageTooLargeError(f"{source} size {width}x{height} ({width * height} pixels)",
                                 f"at most {max_pixels} pixels (node parameter max_decoded_pixels); refused unread")


class ImageTooLargeError(MessageError):
    """An image (or a compressed image's header) larger than the decoded-pixel cap."""


def downscale(rgb: np.ndarray, max_height: int) -> np.ndarray:
    """Area-downscale an (H, W, C) image to ``max_height`` rows (width scaled alike); smaller ones unchanged.

    Halves (2x2 area means, OpenCV's fast path) while that keeps at least ``max_height`` rows,
    then area-resizes the rest of the way (a factor below 2): 2-3x faster than one area resize
    by a non-integer factor on a 3840x1920 frame, with a box filter of about the same width.
    """
    h, w = rgb.shape[:2]
    if max_height <= 0 or h <= max_height:
        return rgb
    new_w = max(1, int(round(w * max_height / h)))
    out = rgb
    while out.shape[0] // 2 >= max_height and out.shape[0] % 2 == 0 and out.shape[1] % 2 == 0:
        out = cv2.resize(out, (out.shape[1] // 2, out.shape[0] // 2), interpolation=cv2.INTER_AREA)
    if out.shape[0] != max_height:
        out = cv2.resize(out, (new_w, max_height), interpolation=cv2.INTER_AREA)
    return out


def _mono16_to_8(values: np.ndarray) -> np.ndarray:
    """uint16 -> uint8 with round(v / 257)."""
    return ((values.astype(np.uint32) + 128) // 257).astype(np.uint8)


def image_to_numpy(msg: Any, source: str = "image", max_height: int = 0, max_pixels: int = 0) -> np.ndarray:
    """sensor_msgs/Image -> (H, W, 3) uint8 RGB.

    Args:
        msg: an Image of either family (rgb8, bgr8, rgba8, bgra8, mono8, mono16).
        source: name used in errors (the topic).
        max_height: downscale (area) to at most this many rows on the way (0 = full size).
        max_pixels: refuse (ImageTooLargeError) an image of more pixels (0 = no cap).
    """
    enc = parse_encoding(msg.encoding, source)
    rows = _rows(msg, enc, source, max_pixels)
    h, w = int(msg.height), int(msg.width)
    if enc is ImageEncoding.MONO16:
        order = ">" if int(msg.is_bigendian) else "<"
        gray = _mono16_to_8(rows.view(np.dtype(f"{order}u2")).reshape(h, w))
        return np.repeat(downscale(gray, max_height)[:, :, None], 3, axis=2)
    channels, _ = _LAYOUT[enc]
    px = rows.reshape(h, w, channels) if rows.flags.c_contiguous else rows.copy().reshape(h, w, channels)
    if enc is ImageEncoding.MONO8:
        return np.repeat(downscale(px[:, :, 0], max_height)[:, :, None], 3, axis=2)
    small = downscale(px, max_height)  # a new array when it shrank; else still a view of msg.data
    if small is px:
        small = px.copy()
    small = small[:, :, :3]
    if enc in (ImageEncoding.BGR8, ImageEncoding.BGRA8):
        small = small[:, :, ::-1]
    return np.ascontiguousarray(small)


def _pixels_for(arr: np.ndarray, enc: ImageEncoding) -> np.ndarray:
    """RGB/RGBA/gray input -> the pixel array laid out as ``enc``."""
    a = np.asarray(arr)
    if enc in (ImageEncoding.MONO8, ImageEncoding.MONO16):
        if a.ndim != 2:
            raise MessageError(f"array {a.shape} for {enc.value}", "an (H, W) single-channel array")
        return a.astype(np.uint16 if enc is ImageEncoding.MONO16 else np.uint8)
    if a.ndim != 3 or a.shape[2] not in (3, 4) or a.dtype != np.uint8:
        raise MessageError(f"array {a.shape} {a.dtype} for {enc.value}", "an (H, W, 3) or (H, W, 4) uint8 RGB(A) array")
    rgb = a[:, :, :3]
    if enc in (ImageEncoding.RGB8, ImageEncoding.BGR8):
        return rgb if enc is ImageEncoding.RGB8 else rgb[:, :, ::-1]
    alpha = a[:, :, 3:] if a.shape[2] == 4 else np.full(a.shape[:2] + (1,), 255, np.uint8)
    color = rgb if enc is ImageEncoding.RGBA8 else rgb[:, :, ::-1]
    return np.concatenate([color, alpha], axis=2)


def numpy_to_image(arr: np.ndarray, encoding: ImageEncoding | str = ImageEncoding.RGB8, stamp: float | Any = 0.0,
                   frame_id: str = "", msg_cls: type | None = None) -> Any:
    """Numpy image -> sensor_msgs/Image (little-endian, unpadded rows).

    Args:
        arr: (H, W, 3|4) uint8 RGB(A) for colour encodings, (H, W) uint8 / uint16 for mono8 / mono16.
        encoding: output encoding; colour channels are reordered for bgr8 / bgra8.
        stamp: seconds or a builtin_interfaces/Time.
        frame_id: header frame.
        msg_cls: Image class (rclpy by default, or a rosbags typestore class).
    """
    enc = parse_encoding(encoding, "numpy_to_image")
    cls = msg_cls if msg_cls is not None else resolve_class(IMAGE_MSGTYPE)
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
    raise MessageError(f"{source} format '{fmt}'",
                     "a jpeg or png CompressedImage ('jpeg', 'png', '<enc>; jpeg compressed bgr8')")


def compressed_to_numpy(msg: Any, source: str = "compressed image", max_height: int = 0,
                        max_pixels: int = 0) -> np.ndarray:
    """sensor_msgs/CompressedImage (jpeg or png) -> (H, W, 3) uint8 RGB.

    The size is read from the stream's header first: an image of more than ``max_pixels``
    pixels (a decompression bomb) is refused unread. With ``max_height`` a JPEG is decoded at
    the smallest DCT scale (1/2, 1/4, 1/8) that keeps at least ``max_height`` rows, then
    area-downscaled to ``max_height`` rows.
    """
    codec = parse_codec(msg.format, source)
    buf = data_to_numpy(msg.data)
    size = header_size(buf.tobytes()[:65536], codec) if buf.size else None
    if size is None:
        raise MessageError(f"{source} data ({buf.size} bytes, format '{msg.format}')",
                         f"a decodable {codec.value} byte stream (no image size in its header)")
    check_pixels(size[0], size[1], max_pixels, source)
    flag = cv2.IMREAD_COLOR
    if codec is ImageCodec.JPEG and max_height > 0:
        for factor, reduced in ((8, cv2.IMREAD_REDUCED_COLOR_8), (4, cv2.IMREAD_REDUCED_COLOR_4),
                                (2, cv2.IMREAD_REDUCED_COLOR_2)):
            if size[1] // factor >= max_height:
                flag = reduced
                break
    decoded = cv2.imdecode(buf, flag)
    if decoded is None:
        raise MessageError(f"{source} data ({buf.size} bytes, format '{msg.format}')",
                         "a decodable jpeg or png byte stream")
    return cv2.cvtColor(downscale(decoded, max_height), cv2.COLOR_BGR2RGB)


def header_size(head: bytes, codec: ImageCodec) -> tuple[int, int] | None:
    """(width, height) from the first bytes of a PNG (IHDR) or JPEG (SOFn marker); None if not found."""
    if codec is ImageCodec.PNG:
        if len(head) >= 24 and head[:8] == b"\x89PNG\r\n\x1a\n" and head[12:16] == b"IHDR":
            return int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")
        return None
    if head[:2] != b"\xff\xd8":
        return None
    i = 2
    while i + 9 <= len(head):
        if head[i] != 0xFF:
            return None
        marker = head[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:  # no length field
            i += 2
            continue
        length = int.from_bytes(head[i + 2:i + 4], "big")
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):  # SOFn
            return int.from_bytes(head[i + 7:i + 9], "big"), int.from_bytes(head[i + 5:i + 7], "big")
        i += 2 + length
    return None


def numpy_to_compressed(arr: np.ndarray, stamp: float | Any = 0.0, frame_id: str = "",
                        fmt: ImageCodec = ImageCodec.JPEG, quality: int = 90,
                        msg_cls: type | None = None) -> Any:
    """(H, W, 3) uint8 RGB -> sensor_msgs/CompressedImage, format 'rgb8; <codec> compressed bgr8'.

    ``quality`` is the JPEG quality (0-100); PNG is lossless.
    """
    a = np.asarray(arr)
    if a.ndim != 3 or a.shape[2] != 3 or a.dtype != np.uint8:
        raise MessageError(f"array {a.shape} {a.dtype}", "an (H, W, 3) uint8 RGB array to compress")
    cls = msg_cls if msg_cls is not None else resolve_class(COMPRESSED_IMAGE_MSGTYPE)
    params = [int(cv2.IMWRITE_JPEG_QUALITY), int(quality)] if fmt is ImageCodec.JPEG else []
    ok, enc = cv2.imencode(f".{'jpg' if fmt is ImageCodec.JPEG else 'png'}", a[:, :, ::-1], params)
    if not ok:
        raise MessageError(f"array {a.shape}", f"an image OpenCV can encode as {fmt.value}")
    return cls(header=make_header(stamp, frame_id, cls), format=f"rgb8; {fmt.value} compressed bgr8",
               data=byte_data(enc.reshape(-1), cls))


def is_compressed(msg: Any) -> bool:
    """True for a CompressedImage (has ``format``, no ``encoding``)."""
    return hasattr(msg, "format") and not hasattr(msg, "encoding")


def msg_to_numpy(msg: Any, source: str = "image", max_height: int = 0, max_pixels: int = 0) -> np.ndarray:
    """Image or CompressedImage (dispatch on fields) -> (H, W, 3) uint8 RGB, capped and downscaled.

    ``max_height`` (0 = full size) and ``max_pixels`` (0 = no cap) as in :func:`image_to_numpy`.
    """
    if is_compressed(msg):
        return compressed_to_numpy(msg, source, max_height, max_pixels)
    if hasattr(msg, "encoding") and hasattr(msg, "step"):
        return image_to_numpy(msg, source, max_height, max_pixels)
    raise MessageError(f"{source} message of type {type(msg).__name__}",
                     "a sensor_msgs/Image or sensor_msgs/CompressedImage")
