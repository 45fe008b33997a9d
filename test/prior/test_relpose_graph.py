"""Tests of the pose graph of panoimager_ros/prior/relpose.py: edge depths, relative scales, centres.

Oracles written here: metric depth = scale * unit-baseline depth, equal for a feature both edges
see; a weighted least-squares mean of conflicting centre constraints; bearings of known points.
"""

from __future__ import annotations

import numpy as np
import pytest

from panoimager_ros.geometry.se3 import axis_angle_to_matrix
from panoimager_ros.prior import relpose as rp


def _pose(model: rp.PairModel, r: np.ndarray, t: np.ndarray, inliers: int) -> rp.PairPose:
    return rp.PairPose(model, r, t, np.ones(inliers, bool), 0.1, 5.0, 0, inliers)


def _edge(i: int, j: int, model: rp.PairModel = rp.PairModel.ESSENTIAL, inliers: int = 10,
          t: np.ndarray | None = None) -> rp.PairEdge:
    t = np.array([1.0, 0.0, 0.0]) if t is None else t
    return rp.PairEdge(i, j, _pose(model, np.eye(3), t, inliers), np.zeros((inliers, 2), np.int64))


def test_relative_scale_makes_shared_depths_equal() -> None:
    # edge a (0, 1) and edge b (0, 2) see features 0-4 of panorama 0; b's unit-baseline depths are
    # k times a's, so b's baseline is 1/k of a's (s_a d_a = s_b d_b). Depths under one baseline count
    # as well as any; a feature behind a camera (depth <= 0) or seen by one edge only does not.
    k = 2.5
    d_a = {f: 0.3 + 0.1 * f for f in range(5)}
    d_b = {f: k * d for f, d in d_a.items()}
    d_a.update({5: -0.4, 6: 0.8, 7: 0.5})  # 5: behind in a; 6: only in a; 7: behind in b
    d_b.update({5: 3.0, 7: -1.0, 8: 0.9})
    edges = [_edge(0, 1), _edge(0, 2), _edge(1, 2, rp.PairModel.ROTATION), _edge(3, 4)]
    depths = [(d_a, {}), (d_b, {}), ({}, {}), ({0: 1.0}, {0: 1.0})]
    scales = rp.relative_scales(edges, depths)
    assert scales[0] == pytest.approx(1.0)  # the first essential edge sets the unit
    assert scales[1] == pytest.approx(1.0 / k, rel=1e-9)
    assert np.isnan(scales[2])  # a rotation edge has no baseline
    assert np.isnan(scales[3])  # shares no panorama with the others: unknown, not 1
    fewer: list[tuple[dict, dict]] = [({f: d for f, d in d_a.items() if f != 4}, {}), ({f: d for f, d in d_b.items() if f != 4}, {})]
    assert np.isnan(rp.relative_scales(edges[:2], fewer)[1])  # 4 shared features < min_common 5
    assert np.isnan(rp.relative_scales([_edge(0, 1, rp.PairModel.ROTATION)], [({}, {})])).all()


def test_connected_to_first_follows_chains_in_any_order() -> None:
    seen = rp.connected_to_first(5, [(3, 4), (2, 3), (1, 2), (0, 1)])  # needs one pass per link
    assert seen.dtype == bool and seen.tolist() == [True] * 5
    assert rp.connected_to_first(4, [(2, 3)]).tolist() == [True, False, False, False]
    assert rp.connected_to_first(3, []).tolist() == [True, False, False]


def test_edge_depths_follow_the_matches() -> None:
    # matches pair feature a of panorama i with feature b of j, in any order: depths by feature index
    rng = np.random.default_rng(0)
    x = rng.uniform(-2, 2, (30, 3)) + np.array([0.0, 0.0, 4.0])
    c_j = np.array([0.6, 0.0, 0.0])
    r_wj = axis_angle_to_matrix(np.array([0.0, 0.3, 0.0]))
    perm_i, perm_j = rng.permutation(30), rng.permutation(30)
    f_i = np.empty((30, 3))
    f_j = np.empty((30, 3))
    f_i[perm_i] = x / np.linalg.norm(x, axis=1, keepdims=True)
    loc = (x - c_j) @ r_wj
    f_j[perm_j] = loc / np.linalg.norm(loc, axis=1, keepdims=True)
    r, t = r_wj.T, -r_wj.T @ c_j  # cam_j_from_cam_i
    pose = _pose(rp.PairModel.ESSENTIAL, r, t / np.linalg.norm(t), 30)
    pose.inliers[:5] = False
    e = rp.PairEdge(0, 1, pose, np.stack([perm_i, perm_j], axis=1))
    d_i, d_j = rp.edge_depths(e, f_i, f_j)
    assert set(d_i) == set(perm_i[5:].tolist()) and set(d_j) == set(perm_j[5:].tolist())
    for n in range(5, 30):
        assert d_i[int(perm_i[n])] == pytest.approx(np.linalg.norm(x[n]) / 0.6, rel=1e-9)
        assert d_j[int(perm_j[n])] == pytest.approx(np.linalg.norm(x[n] - c_j) / 0.6, rel=1e-9)


