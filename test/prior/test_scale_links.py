"""Tests of panoimager_ros/prior/scale_links.py and of relative_scales' use of it.

Oracle written here: two edges see the same surface through rays 0.2 deg apart, with unit-baseline
depths k times apart, so their baselines are 1/k times apart (s_a d_a = s_b d_b).
"""

from __future__ import annotations

import numpy as np
import pytest

from panoimager_ros.prior import relpose as rp
from panoimager_ros.prior.scale_links import MIN_NEAR, NEAR_DEG, nearby_log_ratios


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _two_edges_one_surface(k: float, n: int = 40, offset_deg: float = 0.2) -> tuple[np.ndarray, dict, dict]:
    """Bearings of panorama 0: n for edge a (features 0..n-1), n more ``offset_deg`` away for edge b (n..2n-1)."""
    rng = np.random.default_rng(3)
    f_a = _unit(rng.normal(size=(n, 3)))
    side = _unit(np.cross(f_a, [0.0, 0.0, 1.0]))
    f_b = _unit(f_a + np.tan(np.radians(offset_deg)) * side)
    depth = rng.uniform(1.0, 4.0, n)  # a smooth surface: the neighbours see one depth
    d_a = {i: float(d) for i, d in enumerate(depth)}
    d_b = {n + i: float(k * d) for i, d in enumerate(depth)}
    return np.concatenate([f_a, f_b]), d_a, d_b


def test_nearby_log_ratios_pairs_rays_within_the_angle() -> None:
    bearings, d_a, d_b = _two_edges_one_surface(2.0)
    r = nearby_log_ratios(d_a, d_b, bearings)
    assert len(r) == len(d_a) and r == pytest.approx(np.log(2.0))
    far, d_a, d_b = _two_edges_one_surface(2.0, offset_deg=3 * NEAR_DEG)
    assert len(nearby_log_ratios(d_a, d_b, far)) == 0  # no neighbour close enough: no ratio
    d_a[0] = -1.0  # behind a camera: takes no part
    assert len(nearby_log_ratios(d_a, d_b, far, near_deg=5 * NEAR_DEG)) == len(d_a) - 1
    assert len(nearby_log_ratios({}, d_b, far)) == 0


def test_an_edge_sharing_no_feature_gets_its_scale_from_neighbouring_rays() -> None:
    k = 2.5
    bearings, d_a, d_b = _two_edges_one_surface(k)
    edges = [rp.PairEdge(0, 1, _pose(), np.zeros((0, 2), np.int64)), rp.PairEdge(0, 2, _pose(), np.zeros((0, 2), np.int64))]
    depths = [(d_a, {}), (d_b, {})]
    assert np.isnan(rp.relative_scales(edges, depths)[1])  # no common feature index: unknown without bearings
    scales = rp.relative_scales(edges, depths, bearings=[bearings, np.zeros((0, 3)), np.zeros((0, 3))])
    assert scales[0] == pytest.approx(1.0) and scales[1] == pytest.approx(1.0 / k, rel=1e-9)
    assert rp.loose_centres(3, edges, scales) == []  # panorama 2 is now fixed by a known-scale edge
    few = {f: d for f, d in list(d_b.items())[:MIN_NEAR - 1]}
    assert np.isnan(rp.relative_scales(edges, [(d_a, {}), (few, {})], bearings=[bearings] * 3)[1])


def _pose() -> rp.PairPose:
    return rp.PairPose(rp.PairModel.ESSENTIAL, np.eye(3), np.array([1.0, 0.0, 0.0]), np.zeros(0, bool), 0.1, 5.0, 0, 40)
