"""Tests of panoimager_ros/prior/da3.py with a RANDOM-weight da3-small built offline."""

from __future__ import annotations

import json

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("depth_anything_3")

from panoimager_ros.core.errors import BackendUnavailableError, ConfigError  # noqa: E402
from panoimager_ros.core.types import Panorama, ScaleKind  # noqa: E402
from panoimager_ros.geometry.charts import ChartConfig, ChartSampling, decompose  # noqa: E402
from panoimager_ros.geometry.se3 import axis_angle_to_matrix, invert_pose, make_pose  # noqa: E402
from panoimager_ros.prior.da3 import (  # noqa: E402
    Da3Config,
    Da3Prior,
    Da3RefView,
    as_cam_from_world,
    build_da3_network,
    charts_to_tensor,
    expp1_to_unit,
    load_da3_network,
    network_side,
    save_da3_checkpoint,
)
from panoimager_ros.prior.rig import chart_cam_from_world  # noqa: E402

SIZE = 16  # chart side
CFG = Da3Config(input_size=42, ref_view=Da3RefView.FIRST)  # 3 x 3 patches per view: fast on CPU
CHARTS = ChartConfig(num_charts=3, sampling=ChartSampling.FIBONACCI, size=SIZE)  # 6 views in all
# ground truth: panorama 0 at the origin, first baseline of length 1 (the backend's own gauge)
GT = [np.eye(4), make_pose(axis_angle_to_matrix([0.0, 0.5, 0.1]), [0.6, 0.0, 0.8])]


@pytest.fixture(scope="module")
def net():
    torch.manual_seed(0)
    torch.set_num_threads(2)
    return build_da3_network("da3-small")


@pytest.fixture(scope="module")
def scene():
    rng = np.random.default_rng(0)
    panos, charts = [], []
    for p in range(2):
        img = rng.integers(0, 255, size=(32, 64, 3), dtype=np.uint8)
        panos.append(Panorama(img, index=p))
        charts += decompose(img, p, CHARTS)
    return panos, charts


def gt_cam_from_worlds(charts) -> list[np.ndarray]:
    return [chart_cam_from_world(GT[c.pano_index], c.pano_from_chart) for c in charts]


def in_other_world(cam_from_world: np.ndarray, s: float = 3.0) -> np.ndarray:
    """The same camera expressed in an arbitrary model world x' = s R x + t."""
    r, t = axis_angle_to_matrix([0.3, -1.0, 2.0]), np.array([1.0, -2.0, 0.5])
    w = invert_pose(cam_from_world)
    return invert_pose(make_pose(r @ w[:3, :3], s * r @ w[:3, 3] + t))


def test_real_network_end_to_end_shapes_and_rig(net, scene):
    panos, charts = scene
    res = Da3Prior(CFG, network=net).estimate(panos, charts)
    assert res.scale is ScaleKind.UP_TO_SCALE and len(res.charts) == len(charts) == 2 * CHARTS.num_charts
    np.testing.assert_allclose(res.pano_world_from_cam[0], np.eye(4), atol=1e-9)
    assert np.linalg.norm(res.pano_world_from_cam[1][:3, 3]) == pytest.approx(1.0)
    for c, g in zip(charts, res.charts):
        assert g.depth.shape == g.confidence.shape == (SIZE, SIZE)
        assert g.depth.dtype == g.confidence.dtype == np.float32
        assert np.all(g.depth > 0) and g.confidence.min() >= 0 and g.confidence.max() <= 1
        np.testing.assert_array_equal(g.K, c.K)  # the known chart intrinsics are kept
        expected = chart_cam_from_world(res.pano_world_from_cam[c.pano_index], c.pano_from_chart)
        np.testing.assert_allclose(g.cam_from_world, expected, atol=1e-9)  # snapped to the rig
    extra = res.diagnostics.extra
    assert len(extra["rig_rotation_deg"]) == len(extra["focal_ratio_pred_over_known"]) == len(charts)


def test_camera_head_convention_is_world_to_camera(net, scene):
    """Feed DA3's own decoder a known encoding of camera-to-world poses: the result must be the GT rig."""
    from depth_anything_3.model.utils.transform import extri_intri_to_pose_encoding

    _, charts = scene
    c2w = np.stack([invert_pose(in_other_world(p)) for p in gt_cam_from_worlds(charts)])
    K = torch.tensor(np.stack([c.K for c in charts]), dtype=torch.float32)[None]
    side = network_side(CFG.input_size)
    enc = extri_intri_to_pose_encoding(torch.tensor(c2w[None, :, :3, :], dtype=torch.float32), K, (side, side))

    class FixedHead(torch.nn.Module):
        def forward(self, feat):
            return enc

    original, net.cam_dec = net.cam_dec, FixedHead()
    try:
        res = Da3Prior(CFG, network=net).estimate(scene[0], charts)
    finally:
        net.cam_dec = original
    for p, g in zip(res.pano_world_from_cam, GT):
        np.testing.assert_allclose(p, g, atol=1e-4)
    assert max(res.diagnostics.extra["rig_rotation_deg"]) < 0.05


