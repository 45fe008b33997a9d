"""msg_adapters.image: Image / CompressedImage <-> numpy, rclpy and rosbags classes."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from msg_adapters.errors import MessageError
from msg_adapters.image import (
    SUPPORTED_ENCODINGS,
    ImageCodec,
    ImageEncoding,
    compressed_to_numpy,
    image_to_numpy,
    msg_to_numpy,
    numpy_to_compressed,
    numpy_to_image,
    parse_codec,
)

RNG = np.random.default_rng(0)
RGB = RNG.integers(0, 256, (5, 7, 3), dtype=np.uint8)


def _raw(cls_of, h, w, encoding, step, data, bigendian=0):
    """An Image built field by field (rosbags needs every field)."""
    from msg_adapters._ros import byte_data, make_header

    cls = cls_of("sensor_msgs/msg/Image")
    return cls(header=make_header(0.0, "cam", cls), height=h, width=w, encoding=encoding,
               is_bigendian=bigendian, step=step, data=byte_data(np.asarray(data, np.uint8), cls))


def _input_for(enc: str) -> tuple[np.ndarray, np.ndarray]:
    """(array to encode, RGB expected back)."""
    if enc == "mono8":
        return RGB[:, :, 0], np.repeat(RGB[:, :, :1], 3, axis=2)
    if enc == "mono16":
        return RGB[:, :, 0].astype(np.uint16) * 257, np.repeat(RGB[:, :, :1], 3, axis=2)
    return RGB, RGB


@pytest.mark.parametrize("enc", SUPPORTED_ENCODINGS)
def test_round_trip_every_encoding(family, enc):
    arr, expected = _input_for(enc)
    msg = numpy_to_image(arr, enc, stamp=3.5, frame_id="cam", msg_cls=family("sensor_msgs/msg/Image"))
    assert isinstance(msg, family("sensor_msgs/msg/Image"))
    assert (msg.height, msg.width, msg.encoding) == (5, 7, enc)
    assert msg.header.frame_id == "cam" and (msg.header.stamp.sec, msg.header.stamp.nanosec) == (3, 500_000_000)
    out = image_to_numpy(msg)
    assert out.shape == (5, 7, 3) and out.dtype == np.uint8
    np.testing.assert_array_equal(out, expected)


def test_default_class_is_rclpy():
    pytest.importorskip("rclpy")
    from sensor_msgs.msg import Image

    assert isinstance(numpy_to_image(RGB, ImageEncoding.RGB8), Image)


def test_bgr_swap_known_value(family):
    msg = _raw(family, 1, 1, "bgr8", 3, [10, 20, 30])
    np.testing.assert_array_equal(image_to_numpy(msg)[0, 0], [30, 20, 10])
    msg = _raw(family, 1, 1, "bgra8", 4, [10, 20, 30, 40])
    np.testing.assert_array_equal(image_to_numpy(msg)[0, 0], [30, 20, 10])
    msg = _raw(family, 1, 1, "rgba8", 4, [10, 20, 30, 40])
    np.testing.assert_array_equal(image_to_numpy(msg)[0, 0], [10, 20, 30])
    out = numpy_to_image(np.array([[[1, 2, 3]]], np.uint8), "bgr8", msg_cls=family("sensor_msgs/msg/Image"))
    np.testing.assert_array_equal(np.asarray(out.data), [3, 2, 1])


def test_step_with_row_padding(family):
    h, w, pad = 3, 4, 5
    rows = RNG.integers(0, 256, (h, w * 3), dtype=np.uint8)
    padded = np.concatenate([rows, np.full((h, pad), 77, np.uint8)], axis=1)
    msg = _raw(family, h, w, "rgb8", w * 3 + pad, padded.reshape(-1))
    np.testing.assert_array_equal(image_to_numpy(msg), rows.reshape(h, w, 3))
    # the last row's padding may be absent
    msg = _raw(family, h, w, "rgb8", w * 3 + pad, padded.reshape(-1)[:-pad])
    np.testing.assert_array_equal(image_to_numpy(msg), rows.reshape(h, w, 3))


@pytest.mark.parametrize("bigendian", [0, 1])
def test_mono16_endianness_and_scaling(family, bigendian):
    values = np.array([[0, 257, 65535, 128 * 257 + 100]], dtype=np.uint16)
    expected = np.rint(values / 257.0).astype(np.uint8)
    data = values.astype(">u2" if bigendian else "<u2").view(np.uint8).reshape(-1)
    msg = _raw(family, 1, 4, "mono16", 8, data, bigendian=bigendian)
    out = image_to_numpy(msg)
    np.testing.assert_array_equal(out[..., 0], expected)
    np.testing.assert_array_equal(out[..., 0], out[..., 2])


def test_bad_encoding_names_topic_and_supported_list(family):
    msg = _raw(family, 1, 1, "32FC1", 4, [0, 0, 0, 0])
    with pytest.raises(MessageError, match="^/camera/image encoding '32FC1':") as err:
        image_to_numpy(msg, source="/camera/image")
    text = str(err.value)
    assert "/camera/image" in text and "32FC1" in text
    assert all(enc in text for enc in SUPPORTED_ENCODINGS)


def test_bad_sizes_raise(family):
    with pytest.raises(MessageError, match="step"):
        image_to_numpy(_raw(family, 2, 2, "rgb8", 5, np.zeros(12)))
    with pytest.raises(MessageError, match="bytes"):
        image_to_numpy(_raw(family, 2, 2, "rgb8", 6, np.zeros(7)))
    with pytest.raises(MessageError, match=r"^array \(2, 2\) uint8 for rgb8:"):
        numpy_to_image(np.zeros((2, 2), np.uint8), "rgb8", msg_cls=family("sensor_msgs/msg/Image"))
    with pytest.raises(MessageError, match=r"^array \(2, 2, 3\) for mono8:"):
        numpy_to_image(np.zeros((2, 2, 3), np.uint8), "mono8", msg_cls=family("sensor_msgs/msg/Image"))


def _smooth(h=32, w=48) -> np.ndarray:
    y, x = np.mgrid[0:h, 0:w]
    return np.stack([x * 255 // w, y * 255 // h, (x + y) * 255 // (w + h)], axis=2).astype(np.uint8)


def test_png_round_trip_is_exact(family):
    img = _smooth()
    msg = numpy_to_compressed(img, 1.0, "cam", fmt=ImageCodec.PNG, msg_cls=family("sensor_msgs/msg/CompressedImage"))
    assert "png" in msg.format
    np.testing.assert_array_equal(compressed_to_numpy(msg), img)
    np.testing.assert_array_equal(msg_to_numpy(msg), img)


def test_jpeg_round_trip_is_close(family):
    img = _smooth()
    msg = numpy_to_compressed(img, 1.0, "cam", fmt=ImageCodec.JPEG, quality=95,
                              msg_cls=family("sensor_msgs/msg/CompressedImage"))
    assert msg.format == "rgb8; jpeg compressed bgr8"
    out = compressed_to_numpy(msg)
    assert out.shape == img.shape
    assert np.abs(out.astype(int) - img.astype(int)).mean() < 3.0
    # channel order survives: the red ramp grows along x
    assert out[16, -1, 0] > out[16, 0, 0] + 200


@pytest.mark.parametrize("fmt, codec", [("jpeg", ImageCodec.JPEG), ("JPG", ImageCodec.JPEG), ("png", ImageCodec.PNG),
                                        ("rgb8; jpeg compressed bgr8", ImageCodec.JPEG),
                                        ("bgr8; png compressed bgr8", ImageCodec.PNG)])
def test_parse_codec(fmt, codec):
    assert parse_codec(fmt) is codec


def test_bad_compressed_raises(family, typestore):
    from msg_adapters._ros import byte_data, make_header

    cls = family("sensor_msgs/msg/CompressedImage")
    with pytest.raises(MessageError, match="tiff"):
        parse_codec("tiff", "/cam/compressed")
    junk = cls(header=make_header(0.0, "", cls), format="jpeg", data=byte_data(np.arange(20, dtype=np.uint8), cls))
    with pytest.raises(MessageError, match="decodable"):
        compressed_to_numpy(junk)


def test_msg_to_numpy_dispatch_and_duck_typing():
    class Duck:  # any object with Image fields
        encoding, height, width, step, is_bigendian = "rgb8", 5, 7, 21, 0
        data = RGB.tobytes()

    np.testing.assert_array_equal(msg_to_numpy(Duck()), RGB)
    with pytest.raises(MessageError, match="Image or sensor_msgs/CompressedImage"):
        msg_to_numpy(object())


def test_cdr_between_families(typestore):
    """A rosbags-built Image serializes to CDR that rclpy deserializes to the same pixels."""
    pytest.importorskip("rclpy")
    from rclpy.serialization import deserialize_message, serialize_message
    from sensor_msgs.msg import Image

    msg = numpy_to_image(RGB, "bgr8", 2.0, "cam", msg_cls=typestore.types["sensor_msgs/msg/Image"])
    as_rclpy = deserialize_message(bytes(typestore.serialize_cdr(msg, "sensor_msgs/msg/Image")), Image)
    np.testing.assert_array_equal(image_to_numpy(as_rclpy), RGB)
    back = typestore.deserialize_cdr(serialize_message(as_rclpy), "sensor_msgs/msg/Image")
    np.testing.assert_array_equal(image_to_numpy(back), RGB)


def test_no_rclpy_import_at_module_import():
    code = ("import sys, msg_adapters.image, msg_adapters.pointcloud, msg_adapters.poses, "
            "msg_adapters.slam_status; assert 'rclpy' not in sys.modules, 'rclpy imported'")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)


# ------------------------------------------------------------------ caps and downscale on arrival

def _erp(h: int) -> np.ndarray:
    import cv2

    small = np.random.default_rng(h).integers(0, 256, (8, 16, 3), dtype=np.uint8)
    return cv2.resize(small, (2 * h, h), interpolation=cv2.INTER_LINEAR)


@pytest.mark.parametrize("fmt", [ImageCodec.JPEG, ImageCodec.PNG])
def test_header_size_reads_png_and_jpeg(fmt):
    import cv2

    from msg_adapters.image import header_size

    for h in (8, 300, 1000):
        data = bytes(numpy_to_compressed(_erp(h), fmt=fmt, msg_cls=None).data)
        assert header_size(data, fmt) == (2 * h, h)
    ok, prog = cv2.imencode(".jpg", _erp(200), [int(cv2.IMWRITE_JPEG_PROGRESSIVE), 1])
    assert ok and header_size(prog.tobytes(), ImageCodec.JPEG) == (400, 200)
    assert header_size(b"\xff\xd8" + b"\x00" * 20, ImageCodec.JPEG) is None
    assert header_size(b"not a png at all, nope", ImageCodec.PNG) is None


def test_decompression_bomb_is_refused_before_decoding(family):
    import zlib

    from msg_adapters._ros import byte_data, make_header
    from msg_adapters.image import ImageTooLargeError

    cls = family("sensor_msgs/msg/CompressedImage")
    # a PNG header announcing 16384 x 8192 pixels (402 MB decoded), then a truncated stream:
    # decoding it would fail, so "refused" proves the cap acted on the header alone
    ihdr = (16384).to_bytes(4, "big") + (8192).to_bytes(4, "big") + bytes([8, 2, 0, 0, 0])
    head = b"\x89PNG\r\n\x1a\n" + (13).to_bytes(4, "big") + b"IHDR" + ihdr + zlib.crc32(b"IHDR" + ihdr).to_bytes(4, "big")
    bomb = cls(header=make_header(0.0, "", cls), format="png", data=byte_data(np.frombuffer(head, np.uint8), cls))
    with pytest.raises(ImageTooLargeError, match="16384x8192.*max_decoded_pixels"):
        compressed_to_numpy(bomb, "/cam/compressed", max_pixels=8192 * 4096)
    raw = numpy_to_image(_erp(64), "rgb8", msg_cls=family("sensor_msgs/msg/Image"))
    with pytest.raises(ImageTooLargeError, match="128x64"):
        msg_to_numpy(raw, "/cam", max_pixels=128 * 64 - 1)
    assert msg_to_numpy(raw, "/cam", max_pixels=128 * 64).shape == (64, 128, 3)


@pytest.mark.parametrize("enc", ["rgb8", "bgr8", "rgba8", "mono8"])
def test_raw_downscale_on_arrival_matches_area_resize(family, enc):
    import cv2

    full = _erp(512)
    arr = full[:, :, 0] if enc == "mono8" else full
    msg = numpy_to_image(arr, enc, msg_cls=family("sensor_msgs/msg/Image"))
    got = image_to_numpy(msg, "/cam", max_height=128)
    expected = cv2.resize(full, (256, 128), interpolation=cv2.INTER_AREA)
    if enc == "mono8":
        expected = np.repeat(cv2.resize(full[:, :, 0], (256, 128), interpolation=cv2.INTER_AREA)[:, :, None], 3, 2)
    assert got.shape == (128, 256, 3) and got.dtype == np.uint8 and got.flags.c_contiguous
    assert np.abs(got.astype(int) - expected.astype(int)).max() <= 1
    assert image_to_numpy(msg, "/cam", max_height=1024).shape == (512, 1024, 3)  # never upscaled


def test_padded_rows_downscale(family):
    import cv2

    full = _erp(64)
    step = 128 * 3 + 16
    padded = np.zeros((64, step), np.uint8)
    padded[:, :128 * 3] = full.reshape(64, -1)
    msg = _raw(family, 64, 128, "rgb8", step, padded.reshape(-1))
    got = image_to_numpy(msg, "/cam", max_height=32)
    assert np.abs(got.astype(int) - cv2.resize(full, (64, 32), interpolation=cv2.INTER_AREA).astype(int)).max() <= 1


def test_jpeg_reduced_decode_is_close_to_full_decode_then_resize(family):
    import cv2

    full = _erp(1024)
    msg = numpy_to_compressed(full, fmt=ImageCodec.JPEG, quality=95, msg_cls=family("sensor_msgs/msg/CompressedImage"))
    got = compressed_to_numpy(msg, "/cam", max_height=256)
    reference = cv2.resize(compressed_to_numpy(msg, "/cam"), (512, 256), interpolation=cv2.INTER_AREA)
    assert got.shape == (256, 512, 3)
    assert np.abs(got.astype(float) - reference.astype(float)).mean() < 2.0
    assert compressed_to_numpy(msg, "/cam", max_height=200).shape == (200, 400, 3)
