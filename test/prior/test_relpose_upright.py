"""Tests of the upright (yaw + translation) model and its selection in panoimager_ros/prior/relpose.py."""

from __future__ import annotations

import numpy as np
import pytest

from panoimager_ros.geometry.se3 import axis_angle_to_matrix, make_pose, rotation_error_deg
from panoimager_ros.prior import relpose as rp
from panoimager_ros.prior.upright import yaw_matrix

P = rp.RansacParams(threshold_deg=0.3, iterations=1000, seed=0)


def _unit(x: np.ndarray) -> np.ndarray:
    return x / np.linalg.norm(x, axis=-1, keepdims=True)


def room_points(n: int, seed: int) -> np.ndarray:
    """World points (n, 3) on the walls of a 6 x 3 x 5 box around the origin."""
    d = _unit(np.random.default_rng(seed).normal(size=(n, 3)))
    return d * np.min(np.array([3.0, 1.5, 2.5]) / np.maximum(np.abs(d), 1e-9), axis=1, keepdims=True)


def bearings(points: np.ndarray, world_from_cam: np.ndarray, noise_deg: float = 0.0, seed: int = 0) -> np.ndarray:
    f = _unit((points - world_from_cam[:3, 3]) @ world_from_cam[:3, :3])
    if noise_deg > 0:
        f = _unit(f + np.random.default_rng(seed + 1000).normal(0, np.radians(noise_deg) / np.sqrt(2), f.shape))
    return f


def level_pair(yaw: float, t: np.ndarray, tilt: float = 0.0, outliers: int = 0, seed: int = 0):
    x = room_points(400, seed)
    r_world_j = yaw_matrix(yaw) @ axis_angle_to_matrix([tilt, 0.0, 0.0])
    world_from_j = make_pose(r_world_j, t)
    f_i, f_j = bearings(x, np.eye(4)), bearings(x, world_from_j, 0.02, seed)
    if outliers:
        f_j[:outliers] = _unit(np.random.default_rng(seed + 5).normal(size=(outliers, 3)))
    j_from_i = np.linalg.inv(world_from_j)
    return f_i, f_j, j_from_i[:3, :3], j_from_i[:3, 3]


def test_upright_five_point_is_exact_on_level_cameras() -> None:
    from panoimager_ros.prior.upright import upright_essential, yaw_of

    f_i, f_j, r, t = level_pair(0.8, np.array([0.9, 0.1, -0.4]))
    f_i, f_j = f_i[:5], bearings(room_points(400, 0)[:5], np.linalg.inv(make_pose(r, t)))
    e = upright_essential(f_i, f_j)
    truth = rp.skew(t) @ r
    assert abs(np.sum(e * truth)) / (np.linalg.norm(e) * np.linalg.norm(truth)) == pytest.approx(1.0, abs=1e-6)
    assert yaw_of(r) == pytest.approx(-0.8, abs=1e-9)


@pytest.mark.parametrize("tilt, want_upright", [(0.0, True), (0.15, False)])
def test_model_selection_between_upright_and_general(tilt: float, want_upright: bool) -> None:
    f_i, f_j, r, t = level_pair(0.6, np.array([1.0, 0.05, 0.5]), tilt=tilt, outliers=200)
    p = rp.RansacParams(threshold_deg=0.3, iterations=20000, seed=0, upright=True)
    pose = rp.estimate_pair(f_i, f_j, p)
    assert pose.model is rp.PairModel.ESSENTIAL and pose.upright is want_upright
    assert rotation_error_deg(pose.R, r) < 0.2
    if want_upright:  # refined as an upright model: a yaw alone, the vertical kept exactly
        assert rp.angle_deg(pose.R @ np.array([0.0, 1.0, 0.0]), np.array([0.0, 1.0, 0.0])) < 1e-9
    assert rp.angle_deg(pose.t, t / np.linalg.norm(t)) < 1.0
    assert pose.inliers[200:].mean() > 0.95 and pose.inliers[:200].mean() < 0.1


