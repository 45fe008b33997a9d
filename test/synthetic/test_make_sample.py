"""The demo sample writer is deterministic, and the committed sample reads back."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from panoimager_ros.io.tum import read_tum
from panoimager_ros.synthetic.make_sample import DEFAULT_DIR, SampleConfig, main, make_sample


def _files(bag: Path) -> dict[str, bytes]:
    return {f.name: f.read_bytes() for f in sorted(bag.iterdir())}


def test_make_sample_is_deterministic(tmp_path: Path) -> None:
    cfg = SampleConfig(height=16, num_panos=3)
    a = make_sample(tmp_path / "a", cfg)
    b = make_sample(tmp_path / "b", cfg)
    assert _files(a) == _files(b) and set(_files(a)) == {"metadata.yaml", "demo_bag.mcap"}
    assert (tmp_path / "a" / "demo_gt.tum").read_bytes() == (tmp_path / "b" / "demo_gt.tum").read_bytes()
    assert main(["-o", str(tmp_path / "c"), "--height", "8"]) == 0
    assert (tmp_path / "c" / "demo_bag" / "metadata.yaml").is_file()


def test_committed_sample_reads_back() -> None:
    from rosbags.highlevel import AnyReader

    bag = DEFAULT_DIR / "demo_bag"
    counts: dict[str, int] = {}
    with AnyReader([bag]) as reader:
        for conn, _, raw in reader.messages():
            counts[conn.topic] = counts.get(conn.topic, 0) + 1
            if conn.msgtype == "sensor_msgs/msg/CompressedImage":
                msg = reader.deserialize(raw, conn.msgtype)
                img = cv2.imdecode(np.asarray(msg.data, dtype=np.uint8), cv2.IMREAD_COLOR)
                assert img.shape == (SampleConfig.height, 2 * SampleConfig.height, 3)
    assert counts == {"/camera/pano/image_raw/compressed": 4, "/ground_truth/pose": 4, "/slam/status": 2}
    stamps, poses = read_tum(DEFAULT_DIR / "demo_gt.tum")
    assert len(stamps) == len(poses) == 4
