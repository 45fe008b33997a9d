"""Guided matching: once a pair model exists, match descriptors only among geometrically possible partners.

For every feature of panorama i, the candidates in panorama j are the features within
``threshold`` (rad) of its epipolar great circle (essential model: symmetric epipolar sines,
in front of both cameras) or of its rotated bearing (rotation model). The nearest candidate by
descriptor distance is kept when it passes the ratio test against the second-nearest candidate
and the mutual check (it is also the nearest candidate of j's feature). Far fewer competitors
than in the unguided search, so many more true matches survive the ratio test on repetitive or
weak texture. Candidates are few (a band of ``2 threshold`` around a great circle), so
descriptor distances are computed for the candidate pairs only.

A guided match is never evidence for its model (a wrong model gathers guided "inliers" too):
the pair's significance is judged on the unguided matches (:mod:`.pairs`).
"""

from __future__ import annotations

import numpy as np

from panoimager_ros.prior.epipolar import skew
from panoimager_ros.prior.features import PanoFeatures
from panoimager_ros.prior.relpose import PairModel, PairPose, triangulate_depths

_ROWS = 1024  # features of panorama i handled per block (bounds the (rows, N_j) temporaries)


def _candidates(pose: PairPose, f_i: np.ndarray, f_j: np.ndarray, n_i: np.ndarray | None,
                thr: float) -> tuple[np.ndarray, ...]:
    """(rows, cols) of the bearing pairs that agree with the model to ``thr`` rad (float32 sines).

    Essential model: the symmetric sum of epipolar sines < 2 sin(thr). Its first half alone is
    computed densely; the second (``n_i``: the (B, 3) unit epipolar normals in i of f_j) only for
    the pairs whose first half already passes (both halves are >= 0).
    """
    f_i, f_j = np.asarray(f_i, np.float32), np.asarray(f_j, np.float32)
    r = np.asarray(pose.R, np.float32)
    if pose.model is PairModel.ROTATION or n_i is None:
        return np.nonzero((f_i @ r.T) @ f_j.T > np.float32(np.cos(thr)))
    e = np.asarray(skew(pose.t) @ pose.R, np.float32)
    n_j = f_i @ e.T  # (A, 3) epipolar plane normals in j
    n_j /= np.maximum(np.linalg.norm(n_j, axis=1, keepdims=True), 1e-12)
    bound = np.float32(2.0 * np.sin(thr))
    first = n_j @ f_j.T  # (A, B) signed sines; two comparisons are cheaper than np.abs of the whole matrix
    rows, cols = np.nonzero((first < bound) & (first > -bound))
    second = np.abs(np.einsum("kd,kd->k", f_i[rows], n_i[cols]))
    keep = np.abs(first[rows, cols]) + second < bound
    return rows[keep], cols[keep]


def _normals_in_i(pose: PairPose, f_j: np.ndarray) -> np.ndarray | None:
    """(B, 3) float32 unit epipolar plane normals in i of j's bearings (essential model), else None."""
    if pose.model is PairModel.ROTATION:
        return None
    e = np.asarray(skew(pose.t) @ pose.R, np.float32)
    n_i = np.asarray(f_j, np.float32) @ e
    return n_i / np.maximum(np.linalg.norm(n_i, axis=1, keepdims=True), 1e-12)


def _in_front(pose: PairPose, f_i: np.ndarray, f_j: np.ndarray) -> np.ndarray:
    """(K,) bool: the paired bearings triangulate in front of both cameras."""
    if pose.model is PairModel.ROTATION:
        return np.ones(len(f_i), bool)
    d_i, d_j = triangulate_depths(f_i, f_j, pose.R, pose.t)
    return (d_i > 0) & (d_j > 0)


def _best_two(key: np.ndarray, other: np.ndarray, dist: np.ndarray,
              size: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per key (0..size-1): (best partner or -1, best distance, second-best distance) over candidate pairs."""
    order = np.lexsort((dist, key))
    key, other, dist = key[order], other[order], dist[order]
    first = np.ones(len(key), bool)
    first[1:] = key[1:] != key[:-1]
    best, d1, d2 = np.full(size, -1, np.int64), np.full(size, np.inf), np.full(size, np.inf)
    best[key[first]], d1[key[first]] = other[first], dist[first]
    second = np.zeros(len(key), bool)
    second[1:] = first[:-1] & ~first[1:]
    d2[key[second]] = dist[second]
    return best, d1, d2


def guided_matches(a: PanoFeatures, b: PanoFeatures, pose: PairPose, threshold_rad: float,
                   ratio: float = 0.8) -> np.ndarray:
    """(M, 2) int matches (i_a, i_b) under the model ``pose`` (cam_b_from_cam_a), see module doc."""
    if len(a) < 2 or len(b) < 2:
        return np.zeros((0, 2), np.int64)
    rows, cols, dists = [], [], []
    n_i = _normals_in_i(pose, b.bearings)
    desc_a, desc_b = np.asarray(a.descriptors, np.float32), np.asarray(b.descriptors, np.float32)
    sq_b = (desc_b * desc_b).sum(1)
    for r0 in range(0, len(a), _ROWS):
        r, c = _candidates(pose, a.bearings[r0:r0 + _ROWS], b.bearings, n_i, threshold_rad)
        keep = _in_front(pose, a.bearings[r + r0], b.bearings[c])
        r, c = r[keep], c[keep]
        block = desc_a[r0:r0 + _ROWS]
        # descriptor distances of the candidate pairs, from one product per block (no (K, 128) gathers)
        d2 = (block * block).sum(1)[r] + sq_b[c] - 2.0 * (block @ desc_b.T)[r, c]
        rows.append(r + r0)
        cols.append(c)
        dists.append(np.sqrt(np.maximum(d2, 0.0)))
    ia, ib = np.concatenate(rows).astype(np.int64), np.concatenate(cols).astype(np.int64)
    if len(ia) == 0:
        return np.zeros((0, 2), np.int64)
    dist = np.concatenate(dists)
    best_b, d1, d2 = _best_two(ia, ib, dist, len(a))
    best_a, _, _ = _best_two(ib, ia, dist, len(b))
    q = np.nonzero((best_b >= 0) & (d1 < ratio * d2))[0]
    q = q[best_a[best_b[q]] == q]  # mutual
    return np.stack([q, best_b[q]], axis=1).astype(np.int64)
