"""Tests of panoimager_ros/io/inputs.py: bag and folder reading, topic selection, bad input."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from panoimager_ros.core.errors import InputError
from panoimager_ros.io.inputs import is_bag, list_image_topics, read_frames


def test_bag_round_trip_values_and_stamps(make_bag, pano) -> None:
    imgs = [pano(1), pano(2), pano(3)]
    bag = make_bag(imgs, strings=["INITIALIZING", "LOST"])
    assert is_bag(bag)
    frames = read_frames(bag)
    assert [f.stamp for f in frames] == pytest.approx([1.0, 1.5, 2.0])
    for f, img in zip(frames, imgs):
        np.testing.assert_array_equal(f.image, img)
    assert list_image_topics(bag) == {"/camera/pano/image_raw": "sensor_msgs/msg/Image"}


def test_topic_autodetect_skips_non_erp(make_bag, pano) -> None:
    square = [np.zeros((16, 16, 3), np.uint8)] * 2
    bag = make_bag([pano(1), pano(2)], topic="/z/pano", extra_topics={"/a/square": square})
    frames = read_frames(bag)
    assert {f.source for f in frames} == {"/z/pano"} and len(frames) == 2


def test_folder_reading_sorted_with_index_stamps(tmp_path, pano) -> None:
    for name, seed in (("b.png", 2), ("a.jpg", 1)):
        cv2.imwrite(str(tmp_path / name), pano(seed)[..., ::-1])
    frames = read_frames(tmp_path)
    assert [f.source for f in frames] == ["a.jpg", "b.png"] and [f.stamp for f in frames] == [0.0, 1.0]


@pytest.mark.parametrize("case, match", [
    ("missing", "nope: path does not exist"), ("no_image_topic", "bag1: bag has no image topic"),
    ("named_missing", "^topic /other: not in bag"), ("encoding", "bag1: no image topic carries 2:1 .*encoding 'yuv422'"),
    ("non_erp", r"^/cam frame at 1\.000s: expected a 2:1"), ("truncated", "bag1: could not open as a rosbag2 bag"),
    ("empty_folder", "empty: folder holds no"), ("tiny", r"^/cam frame at 1\.000s: expected a panorama of at least 64x32"),
    ("undecodable", r"broken\.jpg: could not decode the image"), ("not_an_image", "^topic /slam/status: has type std_msgs"),
])
def test_bad_inputs_name_the_input(case, match, tmp_path, make_bag, pano) -> None:
    topic = None
    if case == "missing":
        path = tmp_path / "nope"
    elif case == "no_image_topic":
        path = make_bag(strings=["OK"])
    elif case == "named_missing":
        path, topic = make_bag([pano(1), pano(2)]), "/other"
    elif case == "encoding":
        path = make_bag([pano(1)], encoding="yuv422")
    elif case == "non_erp":
        path = make_bag([np.zeros((32, 32, 3), np.uint8)], topic="/cam")
        topic = "/cam"
    elif case == "truncated":
        good = make_bag([pano(1), pano(2)])
        mcap = next(good.glob("*.mcap"))
        mcap.write_bytes(mcap.read_bytes()[: 200])
        path = good
    elif case == "tiny":  # 2:1 but below MIN_PANO_HEIGHT
        path, topic = make_bag([np.zeros((16, 32, 3), np.uint8)], topic="/cam"), "/cam"
    elif case == "undecodable":
        path = tmp_path / "photos"
        path.mkdir()
        (path / "broken.jpg").write_bytes(b"not a jpeg")
    elif case == "not_an_image":
        path, topic = make_bag([pano(1)], strings=["OK"]), "/slam/status"
    else:
        path = tmp_path / "empty"
        path.mkdir()
    with pytest.raises(InputError, match=match) as err:
        read_frames(path, topic)
    assert str(err.value).strip() and "\n" not in str(err.value)


def test_one_list_of_image_message_types() -> None:
    """inputs.py (the CLI's bag reader) and ros/logic.py (direct replay) accept the same image types."""
    from msg_adapters import image
    from panoimager_ros.io import inputs
    from panoimager_ros.ros import logic as node_core

    assert image.IMAGE_TYPES == ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
    assert inputs.IMAGE_TYPES is image.IMAGE_TYPES and node_core.IMAGE_TYPES is image.IMAGE_TYPES
