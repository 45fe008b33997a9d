"""Tests of the dedicated feature charts (panoimager_ros/prior/feature_charts.py) and the rig mask (mask.py)."""

from __future__ import annotations

import numpy as np
import pytest

from panoimager_ros.core.errors import ConfigError, InputError
from panoimager_ros.geometry.erp import erp_directions
from panoimager_ros.prior.feature_charts import FeatureParams, detect_erp_features, face_rotations, face_size, root_sift
from panoimager_ros.prior.features import match_features
from panoimager_ros.prior.mask import MaskConfig, ignore_mask
from panoimager_ros.synthetic.scenes import TrajectoryKind, make_capture


@pytest.fixture(scope="module")
def erp() -> np.ndarray:
    return make_capture(TrajectoryKind.ORBIT, num_panos=1, height=256, seed=3).panoramas[0].image


def test_faces_cover_the_sphere_once() -> None:
    rots = face_rotations()
    for r in rots:
        np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-9)
        assert np.linalg.det(r) == pytest.approx(1.0)
    dirs = erp_directions(32, 64).reshape(-1, 3)
    owner_cos = (dirs @ rots[:, :, 2].T).max(axis=1)
    # every direction is owned by a face whose axis is within the cube-cell radius (54.7 deg) < fov/2 diagonal
    assert np.degrees(np.arccos(owner_cos.min())) < 54.8
    assert face_size(1024, FeatureParams()) == pytest.approx(2 * 1024 / (2 * np.pi) * np.tan(np.radians(50)), abs=1)


def test_budget_caps_and_resolution_sets_the_pixel_angle(erp: np.ndarray) -> None:
    f, st = detect_erp_features(erp, FeatureParams(budget=300))
    assert len(f) <= 300 and st.kept == len(f) and st.detected > 300
    assert f.pixel_angle_rad == pytest.approx(2 * np.pi / erp.shape[1], rel=0.05)  # one ERP pixel
    assert np.allclose(np.linalg.norm(f.bearings, axis=1), 1.0)
    np.testing.assert_allclose(np.linalg.norm(f.descriptors, axis=1), 1.0, atol=1e-4)  # RootSIFT is L2-unit
    big, st_big = detect_erp_features(erp, FeatureParams(budget=100000))
    assert len(big) > len(f) and st_big.response_cut <= st.response_cut  # the cut adapts to the budget


def test_root_sift_is_hellinger() -> None:
    d = np.abs(np.random.default_rng(0).normal(size=(5, 128))).astype(np.float32)
    r = root_sift(d)
    p = d / d.sum(1, keepdims=True)
    np.testing.assert_allclose(r @ r.T, np.sqrt(p) @ np.sqrt(p).T, rtol=1e-5)


def test_rotated_panorama_matches_at_the_right_bearings(erp: np.ndarray) -> None:
    shift = erp.shape[1] // 5  # a yaw of 72 deg is a column roll of the ERP
    a, _ = detect_erp_features(erp, FeatureParams(budget=1500))
    b, _ = detect_erp_features(np.roll(erp, shift, axis=1), FeatureParams(budget=1500))
    m = match_features(a, b)
    assert len(m) > 200
    yaw = -2 * np.pi * shift / erp.shape[1]  # optical frame: +x right, column increases with longitude
    c, s = np.cos(yaw), np.sin(yaw)
    r = np.array([[c, 0, -s], [0, 1, 0], [s, 0, c]])
    err = np.degrees(np.arccos(np.clip(np.sum((a.bearings[m[:, 0]] @ r.T) * b.bearings[m[:, 1]], 1), -1, 1)))
    assert np.median(err) < 0.5


def test_mask_removes_features_at_the_nadir(erp: np.ndarray) -> None:
    cfg = MaskConfig(nadir_deg=40.0)
    m = ignore_mask(cfg, *erp.shape[:2])
    assert m is not None and m[-1].all() and not m[0].any()
    f, st = detect_erp_features(erp, FeatureParams(), m)
    assert st.masked_frac == pytest.approx(m.mean(), abs=0.01)
    assert np.degrees(np.arccos(f.bearings[:, 1].max())) >= 40.0 - 1.0  # no bearing inside the cap (+y = down)
    assert ignore_mask(MaskConfig(nadir_deg=0.0), 8, 16) is None


def test_mask_image_and_bad_masks(tmp_path) -> None:
    import cv2

    img = np.zeros((16, 32), np.uint8)
    img[:, :8] = 255
    path = tmp_path / "mask.png"
    cv2.imwrite(str(path), img)
    m = ignore_mask(MaskConfig(nadir_deg=0.0, image=str(path)), 32, 64)
    assert m[:, :16].all() and not m[:, 16:].any()
    with pytest.raises(ConfigError, match=r"config 'prior\.mask\.nadir_deg'"):
        MaskConfig(nadir_deg=95.0)
    with pytest.raises(ConfigError, match=r"config 'prior\.mask\.image'"):
        MaskConfig(image=str(tmp_path / "missing.png"))
    cv2.imwrite(str(tmp_path / "square.png"), np.zeros((16, 16), np.uint8))
    with pytest.raises(InputError, match="2:1"):
        ignore_mask(MaskConfig(image=str(tmp_path / "square.png")), 32, 64)
