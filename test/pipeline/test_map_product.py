"""panoimager_ros.pipeline.map_product: the one map of a job, used by outputs.py, results_bag.py and ros/job.py."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import torch

from msg_adapters.pointcloud import pointcloud2_to_xyz_rgb
from panoimager_ros.core.config import OutputConfig, PipelineConfig
from panoimager_ros.core.errors import InputError
from panoimager_ros.core.odometry import OdometryTrack
from panoimager_ros.geometry.se3 import OPTICAL_FROM_BODY, make_pose, matrix_to_quat_wxyz
from panoimager_ros.pipeline.map_product import MapProduct, colors_to_rgb8, confident_mask, to_rgb8
from panoimager_ros.splat.erp_render import render_panorama
from panoimager_ros.splat.model import GaussianModel

RENDER_H = 8  # tiny renders keep the module fast
N_OPAQUE, N_FAINT = 40, 10
MIN_OPACITY = 0.3


@pytest.fixture(scope="module")
def fake_result():
    """A PipelineResult-like object: a Gaussian model (40 opaque, 10 faint), three poses, stamps."""
    g = torch.Generator().manual_seed(1)
    n = N_OPAQUE + N_FAINT
    means = torch.randn(n, 3, generator=g) * 0.5 + torch.tensor([0.0, 0.0, 2.0])
    opac = torch.cat([torch.full((N_OPAQUE,), 0.9), torch.full((N_FAINT,), 0.05)])
    model = GaussianModel.from_activated(means, torch.full((n, 3), 0.08), opac, torch.rand(n, 3, generator=g))
    poses = [np.eye(4) for _ in range(3)]
    for i, p in enumerate(poses):
        p[0, 3] = 0.2 * i
    panos = [SimpleNamespace(stamp=5.0 + i) for i in range(3)]
    return SimpleNamespace(panoramas=panos, prior=SimpleNamespace(pano_world_from_cam=poses),
                           fit=SimpleNamespace(model=model), warnings=[])


def test_known_values_of_the_conversions() -> None:
    assert to_rgb8(np.array([0.0, 0.5, 1.0, np.nan, -1.0, 2.0], np.float32)).tolist() == [0, 128, 255, 0, 0, 255]
    assert colors_to_rgb8(np.array([[0.0, 0.2, 1.0]])).tolist() == [[0, 51, 255]]
    opacity = np.array([0.1, 0.29, 0.31, 0.9])
    assert confident_mask(np.log(opacity / (1 - opacity)), 0.3).tolist() == [False, False, True, True]
    assert confident_mask(np.zeros(1), 0.5).tolist() == [True]  # at least min_opacity: sigmoid(0) = 0.5 is kept


def test_to_rgb8_rounds_as_the_png_writer(tmp_path) -> None:
    import cv2

    from panoimager_ros.io.atomic import atomic_write_png

    img = np.random.default_rng(0).uniform(-0.1, 1.1, (4, 8, 3)).astype(np.float32)
    atomic_write_png(tmp_path / "x.png", img)
    back = cv2.cvtColor(cv2.imread(str(tmp_path / "x.png")), cv2.COLOR_BGR2RGB)
    assert np.array_equal(back, to_rgb8(img))


def test_cloud_poses_stamps_and_renders(fake_result) -> None:
    m = fake_result.fit.model
    product = MapProduct.from_result(fake_result, MIN_OPACITY, RENDER_H)
    assert product.num_points == N_OPAQUE and product.xyz.dtype == np.float32 and product.rgb.dtype == np.uint8
    means = m.means.detach().numpy()[:N_OPAQUE].astype(np.float64)
    # identity optical poses: map x = optical z (forward), y = -x (left), z = -y (up); camera 0 at the origin
    np.testing.assert_allclose(product.xyz, np.stack([means[:, 2], -means[:, 0], -means[:, 1]], axis=1), atol=1e-6)
    assert product.frame.scale_source.value == "none" and product.frame.map_from_world.scale == 1.0
    for i, cam in enumerate(product.map_from_camera):  # level cameras stepping right: body = map axes, y = -0.2 i
        np.testing.assert_allclose(cam, np.array([[1, 0, 0, 0], [0, 1, 0, -0.2 * i], [0, 0, 1, 0], [0, 0, 0, 1.0]]),
                                   atol=1e-12)
    assert product.last_stamp == 7.0
    np.testing.assert_array_equal(product.rgb, colors_to_rgb8(m.colors.detach().numpy()[:N_OPAQUE]))
    assert product.stamps == [5.0, 6.0, 7.0]
    assert all(np.array_equal(a, b) for a, b in zip(product.world_from_cam, fake_result.prior.pano_world_from_cam))
    assert sorted(product.renders) == [0, 1, 2]
    for i, pose in enumerate(fake_result.prior.pano_world_from_cam):
        assert product.renders[i].shape == (RENDER_H, 2 * RENDER_H, 3)
        np.testing.assert_array_equal(product.renders[i], to_rgb8(render_panorama(m, pose, RENDER_H)[0]))
    last = MapProduct.from_result(fake_result, MIN_OPACITY, RENDER_H, render_poses=[-1])
    assert list(last.renders) == [2] and np.array_equal(last.renders[2], product.renders[2])


def test_a_result_without_matching_poses_is_refused(fake_result) -> None:
    bad = SimpleNamespace(**{**vars(fake_result), "panoramas": fake_result.panoramas[:2]})
    with pytest.raises(InputError, match="one panorama per pose"):
        MapProduct.from_result(bad, MIN_OPACITY, RENDER_H)
    empty = SimpleNamespace(**{**vars(fake_result), "prior": SimpleNamespace(pano_world_from_cam=[])})
    with pytest.raises(InputError, match="at least one"):
        MapProduct.from_result(empty, MIN_OPACITY, RENDER_H)


def test_the_bag_and_the_node_publish_the_product(fake_result, tmp_path, monkeypatch) -> None:
    from panoimager_ros.core.types import CancelToken
    from panoimager_ros.io import outputs
    from panoimager_ros.io.results_bag import TOPIC_CLOUD, TOPIC_RENDER, results_messages
    from panoimager_ros.pipeline import run as pipeline
    from panoimager_ros.ros.config import NodeConfig
    from panoimager_ros.ros.job import pipeline_job

    product = MapProduct.from_result(fake_result, MIN_OPACITY, RENDER_H)
    cfg = PipelineConfig(output=OutputConfig(render_height=RENDER_H, cloud_min_opacity=MIN_OPACITY))
    messages = results_messages(fake_result, cfg)
    xyz, rgb = pointcloud2_to_xyz_rgb(next(m.msg for m in messages if m.topic == TOPIC_CLOUD))
    np.testing.assert_array_equal(xyz, product.xyz)
    np.testing.assert_array_equal(rgb, product.rgb)
    renders = [m.msg for m in messages if m.topic == TOPIC_RENDER]
    assert [bytes(r.data) for r in renders] == [product.renders[i].tobytes() for i in range(3)]

    monkeypatch.setattr(pipeline, "run_pipeline", lambda *a, **k: fake_result)
    monkeypatch.setattr(outputs, "write_outputs", lambda *a, **k: None)
    job_cfg = NodeConfig(output_dir=str(tmp_path), render_height=RENDER_H)
    out = pipeline_job(job_cfg, [object()] * 3, tmp_path / "job_1", cancel=CancelToken(), progress=lambda *a: None)
    np.testing.assert_array_equal(out["xyz"], product.xyz)
    np.testing.assert_array_equal(out["rgb"], product.rgb)
    np.testing.assert_array_equal(out["render"], product.renders[2])
    assert out["stamps"] == product.stamps
    assert all(np.array_equal(a, b) for a, b in zip(out["poses"], product.map_from_optical))
    assert out["map_from_odom"] is None and out["frames"]["scale_source"] == "none"

    # with the robot's odometry (metres = 2 x the map's units): a metric map on the odom frame, and the TF
    body = [p @ make_pose(OPTICAL_FROM_BODY, np.zeros(3)) for p in fake_result.prior.pano_world_from_cam]
    level = np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0.0]])  # the optical world (y down) in a z-up odom frame
    odom = OdometryTrack.from_samples(product.stamps, [2.0 * level @ b[:3, 3] for b in body],
                                      [matrix_to_quat_wxyz(level @ b[:3, :3]) for b in body], "odom", "base_link")
    out = pipeline_job(job_cfg, [object()] * 3, tmp_path / "job_2", odom, cancel=CancelToken(),
                       progress=lambda *a: None)
    assert out["frames"]["scale_source"] == "odometry" and out["frames"]["odometry"]["agrees"]
    assert out["frames"]["scale"] == pytest.approx(2.0) and out["odom_frame_id"] == "odom"
    for pose, b in zip(out["poses"], body):  # each camera where the odometry (through map -> odom) puts it
        np.testing.assert_allclose(pose @ make_pose(OPTICAL_FROM_BODY, np.zeros(3)),
                                   out["map_from_odom"] @ make_pose(level @ b[:3, :3], 2.0 * level @ b[:3, 3]),
                                   atol=1e-9)
    missing = NodeConfig(output_dir=str(tmp_path), render_height=RENDER_H, odom_topic="odom")
    out = pipeline_job(missing, [object()] * 3, tmp_path / "job_3", cancel=CancelToken(), progress=lambda *a: None)
    assert any("odom_topic odom: no odometry received" in r for r in out["degraded_reasons"])  # never silent
