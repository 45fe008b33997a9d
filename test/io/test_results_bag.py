"""panoimager_ros.io.results_bag: a job's results as an mcap bag, read back with rosbags AnyReader."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from msg_adapters.image import image_to_numpy
from msg_adapters.pointcloud import pointcloud2_to_xyz_rgb
from msg_adapters.poses import path_to_matrices, pose_array_to_matrices
from panoimager_ros.core.config import OutputConfig, PipelineConfig
from panoimager_ros.core.errors import InputError
from panoimager_ros.io import results_bag
from panoimager_ros.io.results_bag import TOPIC_CLOUD, TOPIC_PATH, TOPIC_POSES, TOPIC_RENDER, write_results_bag
from panoimager_ros.splat.erp_render import render_panorama
from panoimager_ros.splat.model import GaussianModel

RENDER_H = 8  # tiny renders keep the module fast
N_OPAQUE, N_FAINT = 300, 50


def yaw_pose(yaw: float, t: tuple[float, float, float]) -> np.ndarray:
    """world_from_cam with a rotation about the optical y axis (vertical) and a translation."""
    c, s = np.cos(yaw), np.sin(yaw)
    m = np.eye(4)
    m[:3, :3] = [[c, 0, s], [0, 1, 0], [-s, 0, c]]
    m[:3, 3] = t
    return m


@pytest.fixture(scope="module", autouse=True)
def one_torch_thread():
    """Tiny renders: one thread is fastest, and spinning threads stall on shared CI cores."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="module")
def fake_result():
    """A PipelineResult-like object: a Gaussian model, three poses, panoramas with stamps."""
    g = torch.Generator().manual_seed(0)
    n = N_OPAQUE + N_FAINT
    means = torch.randn(n, 3, generator=g) * 0.5 + torch.tensor([0.0, 0.0, 2.0])
    opac = torch.cat([torch.full((N_OPAQUE,), 0.9), torch.full((N_FAINT,), 0.05)])
    model = GaussianModel.from_activated(means, torch.full((n, 3), 0.08), opac, torch.rand(n, 3, generator=g))
    poses = [yaw_pose(0.0, (0, 0, 0)), yaw_pose(0.5, (0.3, 0, 0.1)), yaw_pose(-0.7, (-0.2, 0.05, 0.4))]
    panos = [SimpleNamespace(stamp=10.0 + 0.5 * i) for i in range(len(poses))]
    prior = SimpleNamespace(pano_world_from_cam=poses)
    return SimpleNamespace(panoramas=panos, prior=prior, fit=SimpleNamespace(model=model))


@pytest.fixture(scope="module")
def cfg():
    return PipelineConfig(output=OutputConfig(render_height=RENDER_H, cloud_min_opacity=0.3))


@pytest.fixture(scope="module")
def written(tmp_path_factory, fake_result, cfg):
    """(path, topics) of one results bag written into a fresh job folder."""
    path = write_results_bag(fake_result, cfg, tmp_path_factory.mktemp("job") / "results.mcap", frame_id="map")
    return path, read_bag(path)