class FakeNet(torch.nn.Module):
    """Stands in for DepthAnything3Net: returns given extrinsics, a constant depth and confidence."""

    def __init__(self, extrinsics: np.ndarray, depth: float, metric: bool) -> None:
        super().__init__()
        self.dummy = torch.nn.Parameter(torch.zeros(1))
        self.extrinsics = torch.tensor(extrinsics[None, :, :3, :], dtype=torch.float32)
        self.depth, self.metric = depth, metric

    def forward(self, x, *args):
        b, s, _, h, w = x.shape

        class Out(dict):
            is_metric = int(self.metric)

        return Out(depth=torch.full((b, s, h, w), self.depth), depth_conf=torch.full((b, s, h, w), 2.0),
                   extrinsics=self.extrinsics, intrinsics=torch.eye(3).repeat(b, s, 1, 1) * 20)


def test_fake_network_scale_handling(scene):
    panos, charts = scene
    ext = np.stack([in_other_world(p, s=3.0) for p in gt_cam_from_worlds(charts)])
    rel = Da3Prior(CFG, network=FakeNet(ext, 6.0, metric=False)).estimate(panos, charts)
    assert rel.scale is ScaleKind.UP_TO_SCALE
    np.testing.assert_allclose(rel.pano_world_from_cam[1], GT[1], atol=1e-5)
    np.testing.assert_allclose(rel.charts[0].depth, 2.0, rtol=1e-5)  # model units (x3) back to baseline units
    np.testing.assert_allclose(rel.charts[0].confidence, 0.5, rtol=1e-6)  # 1 - 1/2
    met = Da3Prior(CFG, network=FakeNet(ext, 6.0, metric=True)).estimate(panos, charts)
    assert met.scale is ScaleKind.METRIC
    np.testing.assert_allclose(met.charts[0].depth, 6.0, rtol=1e-5)  # metric units kept
    assert np.linalg.norm(met.pano_world_from_cam[1][:3, 3]) == pytest.approx(3.0, rel=1e-5)


def test_checkpoint_round_trip(net, tmp_path):
    d = save_da3_checkpoint(net, "da3-small", str(tmp_path / "ckpt"))
    assert json.loads((d / "config.json").read_text())["model_name"] == "da3-small"
    loaded, name = load_da3_network(Da3Config(checkpoint_dir=str(d)))
    assert name == "da3-small"
    a, b = net.state_dict(), loaded.state_dict()
    assert a.keys() == b.keys()
    for k in list(a)[:: max(1, len(a) // 10)]:
        torch.testing.assert_close(a[k], b[k])


def test_missing_and_mismatched_checkpoint_errors(tmp_path):
    with pytest.raises(BackendUnavailableError, match="no checkpoint configured"):
        load_da3_network(Da3Config())
    with pytest.raises(BackendUnavailableError, match="does not exist"):
        load_da3_network(Da3Config(checkpoint_dir=str(tmp_path / "nope")))
    (tmp_path / "config.json").write_text(json.dumps({"model_name": "da3-small"}))
    with pytest.raises(BackendUnavailableError, match="has no model.safetensors"):
        load_da3_network(Da3Config(checkpoint_dir=str(tmp_path)))
    from safetensors.torch import save_file

    save_file({"foo": torch.zeros(2)}, str(tmp_path / "model.safetensors"))
    with pytest.raises(BackendUnavailableError, match="does not match da3-small"):
        load_da3_network(Da3Config(checkpoint_dir=str(tmp_path)))
    (tmp_path / "config.json").write_text(json.dumps({"model_name": "da3metric-large"}))
    with pytest.raises(BackendUnavailableError, match="da3metric-large"):
        load_da3_network(Da3Config(checkpoint_dir=str(tmp_path)))


def test_helpers_known_values():
    logits = np.array([-2.0, 0.0, 3.0])
    np.testing.assert_allclose(expp1_to_unit(1.0 + np.exp(logits)), 1.0 / (1.0 + np.exp(-logits)), rtol=1e-6)
    assert network_side(504) == 504 and network_side(250) == 252 and network_side(1) == 14
    ext = np.zeros((2, 3, 4))
    ext[:, :3, :3] = np.eye(3)
    ext[1, :, 3] = [1, 2, 3]
    poses = as_cam_from_world(ext)
    assert poses[1].shape == (4, 4) and poses[1][3, 3] == 1 and poses[1][2, 3] == 3


def test_charts_to_tensor_normalises(scene):
    _, charts = scene
    gray = np.round(np.array([0.485, 0.456, 0.406]) * 255).astype(np.uint8)
    c = charts[0]
    c2 = type(c)(c.pano_index, c.chart_index, np.broadcast_to(gray, c.image.shape).copy(), c.K, c.pano_from_chart)
    x = charts_to_tensor([c2, charts[1]], 28, "cpu")
    assert tuple(x.shape) == (1, 2, 3, 28, 28)
    assert float(x[0, 0].abs().max()) < 0.01  # the ImageNet mean maps to 0


def test_config_validation():
    with pytest.raises(ConfigError, match="model_name"):
        Da3Config(model_name="da3mono-large")
    with pytest.raises(ConfigError, match="input_size"):
        Da3Config(input_size=4)
    with pytest.raises(ConfigError, match="max_views"):
        Da3Prior(Da3Config(max_views=3), network=object()).predict([object()] * 4)  # type: ignore[list-item]
