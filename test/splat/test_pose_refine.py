"""splat/pose_refine.py: the per-panorama correction algebra, its gradients, and that a fit uses it."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from panoimager_ros.core.errors import ConfigError
from panoimager_ros.geometry.se3 import make_pose
from panoimager_ros.splat.pose_refine import (
    PoseGauge,
    PosePassConfig,
    PoseRefineConfig,
    PoseRefineMode,
    PoseRefiner,
    axis_angle_to_matrix,
    camera_centre,
    correction_matrix,
    make_refiner,
    pose_change,
    refine_world_from_cam,
)


def _rot(axis: np.ndarray, deg: float) -> np.ndarray:
    a = np.asarray(axis, np.float64) / np.linalg.norm(axis)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    t = math.radians(deg)
    return np.eye(3) + math.sin(t) * k + (1 - math.cos(t)) * (k @ k)


def test_axis_angle_matches_rodrigues_and_is_smooth_at_zero() -> None:
    axis, deg = np.array([0.3, -0.5, 0.8]), 7.0
    omega = torch.tensor(axis / np.linalg.norm(axis) * math.radians(deg), dtype=torch.float64)
    assert np.allclose(axis_angle_to_matrix(omega).numpy(), _rot(axis, deg), atol=1e-12)
    zero = torch.zeros(3, dtype=torch.float64, requires_grad=True)
    r = axis_angle_to_matrix(zero)
    assert torch.allclose(r, torch.eye(3, dtype=torch.float64))
    r[0, 1].backward()  # d R / d omega at 0 is the skew generator: R[0, 1] = -omega_z
    assert torch.allclose(zero.grad, torch.tensor([0.0, 0.0, -1.0], dtype=torch.float64))


def test_correction_moves_the_centre_by_tau_and_rotates_about_it() -> None:
    rot, centre = _rot([0, 1, 0], 30.0), np.array([1.0, -0.2, 2.0])
    world_from_cam = make_pose(rot, centre)
    omega = torch.tensor([0.01, -0.02, 0.03], dtype=torch.float64)
    tau = torch.tensor([0.05, 0.0, -0.04], dtype=torch.float64)
    m = correction_matrix(omega, tau, torch.tensor(centre)).numpy()
    refined = refine_world_from_cam(world_from_cam, m)
    assert np.allclose(refined[:3, 3], centre + tau.numpy(), atol=1e-12)
    assert np.allclose(refined[:3, :3], axis_angle_to_matrix(omega).numpy() @ rot, atol=1e-12)
    # a view cut from the panorama: cam_from_world' = cam_from_world @ M is the inverse of the refined pose
    chart_from_pano = make_pose(_rot([1, 0, 0], 40.0), np.zeros(3))
    cam = chart_from_pano @ np.linalg.inv(world_from_cam)
    assert np.allclose(cam @ m, chart_from_pano @ np.linalg.inv(refined), atol=1e-12)
    deg, dist = pose_change(world_from_cam, refined)
    assert deg == pytest.approx(math.degrees(float(omega.norm())), rel=1e-6)
    assert dist == pytest.approx(float(tau.norm()), rel=1e-9)
    assert np.array_equal(refine_world_from_cam(world_from_cam, None), world_from_cam)


def test_refiner_anchors_the_first_panorama_and_learns_a_shift() -> None:
    """Gradient descent on a reprojection error recovers a planted centre shift of panorama 1."""
    pts = torch.tensor(np.random.default_rng(0).uniform(-2, 2, (200, 3)), dtype=torch.float32)  # [200, 3]
    true_shift = torch.tensor([0.06, -0.03, 0.04])
    cams = [torch.eye(4), torch.eye(4)]
    cams[1][:3, 3] = torch.tensor([-0.5, 0.0, 0.0])  # panorama 1 at x = 0.5 (prior)
    truth = cams[1].clone()
    truth[:3, 3] -= true_shift  # the real camera is at 0.5 + shift
    cfg = PoseRefineConfig(mode=PoseRefineMode.ON, lr_rotation=2e-3, lr_translation=5e-3, gauge=PoseGauge.ANCHOR)
    refiner = make_refiner([0, 1, -1], [cams[0], cams[1], torch.eye(4)], cfg, torch.device("cpu"))
    assert isinstance(refiner, PoseRefiner) and not refiner.active(0) and refiner.active(1) and not refiner.active(2)
    target = pts @ truth[:3, :3].T + truth[:3, 3]
    for _ in range(600):
        cam = refiner.refined_cam(1)
        loss = ((pts @ cam[:3, :3].T + cam[:3, 3] - target) ** 2).mean()
        loss.backward()
        refiner.step()
    assert torch.allclose(camera_centre(refiner.refined_cam(1)), camera_centre(truth), atol=2e-3)
    assert torch.equal(refiner.refined_cam(0), cams[0])  # the anchor never moves
    m = refiner.corrections(world_scale=2.0)  # the fit ran in x' = 2 x: the shift comes back halved
    assert set(m) == {0, 1} and np.allclose(m[0], np.eye(4), atol=1e-7)
    caller_pose = np.linalg.inv(cams[1].double().numpy())
    caller_pose[:3, 3] /= 2.0  # panorama 1 at x = 0.25 in the caller's world
    refined = refine_world_from_cam(caller_pose, m[1])
    assert np.allclose(refined[:3, 3], (np.array([0.5, 0, 0]) + true_shift.numpy()) / 2.0, atol=2e-3)


def test_clamp_bounds_a_runaway_correction_and_config_is_validated() -> None:
    cfg = PoseRefineConfig(mode=PoseRefineMode.ON, lr_translation=10.0, max_translation=0.1)
    refiner = PoseRefiner([0, 1], [torch.eye(4), torch.eye(4)], cfg, torch.device("cpu"))
    for _ in range(5):
        (refiner.refined_cam(1)[:3, 3].sum() * -1e6).backward()
        refiner.step()
    assert float(refiner.tau[1].detach().norm()) <= 0.1 + 1e-6
    assert make_refiner([0, 0, -1], [torch.eye(4)] * 3, cfg, torch.device("cpu")) is None  # one panorama: nothing
    assert make_refiner([0, 1], [torch.eye(4)] * 2, PoseRefineConfig(mode=PoseRefineMode.OFF), torch.device("cpu")) is None
    with pytest.raises(ConfigError, match="splat.pose_refine.lr_rotation"):
        PoseRefineConfig(lr_rotation=-1.0).validate()
    with pytest.raises(ConfigError, match="splat.pose_refine.mode"):
        PoseRefineConfig(mode="on").validate()  # type: ignore[arg-type]  # a string is not the enum
    assert make_refiner([0, 1], [torch.eye(4)] * 2, PoseRefineConfig(), torch.device("cpu")) is None  # AUTO: off here
    with pytest.raises(ConfigError, match="start_fraction"):
        PoseRefineConfig(start_fraction=1.0).validate()


def test_mean_gauge_corrects_every_panorama_and_keeps_the_mean_correction_zero() -> None:
    """Panorama 0 is the odd one out (its planted shift is the largest): under the mean gauge it is
    corrected too, every correction is recovered, and their mean stays zero at every step."""
    pts = torch.tensor(np.random.default_rng(1).uniform(-2, 2, (200, 3)), dtype=torch.float32)  # [200, 3]
    shifts = torch.tensor([[0.06, -0.03, 0.02], [-0.03, 0.015, -0.01], [-0.03, 0.015, -0.01]])  # [3, 3], mean 0
    cams = [torch.eye(4) for _ in range(3)]
    for k, x in enumerate((0.0, 0.4, -0.4)):
        cams[k][:3, 3] = torch.tensor([-x, 0.0, 0.0])
    truths = [c.clone() for c in cams]
    for t, shift in zip(truths, shifts):
        t[:3, 3] -= shift  # the real camera k is at its prior centre + shift
    assert PoseRefineConfig().gauge is PoseGauge.ANCHOR  # the default
    cfg = PoseRefineConfig(mode=PoseRefineMode.ON, lr_rotation=2e-3, lr_translation=5e-3, gauge=PoseGauge.MEAN)
    refiner = make_refiner([0, 1, 2], cams, cfg, torch.device("cpu"))
    assert refiner is not None and refiner.anchor is None and all(refiner.active(k) for k in range(3))
    targets = [pts @ t[:3, :3].T + t[:3, 3] for t in truths]
    for it in range(900):
        k = it % 3
        cam = refiner.refined_cam(k)
        ((pts @ cam[:3, :3].T + cam[:3, 3] - targets[k]) ** 2).mean().backward()
        refiner.step()
        assert float(refiner.tau.detach().mean(0).norm()) < 1e-6 and float(refiner.omega.detach().mean(0).norm()) < 1e-6
    for k in range(3):
        assert torch.allclose(camera_centre(refiner.refined_cam(k)), camera_centre(truths[k]), atol=3e-3)
    assert float(refiner.tau.detach()[0].norm()) > 0.05  # the first panorama is not an anchor: it moved


def test_pose_pass_config_is_validated() -> None:
    PosePassConfig().validate()
    for key, bad in (("fraction", -0.1), ("fraction", 1.5), ("image_downscale", 0), ("init_budget", 0), ("max_gaussians", 2.5),
                     ("warm_start", "auto"), ("remeasure_depth", 1)):
        with pytest.raises(ConfigError, match=f"splat.pose_refine.pre_pass.{key}"):
            PosePassConfig(**{key: bad}).validate()  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="pre_pass.init_budget"):
        PosePassConfig(init_budget=30000, max_gaussians=20000).validate()
    with pytest.raises(ConfigError, match="splat.pose_refine.gauge"):
        PoseRefineConfig(gauge="mean").validate()  # type: ignore[arg-type]  # a string is not the enum
