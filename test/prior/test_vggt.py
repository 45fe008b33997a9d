"""Tests of panoimager_ros/prior/vggt.py: pose-encoding conversions and the adapter (vggt optional)."""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest

from panoimager_ros.core.errors import BackendUnavailableError, InputError
from panoimager_ros.core.types import Panorama, ScaleKind
from panoimager_ros.geometry.charts import ChartConfig, ChartSampling, decompose
from panoimager_ros.geometry.se3 import axis_angle_to_matrix, invert_pose, make_pose
from panoimager_ros.prior import vggt as vggt_mod
from panoimager_ros.prior.rig import chart_cam_from_world
from panoimager_ros.prior.vggt import (
    VggtConfig,
    VggtPrior,
    cam_from_world_and_K_to_pose_encoding,
    load_vggt_model,
    pose_encoding_to_cam_from_world_and_K,
    vggt_unavailable_reason,
)

HAVE_VGGT = importlib.util.find_spec("vggt") is not None
HW = (28, 42)


def random_encoding(rng: np.random.Generator, s: int) -> np.ndarray:
    q = rng.normal(size=(s, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 3] < 0] *= -1  # w >= 0, the canonical sign
    fov = rng.uniform(0.5, 2.0, size=(s, 2))
    return np.concatenate([rng.normal(size=(s, 3)), q, fov], axis=1)


def test_known_values():
    enc = np.array([[1.0, 2.0, 3.0, 0.0, 0.0, 0.0, 1.0, np.pi / 2, np.pi / 2],
                    [0.0, 0.0, 0.0, 0.0, 0.0, np.sin(np.pi / 4), np.cos(np.pi / 4), np.pi / 3, np.pi / 2]])
    P, K = pose_encoding_to_cam_from_world_and_K(enc, HW)
    assert P.shape == (2, 4, 4) and K.shape == (2, 3, 3)
    np.testing.assert_allclose(P[0], make_pose(np.eye(3), [1, 2, 3]), atol=1e-12)
    np.testing.assert_allclose(P[1, :3, :3] @ [1, 0, 0], [0, 1, 0], atol=1e-12)  # 90 deg about z: x -> y
    h, w = HW
    assert K[0, 0, 0] == pytest.approx(w / 2) and K[0, 1, 1] == pytest.approx(h / 2)  # 90 deg FoV
    assert K[1, 1, 1] == pytest.approx((h / 2) / np.tan(np.pi / 6))
    np.testing.assert_allclose(K[:, :2, 2], [[(w - 1) / 2, (h - 1) / 2]] * 2)  # image centre, our pixel convention


def test_round_trips():
    rng = np.random.default_rng(0)
    enc = random_encoding(rng, 6)
    P, K = pose_encoding_to_cam_from_world_and_K(enc, HW)
    np.testing.assert_allclose(cam_from_world_and_K_to_pose_encoding(P, K, HW), enc, atol=1e-10)
    P2, K2 = pose_encoding_to_cam_from_world_and_K(cam_from_world_and_K_to_pose_encoding(P, K, HW), HW)
    np.testing.assert_allclose(P2, P, atol=1e-10)
    np.testing.assert_allclose(K2, K, atol=1e-10)


def test_matches_the_reference_torch_decoder():
    """Same algebra as DA3's copy of VGGT's decoder (which places the principal point at W/2, H/2)."""
    torch = pytest.importorskip("torch")
    pytest.importorskip("depth_anything_3")
    from depth_anything_3.model.utils.transform import pose_encoding_to_extri_intri

    enc = random_encoding(np.random.default_rng(1), 5)
    ext_ref, k_ref = pose_encoding_to_extri_intri(torch.tensor(enc[None], dtype=torch.float64), HW)
    P, K = pose_encoding_to_cam_from_world_and_K(enc, HW)
    np.testing.assert_allclose(P[:, :3, :], ext_ref[0].numpy(), atol=1e-6)
    np.testing.assert_allclose(K[:, [0, 1], [0, 1]], k_ref[0].numpy()[:, [0, 1], [0, 1]], rtol=1e-6)
    np.testing.assert_allclose(K[:, :2, 2], k_ref[0].numpy()[:, :2, 2] - 0.5, atol=1e-6)


def test_bad_encodings_raise():
    with pytest.raises(InputError, match="pose_enc"):
        pose_encoding_to_cam_from_world_and_K(np.zeros((3, 8)), HW)
    with pytest.raises(InputError, match="quaternion"):
        pose_encoding_to_cam_from_world_and_K(np.zeros((1, 9)), HW)
    with pytest.raises(InputError, match="image_hw"):
        pose_encoding_to_cam_from_world_and_K(random_encoding(np.random.default_rng(2), 1), (0, 4))


