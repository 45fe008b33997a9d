"""Keypoints on perspective charts, lifted to unit bearings of the panorama, and matched.

Every chart of a panorama shares its optical centre, so a keypoint at chart
pixel ``(u, v)`` is the panorama bearing ``normalize(pano_from_chart @ K^-1 [u, v, 1])``
(OpenCV optical frame of the panorama, see :mod:`panoimager_ros.geometry.erp`).

Charts overlap, so the same scene point is detected in several charts. We
deduplicate by *ownership*: a bearing is kept only from the chart whose
viewing axis is closest to it (the spherical Voronoi cell of the chart axes).
Cells are much smaller than the chart field of view, so an owned keypoint is
always well inside its chart, and every direction is owned exactly once.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from panoimager_ros.core.errors import InputError
from panoimager_ros.core.types import Chart

_FLANN_MIN_SIZE = 2000  # SIFT sets larger than this are matched with FLANN kd-trees


class Detector(enum.Enum):
    """Keypoint detector and descriptor."""

    SIFT = "sift"  # float descriptors (128), L2 distance
    ORB = "orb"  # binary descriptors (32 bytes), Hamming distance


@dataclass(eq=False)  # holds arrays: == is identity
class PanoFeatures:
    """Deduplicated features of one panorama."""

    bearings: np.ndarray  # (N, 3) float64 unit bearings, panorama optical frame
    descriptors: np.ndarray  # (N, D) float32 (SIFT) or uint8 (ORB)
    chart_index: np.ndarray  # (N,) int, chart that owns each feature
    detector: Detector  # which detector made the descriptors
    pixel_angle_rad: float = 0.0  # angle of one detection pixel at its chart centre (rad); 0 = unknown

    def __len__(self) -> int:
        return int(self.bearings.shape[0])


def _make_detector(detector: Detector, max_features: int) -> Any:
    if detector is Detector.SIFT:
        return cv2.SIFT_create(nfeatures=int(max_features))
    if detector is Detector.ORB:
        return cv2.ORB_create(nfeatures=int(max_features), edgeThreshold=15, patchSize=15)
    raise InputError("detector", f"expected a Detector, got {detector!r}")


def _empty(detector: Detector) -> PanoFeatures:
    dim, dt = (128, np.float32) if detector is Detector.SIFT else (32, np.uint8)
    return PanoFeatures(np.zeros((0, 3)), np.zeros((0, dim), dt), np.zeros(0, np.int64), detector)


def keypoints_to_bearings(
    pts: np.ndarray,  # (M, 2) chart pixel (u, v), pixel centres at integers
    K: np.ndarray,  # (3, 3)
    pano_from_chart: np.ndarray,  # (3, 3)
) -> np.ndarray:
    """Chart pixels -> (M, 3) unit bearings in the panorama optical frame."""
    pts = np.asarray(pts, dtype=np.float64).reshape(-1, 2)
    homo = np.concatenate([pts, np.ones((len(pts), 1))], axis=1)
    rays = homo @ np.linalg.inv(K).T @ np.asarray(pano_from_chart, dtype=np.float64).T
    return rays / np.linalg.norm(rays, axis=1, keepdims=True)


def _to_gray(image: np.ndarray) -> np.ndarray:
    img = np.asarray(image)
    if img.dtype != np.uint8:
        img = np.clip(img, 0, 255).astype(np.uint8)
    return cv2.cvtColor(img, cv2.COLOR_RGB2GRAY) if img.ndim == 3 else img


def detect_pano_features(charts: list[Chart], detector: Detector, max_features_per_chart: int) -> PanoFeatures:
    """Detect on every chart of ONE panorama, lift to bearings, keep each direction once."""
    if not charts:
        return _empty(detector)
    if len({c.pano_index for c in charts}) != 1:
        raise InputError("charts", "expected the charts of a single panorama")
    det = _make_detector(detector, max_features_per_chart)
    axes = np.stack([np.asarray(c.pano_from_chart)[:, 2] for c in charts])  # (C, 3) viewing axes
    bearings, descs, owners = [], [], []
    for ci, chart in enumerate(charts):
        mask = None if chart.valid is None else np.asarray(chart.valid, dtype=np.uint8) * 255
        kps, desc = det.detectAndCompute(_to_gray(chart.image), mask)
        if desc is None or len(kps) == 0:
            continue
        pts = np.array([k.pt for k in kps], dtype=np.float64)
        b = keypoints_to_bearings(pts, chart.K, chart.pano_from_chart)
        own = np.argmax(b @ axes.T, axis=1) == ci
        bearings.append(b[own])
        descs.append(desc[own])
        owners.append(np.full(int(own.sum()), chart.chart_index, dtype=np.int64))
    if not bearings or sum(len(b) for b in bearings) == 0:
        return _empty(detector)
    return PanoFeatures(np.concatenate(bearings), np.concatenate(descs), np.concatenate(owners), detector)


def _matcher(detector: Detector, size: int) -> Any:
    """Brute force for ORB or small sets; randomised kd-trees (FLANN) for large SIFT sets."""
    if detector is Detector.SIFT and size > _FLANN_MIN_SIZE:
        return cv2.FlannBasedMatcher({"algorithm": 1, "trees": 4}, {"checks": 64})
    return cv2.BFMatcher(cv2.NORM_L2 if detector is Detector.SIFT else cv2.NORM_HAMMING, crossCheck=False)


def match_features(a: PanoFeatures, b: PanoFeatures, ratio: float = 0.8, mutual: bool = True) -> np.ndarray:
    """Descriptor matches ``a -> b``: (M, 2) int indices ``(i_a, i_b)``.

    Lowe ratio test on the two nearest neighbours in ``b``, then (optionally) a
    mutual check: ``i_a`` must also be the nearest neighbour of ``i_b`` in ``a``.
    """
    if a.detector is not b.detector:
        raise InputError("features", f"expected one detector, got {a.detector} and {b.detector}")
    if len(a) < 2 or len(b) < 2:
        return np.zeros((0, 2), dtype=np.int64)
    cv2.setRNGSeed(0)  # FLANN's randomised kd-trees: the same matches on every run
    bf = _matcher(a.detector, min(len(a), len(b)))
    knn = bf.knnMatch(a.descriptors, b.descriptors, k=2)
    pairs = [(m[0].queryIdx, m[0].trainIdx) for m in knn if len(m) == 2 and m[0].distance < ratio * m[1].distance]
    if not pairs:
        return np.zeros((0, 2), dtype=np.int64)
    out = np.array(pairs, dtype=np.int64)
    if mutual:
        back = bf.match(b.descriptors, a.descriptors)
        best_a = np.full(len(b), -1, dtype=np.int64)
        for m in back:
            best_a[m.queryIdx] = m.trainIdx
        out = out[best_a[out[:, 1]] == out[:, 0]]
    return out
