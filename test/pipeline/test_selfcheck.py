"""Tests of panoimager_ros/pipeline/selfcheck.py: the figures, and that it catches a planted wrong pose."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from panoimager_ros.core.errors import ConfigError
from panoimager_ros.geometry.erp import pixel_to_dir
from panoimager_ros.pipeline.selfcheck import SelfCheckConfig, compare_view, fit_height, run_self_check
from panoimager_ros.splat.model import GaussianModel, _knn_spacing
from panoimager_ros.synthetic.scenes import make_capture
from panoimager_ros.synthetic.trajectories import TrajectoryKind


@pytest.fixture(autouse=True)
def _one_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def test_compare_view_known_values() -> None:
    rng = np.random.default_rng(0)
    img = rng.uniform(0.2, 0.8, (16, 32, 3)).astype(np.float32)
    ps, ss, cov = compare_view(img, np.ones((16, 32), np.float32), img, 0.95)
    assert ps == 99.0 and ss == pytest.approx(1.0, abs=1e-5) and cov == 1.0
    off = np.clip(img + 0.1, 0, 1)
    ps, _, _ = compare_view(off, np.ones((16, 32), np.float32), img, 0.95)
    assert ps == pytest.approx(-10 * math.log10(0.01), abs=0.05)
    alpha = np.ones((16, 32), np.float32)
    alpha[:, :8] = 0.5
    assert compare_view(img, alpha, img, 0.95)[2] == pytest.approx(0.75)
    mask = np.zeros((16, 32), bool)
    mask[:, 8:] = True  # the half-transparent part is excluded
    assert compare_view(img, alpha, img, 0.95, mask)[2] == 1.0


def test_fit_height_matches_the_chart_pixel_angle() -> None:
    assert fit_height(96, 90.0, 512) == 192
    assert fit_height(256, 90.0, 256) == 256


def _map_from_ground_truth(capture) -> GaussianModel:
    """A map of Gaussians on every pixel of every GT panorama (what a perfect fit would hold)."""
    pts, cols = [], []
    for p in capture.panoramas:
        h, w = p.depth_gt.shape
        v, u = np.meshgrid(np.arange(h, dtype=np.float64), np.arange(w, dtype=np.float64), indexing="ij")
        d = pixel_to_dir(u, v, w, h) @ p.world_from_cam_gt[:3, :3].T
        pts.append((p.world_from_cam_gt[:3, 3] + d * p.depth_gt[..., None]).reshape(-1, 3))
        cols.append(p.image.reshape(-1, 3) / 255.0)
    x, c = np.concatenate(pts), np.concatenate(cols)
    s = np.repeat(0.8 * _knn_spacing(x)[:, None], 3, axis=1)
    return GaussianModel.from_activated(torch.from_numpy(x).float(), torch.from_numpy(s).float(),
                                        torch.full((len(x),), 0.95), torch.from_numpy(c).float())


def test_catches_a_planted_wrong_pose() -> None:
    cap = make_capture(TrajectoryKind.ORBIT, num_panos=3, height=32, seed=1)
    model = _map_from_ground_truth(cap)
    images = [p.image for p in cap.panoramas]
    poses = [p.world_from_cam_gt.copy() for p in cap.panoramas]
    cfg = SelfCheckConfig(min_psnr_db=22.5, min_coverage=0.9)  # this blurry map re-renders at ~25.5 dB
    good = run_self_check(images, poses, model, [16], cfg)
    assert good.passed, good.warnings
    wrong = [p.copy() for p in poses]
    yaw = math.radians(90.0)  # planted: panorama 1 reported 90 deg off in yaw and 30 cm away
    rot = np.array([[math.cos(yaw), -math.sin(yaw), 0], [math.sin(yaw), math.cos(yaw), 0], [0, 0, 1]])
    wrong[1][:3, :3] = rot @ wrong[1][:3, :3]
    wrong[1][:3, 3] += np.array([0.3, 0.0, 0.0])
    bad = run_self_check(images, wrong, model, [16, 8], cfg)
    assert bad.failing == [1]
    assert len(bad.warnings) == 1 and "panorama 1" in bad.warnings[0]
    per = bad.per_panorama()
    assert per[1]["psnr_db"] < per[0]["psnr_db"] - 4.0 and not per[1]["ok"] and per[0]["ok"]
    assert set(per[1]["by_height"]) == {"16", "8"}
    d = bad.to_dict()
    assert d["passed"] is False and d["failing"] == [1] and len(d["views"]) == 6
    assert "FAILED" in bad.summary_line() and "self-check ok" in good.summary_line()


def test_an_empty_map_fails_on_coverage() -> None:
    cap = make_capture(TrajectoryKind.ORBIT, num_panos=2, height=16, seed=0)
    far_away = GaussianModel.from_activated(torch.tensor([[100.0, 100.0, 100.0]]), torch.full((1, 3), 0.01),
                                            torch.tensor([0.5]), torch.tensor([[0.5, 0.5, 0.5]]))
    res = run_self_check([p.image for p in cap.panoramas], [p.world_from_cam_gt for p in cap.panoramas], far_away,
                         [8], SelfCheckConfig(min_psnr_db=0.0))
    assert res.failing == [0, 1] and all(p["coverage"] == 0.0 for p in res.per_panorama())


def test_config_validation() -> None:
    with pytest.raises(ConfigError, match="selfcheck.min_coverage"):
        SelfCheckConfig(min_coverage=1.5)
    with pytest.raises(ConfigError, match="selfcheck.max_fit_height"):
        SelfCheckConfig(max_fit_height=2)


def test_a_cancelled_job_stops_in_the_self_check() -> None:
    from panoimager_ros.core.errors import CancelledError
    from panoimager_ros.core.types import CancelToken

    cap = make_capture(TrajectoryKind.ORBIT, num_panos=2, height=16, seed=0)
    token = CancelToken()
    token.cancel()
    dot = GaussianModel.from_activated(torch.zeros(1, 3), torch.full((1, 3), 0.01), torch.tensor([0.5]),
                                       torch.tensor([[0.5, 0.5, 0.5]]))
    with pytest.raises(CancelledError, match="self-check"):
        run_self_check([p.image for p in cap.panoramas], [p.world_from_cam_gt for p in cap.panoramas], dot, [8],
                       SelfCheckConfig(), cancel=token)