def test_centres_from_directions_alone_and_weighted_by_inliers() -> None:
    # one known scale (edge 0-1), the others unknown: the triangle follows from the directions
    c = np.array([[0.0, 0, 0], [1.0, 0.2, 0.1], [0.3, -0.1, 0.9]])
    rots = [axis_angle_to_matrix(np.array(v)) for v in ([0.0, 0, 0], [0, 0.4, 0], [0.1, -0.3, 0])]
    edges = []
    for i, j in ((0, 1), (0, 2), (1, 2)):
        t = rots[j].T @ (c[i] - c[j])  # c_i - c_j = W_j t
        edges.append(_edge(i, j, t=t / np.linalg.norm(t)))
    got = rp.global_centres(3, edges, rots, np.array([np.linalg.norm(c[0] - c[1]), np.nan, np.nan]))
    np.testing.assert_allclose(got, c, atol=1e-9)
    # two known-scale edges disagree on c_1: least squares weighs each by its inlier count
    a, b = np.array([-1.0, 0, 0]), np.array([0.0, -1.0, 0])  # c_0 - c_1 by each edge
    two = [_edge(0, 1, inliers=1, t=a), _edge(0, 1, inliers=4, t=b)]
    got = rp.global_centres(2, two, [np.eye(3), np.eye(3)], np.ones(2))
    np.testing.assert_allclose(got[1], -(1 * a + 4 * b) / 5, atol=1e-12)


def test_a_centre_reached_by_one_direction_alone_is_loose() -> None:
    """ZInD without pano_5 at full resolution: the kitchen's only link is a learned pair whose scale no shared
    feature fixes; its direction fixes a line, and the solve put the centre on the wrong side of its partner."""
    nan = np.nan
    chain = [_edge(0, 1), _edge(1, 2)]  # 0-1 known scale, 1-2 a direction only
    assert rp.loose_centres(3, chain, np.array([1.0, nan])) == [2]
    assert rp.loose_centres(3, chain, np.array([1.0, 0.5])) == []  # known scale fixes it
    assert rp.loose_centres(3, [_edge(0, 1), _edge(1, 2, rp.PairModel.ROTATION)], np.array([1.0, nan])) == []
    triangle = [*chain, _edge(0, 2)]  # two directions from two fixed panoramas cross at a point
    assert rp.loose_centres(3, triangle, np.array([1.0, nan, nan])) == []
    assert rp.loose_centres(4, [_edge(0, 1), _edge(2, 3)], np.array([1.0, 1.0])) == [2, 3]  # not reached at all
    # the chain's loose centre: on its line, at the median known baseline (here 2) from its partner, on the
    # side the pair's translation gives (c_1 - c_2 = s W_2 t); a line alone would leave it at c_0's foot
    c = rp.global_centres(3, [_edge(0, 1, t=np.array([0.0, 1.0, 0.0])), _edge(1, 2, t=np.array([1.0, 0.0, 0.0]))],
                          [np.eye(3)] * 3, np.array([2.0, nan]))
    np.testing.assert_allclose(c[1], [0.0, -2.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(c[2], c[1] - [2.0, 0.0, 0.0], atol=1e-9)
    # a centre that two directions fix takes no guess: the triangle's centres are where the lines cross
    tri = [_edge(0, 1, t=np.array([0.0, 1.0, 0.0])), _edge(1, 2, t=np.array([1.0, 0.0, 0.0])),
           _edge(0, 2, t=np.array([1.0, 1.0, 0.0]) / np.sqrt(2.0))]
    c = rp.global_centres(3, tri, [np.eye(3)] * 3, np.array([5.0, nan, nan]))
    np.testing.assert_allclose(c[2], [-5.0, -5.0, 0.0], atol=1e-9)  # not 5 (the median) from c_1
