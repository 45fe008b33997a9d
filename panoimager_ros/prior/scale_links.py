"""Relative baseline scale of two pair edges that share a panorama but no feature.

A learned matcher's keypoints are not SIFT's: an edge measured with learned matches and an edge
measured with SIFT see different feature indices in the panorama they share, so
:func:`~panoimager_ros.prior.relpose.relative_scales` finds no common feature and the learned
edge's scale stays unknown. Its direction then fixes its partner's centre only along a line.
Features of the two edges that look along nearly the same ray of the shared panorama see
nearly the same surface: the ratio of their unit-baseline depths, over many such neighbours,
is the ratio of the two baselines (its median is robust to the neighbours that straddle a
depth edge).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from scipy.spatial import cKDTree

NEAR_DEG = 1.0  # two features of one panorama closer than this (angle between bearings) see the same surface
MIN_NEAR = 10  # neighbour pairs needed before two edges are related by them


def nearby_log_ratios(depth_a: Mapping[int, float], depth_b: Mapping[int, float], bearings: np.ndarray,
                      near_deg: float = NEAR_DEG) -> np.ndarray:
    """``log(d_b / d_a)`` for each feature of edge a whose nearest feature of edge b lies within ``near_deg``.

    ``depth_a``, ``depth_b``: {feature index in the shared panorama: unit-baseline depth} of the
    two edges; ``bearings``: (N, 3) unit bearings of that panorama's features. Features with a
    depth <= 0 (behind a camera) take no part. Returns (K,) float64, K <= len(depth_a).
    """
    fa = np.array([f for f, d in depth_a.items() if d > 0], np.int64)
    fb = np.array([f for f, d in depth_b.items() if d > 0], np.int64)
    if len(fa) == 0 or len(fb) == 0:
        return np.zeros(0)
    chord = 2.0 * np.sin(np.radians(near_deg) / 2.0)  # chord length of near_deg on the unit sphere
    dist, idx = cKDTree(bearings[fb]).query(bearings[fa], k=1, distance_upper_bound=chord)
    hit = np.isfinite(dist)
    da = np.array([depth_a[int(f)] for f in fa[hit]])
    db = np.array([depth_b[int(f)] for f in fb[idx[hit]]])
    return np.log(db / da)
