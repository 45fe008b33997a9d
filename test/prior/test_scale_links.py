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


def test_a_learned_model_of_a_sift_pair_bridges_the_learned_pairs_scale_to_it() -> None:
    # SIFT (0, 2) and learned (0, 1) share no feature of panorama 0 and no neighbouring ray; a learned model
    # of the SIFT pair (0, 2) shares the learned pair's keypoints there (unit-baseline depths k times the
    # learned pair's) and the SIFT pair's baseline: s_bridge = s_sift, and s_learned = s_bridge * k
    k = 1.7
    rng = np.random.default_rng(5)
    depth = rng.uniform(1.0, 4.0, 20)
    sift = rp.PairEdge(0, 2, _pose(), np.zeros((0, 2), np.int64))
    learned = rp.PairEdge(0, 1, _pose(), np.zeros((0, 2), np.int64))
    bridge = rp.PairEdge(0, 2, _pose(), np.zeros((0, 2), np.int64))
    d_sift = ({i: 2.0 for i in range(20)}, {})  # SIFT features 0..19
    d_learned = ({100 + i: float(d) for i, d in enumerate(depth)}, {})  # learned keypoints 100..119
    d_bridge = ({100 + i: float(k * d) for i, d in enumerate(depth)}, {})
    assert np.isnan(rp.relative_scales([sift, learned], [d_sift, d_learned])[1])  # no bridge: unknown
    scales = rp.relative_scales([sift, learned, bridge], [d_sift, d_learned, d_bridge])
    assert scales[0] == pytest.approx(1.0) and scales[2] == pytest.approx(1.0, rel=1e-6)  # one pair, one baseline
    assert scales[1] == pytest.approx(k, rel=1e-6)  # s_l d_l = s_b d_b
    assert rp.loose_centres(3, [sift, learned], scales[:2]) == []


def test_bridges_are_the_known_sift_pairs_beside_a_learned_edge_that_leaves_a_centre_loose() -> None:
    from panoimager_ros.prior.learned_pairs import bridge_pairs

    nan = np.nan
    rot = rp.PairPose(rp.PairModel.ROTATION, np.eye(3), np.zeros(3), np.zeros(0, bool), 0.1, 0.2, 0, 40)
    none = np.zeros((0, 2), np.int64)
    # SIFT 0-2 and 2-3 known, SIFT 0-4 a rotation, learned 0-1 of unknown scale: panorama 1 is loose
    edges = [rp.PairEdge(0, 2, _pose(), none), rp.PairEdge(2, 3, _pose(), none), rp.PairEdge(0, 4, rot, none),
             rp.PairEdge(0, 1, _pose(), none)]
    learned = [False, False, False, True]
    scales = np.array([1.0, 0.7, nan, nan])
    assert bridge_pairs(5, edges, scales, learned) == [(0, 2)]  # 2-3 does not touch 0; 0-4 has no baseline
    known = np.array([1.0, 0.7, nan, 0.4])  # the learned edge's scale is known: nothing to bridge
    assert bridge_pairs(5, edges, known, learned) == []
    assert bridge_pairs(5, edges, scales, [False] * 4) == []  # a loose SIFT edge: a bridge shares nothing with it
