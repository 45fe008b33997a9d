"""Tests of the registered component (panoimager_ros/prior/registration.py) and of never placing a panorama wrongly."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from panoimager_ros.eval.metrics import ate, rotation_error_deg
from panoimager_ros.geometry.charts import ChartConfig, decompose
from panoimager_ros.geometry.se3 import axis_angle_to_matrix
from panoimager_ros.pipeline.stages import drop_unregistered
from panoimager_ros.prior import registration as rg
from panoimager_ros.prior.classical import ClassicalConfig, ClassicalPrior
from panoimager_ros.prior.failure_report import RegistrationError
from panoimager_ros.prior.relpose import PairEdge, PairModel, PairPose
from panoimager_ros.synthetic.scenes import TrajectoryKind, make_capture

FAST = dict(depth_height=48, num_depth_planes=32)


def _edge(i: int, j: int, r: np.ndarray, inliers: int = 50) -> PairEdge:
    pose = PairPose(PairModel.ROTATION, r, np.zeros(3), np.ones(inliers, bool), 0.1, 0.0, inliers, 0)
    return PairEdge(i, j, pose, np.zeros((inliers, 2), np.int64))


def _true_edges(world_rots: list[np.ndarray]) -> list[PairEdge]:
    n = len(world_rots)  # R_ji = W_j^T W_i
    return [_edge(i, j, world_rots[j].T @ world_rots[i]) for i in range(n) for j in range(i + 1, n)]


def test_loop_filter_drops_the_wrong_pair_and_keeps_the_rest() -> None:
    rots = [axis_angle_to_matrix(v) for v in ([0, 0, 0], [0, 0.5, 0], [0.1, 1.0, 0], [0, -0.7, 0.2])]
    edges = _true_edges(rots)
    bad = next(e for e in edges if (e.i, e.j) == (1, 3))
    bad.pose.R = axis_angle_to_matrix([0, np.radians(148.0), 0]) @ bad.pose.R  # 148 deg off, many inliers
    reg = rg.register(4, edges, 3.0, {})
    assert reg.registered == [0, 1, 2, 3] and not reg.dropped
    assert set(reg.rejected) == {(1, 3)} and "loop" in reg.rejected[(1, 3)]
    assert all(rg.edge_residual_deg(e, reg.rotations) < 1e-6 for e in reg.edges)
    for k in range(4):  # averaged rotations relative to the world frame (panorama 0)
        assert rg.rotation_angle_deg(reg.rotations[k].T @ rots[k]) < 1e-4


def test_several_wrong_pairs_go_weakest_evidence_first() -> None:
    """Like ZInD: three weak general models are wrong, each loop holds one or two of them."""
    rots = [axis_angle_to_matrix([0, 0.4 * k, 0.02 * k]) for k in range(5)]
    edges = [e for e in _true_edges(rots) if (e.i, e.j) not in ((2, 4), (3, 4))]
    for e in edges:
        e.log10_nfa = -20.0
    for (i, j), deg, nfa in (((0, 2), 9.0, -3.0), ((0, 3), 40.0, -1.0), ((1, 3), 90.0, -5.0)):
        e = next(x for x in edges if (x.i, x.j) == (i, j))
        e.pose.R = axis_angle_to_matrix([np.radians(deg), 0, 0]) @ e.pose.R
        e.log10_nfa = nfa
    reg = rg.register(5, edges, 3.0, {})
    assert reg.registered == [0, 1, 2, 3, 4]
    assert set(reg.rejected) == {(0, 2), (0, 3), (1, 3)}
    for k in range(5):
        assert rg.rotation_angle_deg(reg.rotations[k].T @ rots[k]) < 1e-4


def test_largest_component_wins_whichever_panorama_anchors_it() -> None:
    rots = [axis_angle_to_matrix([0, 0.3 * k, 0]) for k in range(5)]
    edges = [e for e in _true_edges(rots) if e.i >= 2 and e.j >= 2] + [_edge(0, 1, rots[1].T @ rots[0], 20)]
    reg = rg.register(5, edges, 3.0, {(0, 2): "only 3 matches (< min_matches 20)"})
    assert reg.registered == [2, 3, 4]
    assert set(reg.dropped) == {0, 1} and "smaller" in reg.dropped[0]
    assert rg.rotation_angle_deg(reg.rotations[2]) < 1e-9  # its lowest index is the world frame


def test_failure_message_names_pairs_and_a_fix() -> None:
    report = {"registered": [0], "panoramas": [{"index": 0, "features": 900}, {"index": 1, "features": 800}],
              "pairs": [{"i": 0, "j": 1, "rejected": "only 4 matches (< min_matches 20)"}]}
    msg = rg.failure_message(report, 2)
    assert "only 1 of 2" in msg and "(0, 1) only 4 matches" in msg and "feature_budget" in msg
    report["pairs"] = [{"i": 0, "j": 1, "rejected": "ambiguous: 3 candidate models with comparable support disagree"}]
    assert "closer together" in rg.failure_message(report, 2)


@pytest.fixture(scope="module")
def with_stranger():
    """3 panoramas of one room plus 1 of an unrelated scene (other texture, upside down)."""
    cap = make_capture(TrajectoryKind.ORBIT, num_panos=3, height=128, seed=0)
    other = make_capture(TrajectoryKind.ORBIT, num_panos=1, height=128, seed=7).panoramas[0]
    other = dataclasses.replace(other, image=np.ascontiguousarray(other.image[::-1]), index=1)
    panos = [cap.panoramas[0], other] + [dataclasses.replace(p, index=k + 2) for k, p in enumerate(cap.panoramas[1:])]
    charts = [c for p in panos for c in decompose(p.image, p.index, ChartConfig(size=96))]
    return panos, charts, ClassicalPrior(ClassicalConfig(**FAST)).estimate(panos, charts)


def test_unrelated_panorama_is_dropped_not_fused(with_stranger) -> None:
    panos, charts, res = with_stranger
    assert res.diagnostics.degenerate is None
    assert res.diagnostics.extra["unregistered"] == [1]
    assert "panorama 1 not registered" in " ".join(res.diagnostics.warnings)
    assert np.isnan(res.pano_world_from_cam[1][:3]).all()  # no placeholder pose
    warnings: list[str] = []
    kept, _, prior = drop_unregistered(panos, charts, res, warnings)
    assert len(kept) == 3 and warnings
    assert prior.pano_triangulated_depth is not None and len(prior.pano_triangulated_depth) == 3
    assert prior.pano_triangulated_depth[1] is res.pano_triangulated_depth[2]
    gt = [p.world_from_cam_gt for p in kept]
    assert not any(np.allclose(m, np.eye(4)) for m in prior.pano_world_from_cam[1:])  # estimated, not identity
    assert rotation_error_deg(prior.pano_world_from_cam, gt).max() < 0.5
    extent = max(np.linalg.norm(a[:3, 3] - b[:3, 3]) for a in gt for b in gt)
    assert ate(prior.pano_world_from_cam, gt).rmse < 0.03 * extent
    rep = res.diagnostics.extra["registration"]
    assert rep["registered"] == [0, 2, 3] and "1" in rep["dropped"]
    assert all(p["rejected"] for p in rep["pairs"] if 1 in (p["i"], p["j"]))


def test_too_few_registered_raises_with_the_report(with_stranger) -> None:
    panos, charts, res = with_stranger
    two = [panos[0], dataclasses.replace(panos[1], index=1)]
    sub = [c for c in charts if c.pano_index in (0, 1)]
    res2 = ClassicalPrior(ClassicalConfig(**FAST)).estimate(two, sub)
    assert res2.diagnostics.degenerate.startswith("no matches")
    with pytest.raises(RegistrationError, match=r"only 1 of 2 .*\(0, 1\)") as exc:
        drop_unregistered(two, sub, res2, [])
    assert exc.value.report["pairs"][0]["rejected"]