# ----------------------------------------------------------------- adapter

GT = [np.eye(4), make_pose(axis_angle_to_matrix([0.2, -0.4, 0.0]), [0.0, 0.6, 0.8])]


def scene():
    panos, charts = [], []
    for p in range(2):
        img = np.full((16, 32, 3), 40 * p, np.uint8)
        panos.append(Panorama(img, index=p))
        charts += decompose(img, p, ChartConfig(num_charts=3, sampling=ChartSampling.FIBONACCI, size=10))
    return panos, charts


class FakeVggt:
    """Mimics VGGT's forward: pose_enc [1, S, 9] (camera-from-world, first view = world), depth, depth_conf."""

    def __init__(self, enc: np.ndarray, depth: float) -> None:
        import torch

        self.torch = torch
        self.enc = torch.tensor(enc[None], dtype=torch.float32)
        self.depth = depth
        self.seen_shape = None
        self._p = torch.nn.Parameter(torch.zeros(1))

    def parameters(self):
        yield self._p

    def __call__(self, images):
        self.seen_shape = tuple(images.shape)
        b, s, _, h, w = images.shape
        return {"pose_enc": self.enc, "depth": self.torch.full((b, s, h, w, 1), self.depth),
                "depth_conf": self.torch.full((b, s, h, w), 4.0)}


def test_adapter_with_a_fake_model():
    pytest.importorskip("torch")
    panos, charts = scene()
    s = 2.0  # VGGT's arbitrary world: the frame of view 0, its own units
    gt = [chart_cam_from_world(GT[c.pano_index], c.pano_from_chart) for c in charts]
    first = invert_pose(gt[0])
    model_poses = []
    for p in gt:
        rel = p @ first  # camera-from-(view-0 camera)
        model_poses.append(make_pose(rel[:3, :3], s * rel[:3, 3]))
    side = 28
    K = np.tile(np.diag([20.0, 20.0, 1.0]), (len(charts), 1, 1))
    enc = cam_from_world_and_K_to_pose_encoding(np.stack(model_poses), K, (side, side))
    fake = FakeVggt(enc, depth=5.0)
    res = VggtPrior(VggtConfig(input_size=side), model=fake).estimate(panos, charts)
    assert fake.seen_shape == (1, len(charts), 3, side, side)
    assert res.scale is ScaleKind.UP_TO_SCALE and len(res.charts) == len(charts)
    for p, g in zip(res.pano_world_from_cam, GT):
        np.testing.assert_allclose(p, g, atol=1e-5)
    np.testing.assert_allclose(res.charts[0].depth, 2.5, rtol=1e-5)  # model units / s
    np.testing.assert_allclose(res.charts[0].confidence, 0.75, rtol=1e-6)  # 1 - 1/4
    assert res.charts[0].depth.shape == (10, 10)


@pytest.mark.skipif(HAVE_VGGT, reason="vggt is installed: the not-installed path cannot be exercised")
def test_unavailable_without_the_package():
    reason = vggt_unavailable_reason(VggtConfig(checkpoint="/tmp/model.pt"))
    assert reason is not None and "vggt is not installed" in reason
    with pytest.raises(BackendUnavailableError, match="vggt is not installed"):
        load_vggt_model(VggtConfig(checkpoint="/tmp/model.pt"))


def test_checkpoint_reasons(tmp_path, monkeypatch):
    monkeypatch.setattr(vggt_mod, "vggt_installed", lambda: True)
    assert "no checkpoint configured" in vggt_unavailable_reason(VggtConfig())
    assert "does not exist" in vggt_unavailable_reason(VggtConfig(checkpoint=str(tmp_path / "model.pt")))
    (tmp_path / "config.json").write_text("{}")
    assert "has no model.safetensors" in vggt_unavailable_reason(VggtConfig(checkpoint=str(tmp_path)))
    (tmp_path / "model.pt").write_bytes(b"")
    assert vggt_unavailable_reason(VggtConfig(checkpoint=str(tmp_path / "model.pt"))) is None


@pytest.mark.skipif(not HAVE_VGGT, reason="optional package vggt is not installed")
def test_real_vggt_random_weights_end_to_end():
    torch = pytest.importorskip("torch")
    from vggt.models.vggt import VGGT  # type: ignore[import-not-found]

    torch.manual_seed(0)
    panos, charts = scene()
    res = VggtPrior(VggtConfig(input_size=28), model=VGGT().eval()).estimate(panos, charts)
    assert len(res.charts) == len(charts) and res.charts[0].depth.shape == (10, 10)
    np.testing.assert_allclose(res.pano_world_from_cam[0], np.eye(4), atol=1e-9)
