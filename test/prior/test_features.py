"""Tests of chart keypoints -> panorama bearings and matching (panoimager_ros/prior/features.py)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from panoimager_ros.core.errors import InputError
from panoimager_ros.geometry.charts import ChartConfig, chart_intrinsics, chart_rotations, decompose
from panoimager_ros.prior.features import (
    Detector,
    PanoFeatures,
    detect_pano_features,
    keypoints_to_bearings,
    match_features,
)

CFG = ChartConfig(size=128)


def textured_erp(height: int = 128, seed: int = 0) -> np.ndarray:
    """Blob texture ERP (H, 2H, 3) uint8: multi-scale smoothed noise, rich in corners."""
    rng = np.random.default_rng(seed)
    img = np.zeros((height, 2 * height), np.float32)
    for s in (4, 8, 16):
        small = rng.random((height // s, 2 * height // s)).astype(np.float32)
        img += cv2.resize(small, (2 * height, height), interpolation=cv2.INTER_CUBIC)
    img = (img - img.min()) / (img.max() - img.min()) * 255
    return np.repeat(img[..., None], 3, axis=2).astype(np.uint8)


def rot_y(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


@pytest.fixture(scope="module")
def pano_features() -> tuple[PanoFeatures, PanoFeatures, np.ndarray]:
    """Features of a panorama and of the same panorama rolled by 1/8 turn (a yaw of 45 deg)."""
    img = textured_erp()
    shift = img.shape[1] // 8
    a = detect_pano_features(decompose(img, 0, CFG), Detector.SIFT, 400)
    b = detect_pano_features(decompose(np.roll(img, shift, axis=1), 1, CFG), Detector.SIFT, 400)
    return a, b, rot_y(2 * np.pi * shift / img.shape[1])


def test_principal_point_maps_to_chart_axis() -> None:
    k, rots = chart_intrinsics(CFG), chart_rotations(CFG)
    for r in rots[[0, 9, 17]]:
        b = keypoints_to_bearings(np.array([[k[0, 2], k[1, 2]]]), k, r)
        np.testing.assert_allclose(b[0], r[:, 2], atol=1e-12)


def test_bearings_round_trip_to_pixels() -> None:
    k, r = chart_intrinsics(CFG), chart_rotations(CFG)[3]
    pts = np.random.default_rng(1).uniform(0, CFG.size - 1, (50, 2))
    b = keypoints_to_bearings(pts, k, r)
    np.testing.assert_allclose(np.linalg.norm(b, axis=1), 1.0, atol=1e-12)
    cam = b @ r  # back into the chart frame
    proj = cam @ k.T
    np.testing.assert_allclose(proj[:, :2] / proj[:, 2:], pts, atol=1e-9)


def test_detect_shapes_and_ownership(pano_features) -> None:
    a, _, _ = pano_features
    assert len(a) > 100
    assert a.bearings.shape == (len(a), 3) and a.descriptors.shape == (len(a), 128)
    assert a.chart_index.shape == (len(a),)
    np.testing.assert_allclose(np.linalg.norm(a.bearings, axis=1), 1.0, atol=1e-9)
    axes = chart_rotations(CFG)[:, :, 2]
    np.testing.assert_array_equal(np.argmax(a.bearings @ axes.T, axis=1), a.chart_index)


def test_no_cross_chart_duplicates(pano_features) -> None:
    a, _, _ = pano_features
    cos = a.bearings @ a.bearings.T
    other = a.chart_index[:, None] != a.chart_index[None, :]
    close = (cos > np.cos(np.radians(0.05))) & other
    assert close.sum() == 0


def test_match_recovers_known_rotation(pano_features) -> None:
    a, b, r = pano_features
    m = match_features(a, b, ratio=0.8, mutual=True)
    assert m.shape[1] == 2 and len(m) > 50
    assert len(np.unique(m[:, 0])) == len(m) and len(np.unique(m[:, 1])) == len(m)  # mutual => one-to-one
    err = np.degrees(np.arccos(np.clip(np.sum(a.bearings[m[:, 0]] @ r.T * b.bearings[m[:, 1]], 1), -1, 1)))
    assert np.mean(err < 1.0) > 0.9


def test_orb_detector_smoke() -> None:
    charts = decompose(textured_erp(seed=3), 0, CFG)
    f = detect_pano_features(charts, Detector.ORB, 300)
    assert len(f) > 50 and f.descriptors.dtype == np.uint8 and f.descriptors.shape[1] == 32
    assert len(match_features(f, f)) > 0.5 * len(f)  # self-matches pass the ratio test


def test_constant_image_has_no_features() -> None:
    charts = decompose(np.full((64, 128, 3), 90, np.uint8), 0, ChartConfig(size=64))
    f = detect_pano_features(charts, Detector.SIFT, 100)
    assert len(f) == 0 and f.bearings.shape == (0, 3)
    assert match_features(f, f).shape == (0, 2)


def test_bad_inputs_raise() -> None:
    c0 = decompose(textured_erp(64), 0, ChartConfig(size=64))[:2]
    c1 = decompose(textured_erp(64), 1, ChartConfig(size=64))[:2]
    with pytest.raises(InputError, match="^charts:"):
        detect_pano_features(c0 + c1, Detector.SIFT, 100)
    sift = detect_pano_features(c0, Detector.SIFT, 100)
    orb = detect_pano_features(c0, Detector.ORB, 100)
    with pytest.raises(InputError, match="^features:"):
        match_features(sift, orb)


def test_features_in_lists_compare_by_identity() -> None:
    """PanoFeatures hold arrays: ``in`` / ``index`` are by identity and never raise (issue 28)."""
    rng = np.random.default_rng(0)
    b = rng.normal(size=(5, 3))
    feats = [PanoFeatures(b, np.zeros((5, 128), np.float32), np.zeros(5, np.int64), Detector.SIFT) for _ in range(3)]
    assert feats.index(feats[2]) == 2 and feats[1] in feats and feats[0] != feats[1]
