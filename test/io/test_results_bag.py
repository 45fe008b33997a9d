"""panoimager_ros.io.results_bag: a job's results as an mcap bag, read back with rosbags AnyReader."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from msg_adapters.image import image_to_numpy
from msg_adapters.pointcloud import pointcloud2_to_xyz_rgb
from msg_adapters.poses import PoseFrame, path_to_matrices, pose_array_to_matrices, transform_msg_to_matrix
from panoimager_ros.core.config import OutputConfig, PipelineConfig
from panoimager_ros.core.errors import InputError
from panoimager_ros.core.odometry import OdometryTrack
from panoimager_ros.geometry.se3 import OPTICAL_FROM_BODY, make_pose, matrix_to_quat_wxyz
from panoimager_ros.io import results_bag
from panoimager_ros.io.results_bag import (
    CAMERA_FRAME_ID,
    TOPIC_CLOUD,
    TOPIC_PATH,
    TOPIC_POSES,
    TOPIC_RENDER,
    TOPIC_TF,
    TOPIC_TF_STATIC,
    write_results_bag,
)
from panoimager_ros.pipeline.map_product import MapProduct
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
def product(fake_result, cfg):
    """The job's map product (its z-up map frame is tested in test/core/test_map_frame.py)."""
    return MapProduct.from_result(fake_result, cfg.output.cloud_min_opacity, RENDER_H, render_poses=[])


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
    assert set(topics) == {TOPIC_CLOUD, TOPIC_POSES, TOPIC_PATH, TOPIC_RENDER, TOPIC_TF}  # no odometry: no /tf_static
    types = {t: {m[0] for m in msgs} for t, msgs in topics.items()}
    assert types == {TOPIC_CLOUD: {"sensor_msgs/msg/PointCloud2"}, TOPIC_POSES: {"geometry_msgs/msg/PoseArray"},
                     TOPIC_PATH: {"nav_msgs/msg/Path"}, TOPIC_RENDER: {"sensor_msgs/msg/Image"},
                     TOPIC_TF: {"tf2_msgs/msg/TFMessage"}}
    assert [len(topics[t]) for t in (TOPIC_CLOUD, TOPIC_POSES, TOPIC_PATH, TOPIC_RENDER, TOPIC_TF)] == [1, 1, 1, 3, 3]


def test_cloud_holds_the_opaque_gaussians(written, fake_result, product):
    _, topics = written
    msg = topics[TOPIC_CLOUD][0][2]
    xyz, rgb = pointcloud2_to_xyz_rgb(msg)
    assert xyz.shape == (N_OPAQUE, 3) and rgb.shape == (N_OPAQUE, 3)
    model = fake_result.fit.model
    in_map = product.frame.map_from_world.apply_points(model.means.detach().numpy()[:N_OPAQUE])
    np.testing.assert_allclose(xyz, in_map, atol=1e-5)  # the Gaussians, in the z-up map frame
    assert not np.allclose(xyz, model.means.detach().numpy()[:N_OPAQUE], atol=0.1)  # not the optical world
    expected_rgb = (np.clip(model.colors.detach().numpy()[:N_OPAQUE], 0, 1) * 255 + 0.5).astype(np.uint8)
    np.testing.assert_array_equal(rgb, expected_rgb)
    assert msg.header.frame_id == "map"
    last = fake_result.panoramas[-1].stamp
    assert msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec == pytest.approx(last)  # the last keyframe's


def test_poses_and_path_round_trip(written, fake_result, product):
    _, topics = written
    pose_array = topics[TOPIC_POSES][0][2]
    assert pose_array.header.frame_id == "map"
    body = product.map_from_camera  # REP-103 body frames (x forward, z up) in the map
    for got, want in zip(pose_array_to_matrices(pose_array), body, strict=True):  # the message's own pose
        np.testing.assert_allclose(got, want, atol=1e-9)
    for got, want in zip(pose_array_to_matrices(pose_array, PoseFrame.BODY_REP103), product.map_from_optical,
                         strict=True):
        np.testing.assert_allclose(got, want, atol=1e-9)
    for cam in body:  # the fake cameras turn about the vertical only: level in the map
        assert cam[2, 2] == pytest.approx(1.0)
    mats, stamps = path_to_matrices(topics[TOPIC_PATH][0][2])
    for got, want in zip(mats, body, strict=True):
        np.testing.assert_allclose(got, want, atol=1e-9)
    assert stamps == pytest.approx([p.stamp for p in fake_result.panoramas])  # one stamp per keyframe
    t0_ns = int(round(fake_result.panoramas[0].stamp * 1e9))
    assert topics[TOPIC_CLOUD][0][1] == topics[TOPIC_POSES][0][1] == t0_ns  # logged at the first stamp


def test_tf_places_each_render_camera(written, fake_result, product):
    _, topics = written
    tfs = topics[TOPIC_TF]
    assert [t[1] for t in tfs] == [int(round(p.stamp * 1e9)) for p in fake_result.panoramas]
    for (_, _, msg), cam in zip(tfs, product.map_from_camera, strict=True):
        (ts,) = msg.transforms
        assert (ts.header.frame_id, ts.child_frame_id) == ("map", CAMERA_FRAME_ID)
        np.testing.assert_allclose(transform_msg_to_matrix(ts), cam, atol=1e-9)
    assert {r[2].header.frame_id for r in topics[TOPIC_RENDER]} == {CAMERA_FRAME_ID}


def test_odometry_puts_the_map_on_the_odom_frame(tmp_path, fake_result, cfg):
    stamps = [p.stamp for p in fake_result.panoramas]
    bases = [p @ make_pose(OPTICAL_FROM_BODY, np.zeros(3))
             for p in fake_result.prior.pano_world_from_cam]  # world_from_body of each camera
    up = np.array([[1, 0, 0], [0, 0, 1], [0, -1, 0.0]])  # optical world (y down) -> z-up odometry frame
    odom = OdometryTrack.from_samples(stamps, [2.0 * up @ b[:3, 3] for b in bases],  # metres = 2 x the map's units
                                      [matrix_to_quat_wxyz(up @ b[:3, :3]) for b in bases], "odom", "base_link")
    topics = read_bag(write_results_bag(fake_result, cfg, tmp_path / "r.mcap", frame_id="map", odometry=odom))
    (static,) = topics[TOPIC_TF_STATIC]
    (ts,) = static[2].transforms
    assert (ts.header.frame_id, ts.child_frame_id) == ("map", "odom")
    map_from_odom = transform_msg_to_matrix(ts)
    mats, _ = path_to_matrices(topics[TOPIC_PATH][0][2])
    for got, base in zip(mats, bases, strict=True):  # each camera where the odometry puts it
        want = map_from_odom @ np.vstack([np.hstack([up @ base[:3, :3], 2.0 * up @ base[:3, 3:]]), [0, 0, 0, 1]])
        np.testing.assert_allclose(got, want, atol=1e-6)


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