@pytest.mark.parametrize("tilt, fits_upright", [(0.0, True), (0.05, False)])
def test_a_tilted_general_hint_skips_the_upright_model(monkeypatch, tilt: float, fits_upright: bool) -> None:
    f_i, f_j, r, t = level_pair(0.6, np.array([1.0, 0.05, 0.5]), tilt=tilt, outliers=50)
    calls: list[bool] = []
    real = rp.ransac_essential

    def spy(f_i: np.ndarray, f_j: np.ndarray, p: rp.RansacParams, upright: bool = False,
            init: tuple[np.ndarray, np.ndarray] | None = None) -> tuple[np.ndarray, np.ndarray]:
        calls.append(upright)
        return real(f_i, f_j, p, upright=upright, init=init)

    monkeypatch.setattr(rp, "ransac_essential", spy)
    hint = rp.PairPose(rp.PairModel.ESSENTIAL, r, t / np.linalg.norm(t), np.ones(1, bool), 0.0, 5.0, 0, 1)
    p = rp.RansacParams(threshold_deg=0.3, iterations=2000, seed=0, upright=True)
    pose = rp.estimate_pair(f_i, f_j, p, hint=hint)
    assert (True in calls) is fits_upright  # tilted by 2.9 deg > 2 thresholds: the upright fit is not tried
    assert pose.upright is fits_upright and rotation_error_deg(pose.R, r) < 0.2
    tilt_deg = rp._hint_init(hint, f_i, f_j, p)[2]
    assert tilt_deg == pytest.approx(np.degrees(tilt), abs=1e-6)


def test_an_upright_hint_starts_the_upright_model() -> None:
    # 75 % outliers, one chunk of draws: from scratch the upright model is not found (the general
    # one, started from the hint, wins); started from an upright hint's inliers it is
    f_i, f_j, r, t = level_pair(0.6, np.array([1.0, 0.05, 0.5]), outliers=300)
    p = rp.RansacParams(threshold_deg=0.3, iterations=128, seed=0, upright=True)
    for upright in (True, False):
        hint = rp.PairPose(rp.PairModel.ESSENTIAL, r, t / np.linalg.norm(t), np.ones(1, bool), 0.0, 5.0, 0, 1,
                           upright=upright)
        pose = rp.estimate_pair(f_i, f_j, p, hint=hint)
        assert pose.upright is upright and rotation_error_deg(pose.R, r) < 0.05 and pose.inliers[300:].all()


def test_upright_model_only_when_asked() -> None:
    f_i, f_j, r, _ = level_pair(0.6, np.array([1.0, 0.05, 0.5]), outliers=50)
    assert rp.estimate_pair(f_i, f_j, P).upright is False  # level cameras, upright not asked for
    # general=False: the upright model alone, even on cameras tilted by 0.6 deg (the general one would win)
    f_i, f_j, r, _ = level_pair(0.6, np.array([1.0, 0.05, 0.5]), tilt=0.01, outliers=50)
    alone = rp.estimate_pair(f_i, f_j, rp.RansacParams(threshold_deg=0.3, iterations=2000, upright=True, general=False))
    both = rp.estimate_pair(f_i, f_j, rp.RansacParams(threshold_deg=0.3, iterations=2000, upright=True))
    assert alone.upright is True and both.upright is False


def test_upright_wins_over_a_general_model_that_barely_tilts() -> None:
    # tilted by 0.23 deg: the general model finds a few more inliers, but tilts the vertical by less
    # than 2 thresholds and the upright one keeps >= 95 % of them: upright
    f_i, f_j, r, _ = level_pair(0.6, np.array([1.0, 0.05, 0.5]), tilt=0.004, outliers=50)
    pose = rp.estimate_pair(f_i, f_j, rp.RansacParams(threshold_deg=0.3, iterations=2000, seed=0, upright=True))
    assert pose.upright is True and rotation_error_deg(pose.R, r) < 0.3


def test_tilt_of_an_essential_matrix() -> None:
    # the angle by which E's rotation turns the vertical (optical y), against the tilt put in
    f_i, f_j, r, t = level_pair(0.6, np.array([1.0, 0.05, 0.5]), tilt=0.1)
    e = rp.skew(t) @ r
    assert rp._tilt_deg(e, f_i[:8], f_j[:8]) == pytest.approx(np.degrees(0.1), abs=1e-3)  # 8 suffice
    assert rp._tilt_deg(e, f_i[:7], f_j[:7]) == 0.0  # too few to decompose: no evidence of tilt
