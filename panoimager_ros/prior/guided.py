"""Guided matching: once a pair model exists, match descriptors only among geometrically possible partners.

For every feature of panorama i, the candidates in panorama j are the features within
``threshold`` (rad) of its epipolar great circle (essential model: symmetric epipolar angle,
in front of both cameras) or of its rotated bearing (rotation model). The nearest candidate by
descriptor distance is kept when it passes the ratio test against the second-nearest candidate
and the mutual check (it is also i's feature's best partner among the candidates of j's
feature). Far fewer competitors than in the unguided search, so many more true matches survive
the ratio test on repetitive or weak texture.
"""

from __future__ import annotations

import numpy as np

from panoimager_ros.prior.features import PanoFeatures
from panoimager_ros.prior.relpose import PairModel, PairPose, skew, triangulate_depths

_ROWS = 1024  # features of panorama i handled per block (bounds the (rows, N_j) temporaries)


def _sq_dist(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(A, B) squared Euclidean descriptor distances (float32)."""
    a, b = np.asarray(a, np.float32), np.asarray(b, np.float32)
    return np.maximum((a * a).sum(1)[:, None] + (b * b).sum(1)[None] - 2.0 * a @ b.T, 0.0)


def _geometric_ok(pose: PairPose, f_i: np.ndarray, f_j: np.ndarray, thr: float) -> np.ndarray:
    """(A, B) bool: which (i, j) bearing pairs agree with the model to ``thr`` rad (float32 sines)."""
    f_i, f_j = np.asarray(f_i, np.float32), np.asarray(f_j, np.float32)
    r = np.asarray(pose.R, np.float32)
    if pose.model is PairModel.ROTATION:
        return (f_i @ r.T) @ f_j.T > np.float32(np.cos(thr))
    t = np.asarray(pose.t, np.float32)
    e = np.asarray(skew(pose.t) @ pose.R, np.float32)
    n_j = f_i @ e.T  # (A, 3) epipolar plane normals in j
    n_j /= np.maximum(np.linalg.norm(n_j, axis=1, keepdims=True), 1e-12)
    n_i = f_j @ e  # (B, 3) in i
    n_i /= np.maximum(np.linalg.norm(n_i, axis=1, keepdims=True), 1e-12)
    ok = np.abs(n_j @ f_j.T) + np.abs(f_i @ n_i.T) < np.float32(2.0 * np.sin(thr))
    # in front of both cameras (triangulate_depths' numerators, its denominator is positive)
    a = f_i @ r.T
    c = a @ f_j.T
    at, bt = (a @ t)[:, None], (f_j @ t)[None]
    return ok & (c * bt > at) & (bt > c * at)


def guided_matches(a: PanoFeatures, b: PanoFeatures, pose: PairPose, threshold_rad: float,
                   ratio: float = 0.8) -> np.ndarray:
    """(M, 2) int matches (i_a, i_b) under the model ``pose`` (cam_b_from_cam_a), see module doc."""
    if len(a) < 2 or len(b) < 2:
        return np.zeros((0, 2), np.int64)
    best_b = np.full(len(a), -1, np.int64)
    best_d = np.full(len(a), np.inf, np.float32)
    col_best = np.full(len(b), np.inf, np.float32)  # best candidate distance of each b feature
    col_arg = np.full(len(b), -1, np.int64)
    for r0 in range(0, len(a), _ROWS):
        sl = slice(r0, min(len(a), r0 + _ROWS))
        ok = _geometric_ok(pose, a.bearings[sl], b.bearings, threshold_rad)
        d = np.where(ok, _sq_dist(a.descriptors[sl], b.descriptors), np.inf)
        order = np.argpartition(d, 1, axis=1)[:, :2] if d.shape[1] >= 2 else np.zeros((len(d), 2), np.int64)
        rows = np.arange(len(d))
        d1, d2 = d[rows, order[:, 0]], d[rows, order[:, 1]]
        first = np.where(d1 <= d2, order[:, 0], order[:, 1])
        lo, hi = np.minimum(d1, d2), np.maximum(d1, d2)
        good = np.isfinite(lo) & (lo < (ratio ** 2) * hi)  # squared distances: ratio squared
        best_b[sl] = np.where(good, first, -1)
        best_d[sl] = lo
        cmin = d.min(axis=0)
        better = cmin < col_best
        col_best = np.where(better, cmin, col_best)
        col_arg = np.where(better, r0 + d.argmin(axis=0), col_arg)
    ia = np.nonzero(best_b >= 0)[0]
    ib = best_b[ia]
    mutual = col_arg[ib] == ia
    out = np.stack([ia[mutual], ib[mutual]], axis=1).astype(np.int64)
    if pose.model is PairModel.ESSENTIAL and len(out):
        d_i, d_j = triangulate_depths(a.bearings[out[:, 0]], b.bearings[out[:, 1]], pose.R, pose.t)
        out = out[(d_i > 0) & (d_j > 0)]
    return out
