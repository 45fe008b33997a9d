"""The bag writer's output is read back by rosbags (AnyReader) and by mcap + mcap_ros2."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from panoimager_ros.core.errors import InputError
from panoimager_ros.geometry.se3 import quat_wxyz_to_matrix, quat_xyzw_to_wxyz
from panoimager_ros.io.tum import read_tum
from panoimager_ros.synthetic.scenes import SceneCapture, TrajectoryKind, make_capture
from panoimager_ros.synthetic.writer import (
    JPEG_IMAGE_TOPIC,
    RAW_IMAGE_TOPIC,
    BagStorage,
    ImageFormat,
    stamp_to_ns,
    write_bag,
    write_folder,
)


@pytest.fixture(scope="module")
def capture() -> SceneCapture:
    return make_capture(TrajectoryKind.ORBIT, num_panos=3, height=16, seed=0)


def _read_rosbags(path: Path) -> dict[str, list[tuple[str, int, object]]]:
    from rosbags.highlevel import AnyReader

    out: dict[str, list[tuple[str, int, object]]] = {}
    with AnyReader([path]) as reader:
        for conn, t, raw in reader.messages():
            out.setdefault(conn.topic, []).append((conn.msgtype, t, reader.deserialize(raw, conn.msgtype)))
    return out


def _pose_matrix(msg: object) -> np.ndarray:
    o, p = msg.pose.orientation, msg.pose.position  # type: ignore[attr-defined]
    m = np.eye(4)
    m[:3, :3] = quat_wxyz_to_matrix(quat_xyzw_to_wxyz(np.array([o.x, o.y, o.z, o.w])))
    m[:3, 3] = [p.x, p.y, p.z]
    return m


def _check_common(msgs: dict, capture: SceneCapture, image_topic: str, image_type: str) -> None:
    stamps = [stamp_to_ns(p.stamp) for p in capture.panoramas]
    assert set(msgs) == {image_topic, "/slam/status", "/ground_truth/pose"}
    assert [m[0] for m in msgs[image_topic]] == [image_type] * 3
    assert [m[1] for m in msgs[image_topic]] == stamps
    for _, t, msg in msgs[image_topic]:
        assert msg.header.frame_id == "pano_camera_optical"
        assert msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec == t
    status = msgs["/slam/status"]
    assert [m[2].data for m in status] == ["INITIALIZING", "LOST"]
    assert status[0][1] < stamps[0] and stamps[1] < status[1][1] < stamps[2]  # LOST after the second
    assert [m[0] for m in msgs["/ground_truth/pose"]] == ["geometry_msgs/msg/PoseStamped"] * 3
    for (_, t, msg), pano in zip(msgs["/ground_truth/pose"], capture.panoramas):
        assert t == stamp_to_ns(pano.stamp) and msg.header.frame_id == "world"
        np.testing.assert_allclose(_pose_matrix(msg), pano.world_from_cam_gt, atol=1e-9)


@pytest.mark.parametrize("storage", list(BagStorage))
def test_raw_bag_read_by_rosbags(tmp_path: Path, capture: SceneCapture, storage: BagStorage) -> None:
    path = write_bag(capture, tmp_path / "bag", storage=storage)
    assert (path / "metadata.yaml").is_file()
    msgs = _read_rosbags(path)
    _check_common(msgs, capture, RAW_IMAGE_TOPIC, "sensor_msgs/msg/Image")
    for (_, _, msg), pano in zip(msgs[RAW_IMAGE_TOPIC], capture.panoramas):
        assert (msg.height, msg.width, msg.encoding, msg.step) == (16, 32, "rgb8", 96)
        np.testing.assert_array_equal(np.asarray(msg.data).reshape(16, 32, 3), pano.image)


def test_jpeg_sqlite_bag(tmp_path: Path, capture: SceneCapture) -> None:
    path = write_bag(capture, tmp_path / "bag", storage=BagStorage.SQLITE3, image_format=ImageFormat.JPEG)
    msgs = _read_rosbags(path)
    _check_common(msgs, capture, JPEG_IMAGE_TOPIC, "sensor_msgs/msg/CompressedImage")
    for (_, _, msg), pano in zip(msgs[JPEG_IMAGE_TOPIC], capture.panoramas):
        assert msg.format == "jpeg"
        bgr = cv2.imdecode(np.asarray(msg.data, dtype=np.uint8), cv2.IMREAD_COLOR)
        rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        assert rgb.shape == pano.image.shape
        assert np.abs(rgb.astype(int) - pano.image.astype(int)).mean() < 12  # lossy, but the same picture


def test_mcap_bag_read_by_mcap_ros2(tmp_path: Path, capture: SceneCapture) -> None:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    path = write_bag(capture, tmp_path / "bag", image_format=ImageFormat.JPEG, status_sequence=("A", "B", "C"))
    files = list(path.glob("*.mcap"))
    assert len(files) == 1
    seen: dict[str, list[tuple[str, int, object]]] = {}
    with open(files[0], "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            assert schema.encoding == "ros2msg" and channel.message_encoding == "cdr"
            seen.setdefault(channel.topic, []).append((schema.name, message.log_time, decoded))
    assert {k: len(v) for k, v in seen.items()} == {JPEG_IMAGE_TOPIC: 3, "/ground_truth/pose": 3, "/slam/status": 3}
    assert seen[JPEG_IMAGE_TOPIC][0][0] == "sensor_msgs/msg/CompressedImage"
    assert [m[1] for m in seen[JPEG_IMAGE_TOPIC]] == [stamp_to_ns(p.stamp) for p in capture.panoramas]
    assert [m[2].data for m in seen["/slam/status"]] == ["A", "B", "C"]
    np.testing.assert_allclose(_pose_matrix(seen["/ground_truth/pose"][2][2]),
                               capture.panoramas[2].world_from_cam_gt, atol=1e-9)


def test_optional_topics_and_existing_path(tmp_path: Path, capture: SceneCapture) -> None:
    path = write_bag(capture, tmp_path / "bag", status_topic=None, gt_pose_topic=None, image_topic="/pano")
    assert set(_read_rosbags(path)) == {"/pano"}
    with pytest.raises(InputError, match=r"^bag path .*bag: expected a path that does not exist"):
        write_bag(capture, path)
    write_bag(capture, path, overwrite=True)
    assert "/slam/status" in _read_rosbags(path)


def test_write_folder(tmp_path: Path, capture: SceneCapture) -> None:
    d = write_folder(capture, tmp_path / "folder", with_depth=True)
    assert sorted(p.name for p in d.glob("pano_*.png")) == ["pano_000.png", "pano_001.png", "pano_002.png"]
    rgb = cv2.cvtColor(cv2.imread(str(d / "pano_001.png")), cv2.COLOR_BGR2RGB)
    np.testing.assert_array_equal(rgb, capture.panoramas[1].image)
    np.testing.assert_array_equal(np.load(d / "depth_002.npy"), capture.panoramas[2].depth_gt)
    stamps, poses = read_tum(d / "poses.tum")
    np.testing.assert_allclose(stamps, [p.stamp for p in capture.panoramas])
    for got, pano in zip(poses, capture.panoramas):
        np.testing.assert_allclose(got, pano.world_from_cam_gt, atol=1e-8)
