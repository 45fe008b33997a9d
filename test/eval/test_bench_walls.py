"""eval/bench_walls.py: the wall facets and the pass's baselines against ground truth."""

from __future__ import annotations

import math

import numpy as np
import pytest

from panoimager_ros.eval.bench_walls import baseline_ratios, depth_scale, facet_gt_ratios
from panoimager_ros.geometry.erp import erp_directions
from panoimager_ros.prior.layout_walls import WallFacet, WallFacets, sector_axes


def _box_walls(distance: float) -> WallFacets:
    up = np.array([0.0, -1.0, 0.0])  # the optical frame's -y: an identity pose stands upright
    a1, a2 = sector_axes(up)
    facets = [WallFacet(k, math.cos(k * math.pi / 2) * a1 + math.sin(k * math.pi / 2) * a2, distance, 0.9, 0.3)
              for k in range(4)]
    return WallFacets(up, np.zeros(3), a1, a2, 4, facets)


def test_exact_facets_score_one_and_a_scale_error_shows() -> None:
    walls = _box_walls(2.0)
    pose = np.eye(4)
    dirs = (erp_directions(64, 128).astype(np.float64)).reshape(-1, 3)
    t, met = walls.ray_depth(np.zeros(3), dirs)
    gt = np.where(met, t, 0.0).reshape(64, 128)  # GT = the facets themselves (0: no depth)
    assert facet_gt_ratios(walls, [pose], [gt], 1.0) == {k: 1.0 for k in range(4)}
    assert facet_gt_ratios(walls, [pose], [gt], 1.5) == {k: 1.5 for k in range(4)}
    half = facet_gt_ratios(_box_walls(1.0), [pose], [gt], 1.0)  # walls swept at half their distance
    assert all(v == pytest.approx(0.5, abs=0.02) for v in half.values())


def test_depth_scale_and_baselines() -> None:
    est = [np.ones((8, 16)), 2 * np.ones((8, 16))]
    conf = [np.ones((8, 16)), np.zeros((8, 16))]  # the second map is not confident: not counted
    assert depth_scale(est, conf, [3 * e for e in est]) == pytest.approx(3.0)
    a, b, c = np.eye(4), np.eye(4), np.eye(4)
    b[:3, 3] = [0.1, 0, 0]
    c[:3, 3] = [0.0, 0.2, 0]
    gt = [a, b, c]
    est_poses = [a.copy(), b.copy(), c.copy()]
    est_poses[1][:3, 3] = [0.2, 0, 0]  # twice its GT distance from panorama 0
    r = baseline_ratios(est_poses, gt, 1.0)
    assert r["0-1"] == pytest.approx(2.0) and r["0-2"] == pytest.approx(1.0)