def read_bag(path: Path) -> dict[str, list[tuple[str, int, object]]]:
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    out: dict[str, list[tuple[str, int, object]]] = {}
    with AnyReader([path], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        for conn, stamp, raw in reader.messages():
            out.setdefault(conn.topic, []).append((conn.msgtype, stamp, reader.deserialize(raw, conn.msgtype)))
    return out


def test_write_and_read_back(written):
    path, topics = written
    assert path.is_file() and path.suffix == ".mcap"
    assert [p.name for p in path.parent.iterdir()] == ["results.mcap"]  # no temp folder left beside it
    assert set(topics) == {TOPIC_CLOUD, TOPIC_POSES, TOPIC_PATH, TOPIC_RENDER}
    types = {t: {m[0] for m in msgs} for t, msgs in topics.items()}
    assert types == {TOPIC_CLOUD: {"sensor_msgs/msg/PointCloud2"}, TOPIC_POSES: {"geometry_msgs/msg/PoseArray"},
                     TOPIC_PATH: {"nav_msgs/msg/Path"}, TOPIC_RENDER: {"sensor_msgs/msg/Image"}}
    assert [len(topics[t]) for t in (TOPIC_CLOUD, TOPIC_POSES, TOPIC_PATH, TOPIC_RENDER)] == [1, 1, 1, 3]


def test_cloud_holds_the_opaque_gaussians(written, fake_result):
    _, topics = written
    msg = topics[TOPIC_CLOUD][0][2]
    xyz, rgb = pointcloud2_to_xyz_rgb(msg)
    assert xyz.shape == (N_OPAQUE, 3) and rgb.shape == (N_OPAQUE, 3)
    model = fake_result.fit.model
    np.testing.assert_allclose(xyz, model.means.detach().numpy()[:N_OPAQUE], atol=1e-6)
    expected_rgb = (np.clip(model.colors.detach().numpy()[:N_OPAQUE], 0, 1) * 255 + 0.5).astype(np.uint8)
    np.testing.assert_array_equal(rgb, expected_rgb)
    assert msg.header.frame_id == "map"


def test_poses_and_path_round_trip(written, fake_result):
    _, topics = written
    poses = fake_result.prior.pano_world_from_cam
    pose_array = topics[TOPIC_POSES][0][2]
    assert pose_array.header.frame_id == "map"
    for got, want in zip(pose_array_to_matrices(pose_array), poses, strict=True):
        np.testing.assert_allclose(got, want, atol=1e-9)
    mats, stamps = path_to_matrices(topics[TOPIC_PATH][0][2])
    for got, want in zip(mats, poses, strict=True):
        np.testing.assert_allclose(got, want, atol=1e-9)
    assert stamps == pytest.approx([p.stamp for p in fake_result.panoramas])
    t0_ns = int(round(fake_result.panoramas[0].stamp * 1e9))
    assert topics[TOPIC_CLOUD][0][1] == topics[TOPIC_POSES][0][1] == t0_ns  # map at the first stamp


def test_renders_are_the_erp_render_at_each_pose(written, fake_result):
    _, topics = written
    renders = topics[TOPIC_RENDER]
    assert [r[1] for r in renders] == [int(round(p.stamp * 1e9)) for p in fake_result.panoramas]
    for (_, _, msg), pose in zip(renders, fake_result.prior.pano_world_from_cam, strict=True):
        img = image_to_numpy(msg)
        assert img.shape == (RENDER_H, 2 * RENDER_H, 3) and msg.encoding == "rgb8"
        rgb, _ = render_panorama(fake_result.fit.model, pose, RENDER_H)
        np.testing.assert_array_equal(img, (np.clip(rgb, 0, 1) * 255 + 0.5).astype(np.uint8))
    assert image_to_numpy(renders[0][2]).max() > 0  # the Gaussians in front of the first camera are seen


def test_directory_form_and_overwrite(tmp_path, fake_result, cfg):
    bag = tmp_path / "results_bag"
    write_results_bag(fake_result, cfg, bag)
    assert (bag / "metadata.yaml").exists() and len(list(bag.glob("*.mcap"))) == 1
    write_results_bag(fake_result, cfg, bag)  # replaces the older bag
    assert len(read_bag(bag)[TOPIC_RENDER]) == 3
    assert sorted(p.name for p in tmp_path.iterdir()) == ["results_bag"]
    single = tmp_path / "r.mcap"
    single.write_bytes(b"an older bag")
    write_results_bag(fake_result, cfg, single)  # replaces the older file
    assert len(read_bag(single)[TOPIC_POSES]) == 1
    path_msg = read_bag(single)[TOPIC_PATH][0][2]
    assert path_msg.header.frame_id == results_bag.WORLD_FRAME_ID  # the default frame


def test_failure_leaves_nothing(tmp_path, fake_result, cfg, monkeypatch):
    def broken(bag_dir: Path, messages: list) -> None:
        bag_dir.mkdir(parents=True)
        (bag_dir / "half.mcap").write_bytes(b"\x89MCAP0\r\n")
        raise OSError("disk full")

    monkeypatch.setattr(results_bag, "_write_bag_dir", broken)
    with pytest.raises(OSError, match="^disk full$"):
        write_results_bag(fake_result, cfg, tmp_path / "results.mcap")
    assert list(tmp_path.iterdir()) == []


def test_bad_inputs(tmp_path, fake_result, cfg):
    mismatched = SimpleNamespace(panoramas=fake_result.panoramas[:2], prior=fake_result.prior, fit=fake_result.fit)
    with pytest.raises(InputError, match="^result with 2 panoramas:"):
        write_results_bag(mismatched, cfg, tmp_path / "a.mcap")
    (tmp_path / "dir.mcap").mkdir()
    with pytest.raises(InputError, match=r"^results bag path .*dir\.mcap: a new path"):
        write_results_bag(fake_result, cfg, tmp_path / "dir.mcap")
