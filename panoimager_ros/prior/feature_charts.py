"""Features of the classical prior, detected on dedicated charts of the input-resolution panorama.

The splat charts are sized for the Gaussian fit (96 px at ``fast``), far below the resolution
of the photo. Here each panorama is detected on its own: the ERP, at its input resolution up to
``max_height``, is resampled onto the 6 faces of a cube (``fov_deg`` wide, slightly more than the
90 deg of a face so that a keypoint near a face border keeps its support), each face sized so
that its centre pixel subtends one ERP pixel. Keypoints are lifted to bearings and kept once
(ownership, :mod:`.features`).

Feature budget: SIFT runs at a low contrast threshold (``min_contrast``); the ``budget``
strongest keypoints of the panorama (by DoG response) are kept, i.e. the contrast threshold
adapts per panorama to reach the budget (reported as ``response_cut``). Descriptors are
RootSIFT (L1-normalised, square-rooted SIFT: Euclidean distance = Hellinger kernel) when asked.

``ignore`` is an ERP mask (white = ignore): features there are never detected.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from panoimager_ros.core.errors import InputError
from panoimager_ros.geometry.erp import dir_to_pixel
from panoimager_ros.geometry.pinhole import intrinsics_from_fov, pixel_rays
from panoimager_ros.prior.features import Detector, PanoFeatures, _empty, _to_gray, keypoints_to_bearings

_FACE_LONLAT_DEG = ((0.0, 0.0), (90.0, 0.0), (180.0, 0.0), (270.0, 0.0), (0.0, 89.999), (0.0, -89.999))


@dataclass
class FeatureParams:
    """How features are detected (mirrors the ``feature_*`` fields of ClassicalConfig)."""

    detector: Detector = Detector.SIFT  # keypoint detector / descriptor
    max_height: int = 512  # the input ERP is area-downscaled to at most this height before detection
    budget: int = 6000  # keypoints kept per panorama (the strongest by detector response)
    min_contrast: float = 0.01  # SIFT contrast threshold of the detection pass (the budget cut lies above it)
    root_sift: bool = True  # RootSIFT descriptors (SIFT only)
    fov_deg: float = 100.0  # field of view of each cube-face chart (deg, > 90 for border support)
    min_chart_size: int = 96  # cube faces are at least this many pixels wide


@dataclass
class FeatureStats:
    """What the detector found on one panorama (for report.json)."""

    detected: int  # keypoints above min_contrast, after ownership
    kept: int  # keypoints kept (<= budget)
    response_cut: float  # detector response of the weakest kept keypoint (the adaptive threshold)
    pixel_angle_deg: float  # angle of one feature-chart pixel at the chart centre (deg)
    masked_frac: float  # fraction of the ERP ignored by the mask


def face_rotations() -> np.ndarray:
    """(6, 3, 3) pano_from_chart rotations of the cube faces (columns: chart x, y, z in the pano frame)."""
    out = []
    for lon_d, lat_d in _FACE_LONLAT_DEG:
        lon, lat = np.radians(lon_d), np.radians(lat_d)
        z = np.array([np.cos(lat) * np.sin(lon), -np.sin(lat), np.cos(lat) * np.cos(lon)])
        x = np.array([np.cos(lon), 0.0, -np.sin(lon)])
        y = np.cross(z, x)
        out.append(np.stack([x, y / np.linalg.norm(y), z], axis=-1))
    return np.stack(out)


def face_size(erp_width: int, p: FeatureParams) -> int:
    """Face width (px) whose centre pixel subtends one ERP pixel (2 pi / W rad)."""
    f = erp_width / (2.0 * np.pi)
    return max(int(p.min_chart_size), int(round(2.0 * f * np.tan(np.radians(p.fov_deg) / 2.0))))


def _face_maps(K: np.ndarray, rot: np.ndarray, size: int, w: int, h: int) -> tuple[np.ndarray, np.ndarray]:
    u, v = dir_to_pixel(pixel_rays(K, size, size).reshape(-1, 3) @ rot.T, w, h)
    return u.reshape(size, size).astype(np.float32), v.reshape(size, size).astype(np.float32)


def _prepare(image: np.ndarray, ignore: np.ndarray | None, p: FeatureParams) -> tuple[np.ndarray, np.ndarray]:
    gray = _to_gray(image)
    if gray.shape[1] != 2 * gray.shape[0]:
        raise InputError("feature image", f"expected a 2:1 ERP, got {gray.shape[1]}x{gray.shape[0]}")
    if gray.shape[0] > p.max_height:
        gray = cv2.resize(gray, (2 * p.max_height, p.max_height), interpolation=cv2.INTER_AREA)
    keep = np.ones(gray.shape, np.uint8) * 255
    if ignore is not None:
        m = cv2.resize(np.asarray(ignore, np.uint8), gray.shape[::-1], interpolation=cv2.INTER_NEAREST)
        keep[m > 0] = 0
    return gray, keep


def _detector(p: FeatureParams) -> Any:
    if p.detector is Detector.SIFT:
        return cv2.SIFT_create(nfeatures=0, contrastThreshold=float(p.min_contrast))
    return cv2.ORB_create(nfeatures=int(p.budget), edgeThreshold=15, patchSize=15)


def root_sift(desc: np.ndarray) -> np.ndarray:
    """(N, 128) SIFT -> RootSIFT (L1-normalise, square root), float32."""
    d = np.asarray(desc, np.float32)
    return np.sqrt(d / np.maximum(d.sum(axis=1, keepdims=True), 1e-12)).astype(np.float32)


def detect_erp_features(image: np.ndarray, p: FeatureParams,
                        ignore: np.ndarray | None = None) -> tuple[PanoFeatures, FeatureStats]:
    """Features of one ERP image (H, W[, 3]) uint8 on its cube-face charts (module doc)."""
    gray, keep = _prepare(image, ignore, p)
    h, w = gray.shape
    size = face_size(w, p)
    K = intrinsics_from_fov(p.fov_deg, size, size)
    rots = face_rotations()
    axes = rots[:, :, 2]
    det = _detector(p)
    faces: list[tuple[np.ndarray, Any, np.ndarray]] = []  # per face: (gray face, keypoints, bearings)
    found: list[tuple[float, int, int]] = []
    for ci, rot in enumerate(rots):
        mu, mv = _face_maps(K, rot, size, w, h)
        face = cv2.remap(gray, mu, mv, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
        fmask = cv2.remap(keep, mu, mv, cv2.INTER_NEAREST, borderMode=cv2.BORDER_WRAP)
        kps = det.detect(face, fmask)
        if not kps:
            faces.append((face, [], np.zeros((0, 3))))
            continue
        b = keypoints_to_bearings(np.array([k.pt for k in kps]), K, rot)
        own = np.argmax(b @ axes.T, axis=1) == ci
        faces.append((face, [k for k, o in zip(kps, own) if o], b[own]))
        found += [(kp.response, ci, n) for n, kp in enumerate(faces[-1][1])]
    stats = FeatureStats(len(found), 0, 0.0, float(np.degrees(2.0 * np.tan(np.radians(p.fov_deg) / 2) / size)),
                         float(np.mean(keep == 0)))
    if not found:
        return _empty(p.detector), stats
    found.sort(key=lambda x: -x[0])
    chosen = found[:int(p.budget)]
    stats.kept, stats.response_cut = len(chosen), float(chosen[-1][0])
    bearings, descs, owners = [], [], []
    for ci, (face, kps, _b) in enumerate(faces):
        sel = sorted(n for _, c, n in chosen if c == ci)
        if not sel:
            continue
        kp_sel, desc = det.compute(face, [kps[n] for n in sel])
        if desc is None or not kp_sel:
            continue
        # compute() may drop keypoints: re-associate by position
        pts = np.array([k.pt for k in kp_sel])
        bearings.append(keypoints_to_bearings(pts, K, rots[ci]))
        descs.append(root_sift(desc) if (p.root_sift and p.detector is Detector.SIFT) else desc)
        owners.append(np.full(len(kp_sel), ci, np.int64))
    if not bearings:
        return _empty(p.detector), stats
    feats = PanoFeatures(np.concatenate(bearings), np.concatenate(descs), np.concatenate(owners), p.detector)
    feats.pixel_angle_rad = float(np.radians(stats.pixel_angle_deg))
    return feats, stats
