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
    assert set(reg.dropped) == {0, 1}
    assert reg.dropped[0] == ("linked only to panoramas [0, 1], a group smaller than the registered panoramas "
                              "[2, 3, 4]; the two groups share no consistent pair")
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


# ------------------------------------------------------------ loops, components, averaging (oracles here)

def _turn(deg: float, axis: tuple[float, float, float] = (0.0, 0.0, 1.0)) -> np.ndarray:
    return axis_angle_to_matrix(np.radians(deg) * np.asarray(axis, dtype=np.float64))


def test_rotation_angle_of_known_turns() -> None:
    for deg in (0.0, 1e-3, 37.0, 90.0, 179.0, 180.0):
        assert rg.rotation_angle_deg(_turn(deg, (0.6, 0.0, 0.8))) == pytest.approx(deg, abs=1e-5)
    assert rg.rotation_angle_deg(1.0000001 * np.eye(3)) == 0.0  # rounding past the identity: clipped, not nan
    assert rg.rotation_angle_deg(1.0000001 * _turn(180.0)) == 180.0  # and past the half turn


def test_loop_errors_measure_each_full_triplet() -> None:
    rots = [_turn(10.0 * k, (0.0, 1.0, 0.0)) for k in range(4)]
    edges = _true_edges(rots)
    bad = next(e for e in edges if (e.i, e.j) == (0, 2))
    bad.pose.R = _turn(7.0, (1.0, 0.0, 0.0)) @ bad.pose.R  # 7 deg off
    errs = dict(rg.loop_errors([e for e in edges if (e.i, e.j) != (1, 3)]))
    assert set(errs) == {(0, 1, 2), (0, 2, 3)}  # (0, 1, 3) and (1, 2, 3) miss the pair (1, 3)
    assert errs[(0, 1, 2)] == pytest.approx(7.0, abs=1e-6) and errs[(0, 2, 3)] == pytest.approx(7.0, abs=1e-6)
    kept, rejected, loops = rg.loop_filter(edges, 3.0)
    assert set(rejected) == {(0, 2)} and rejected[(0, 2)] == ("loop check: breaks 2 rotation loop(s) by more "
                                                              "than 3 deg and closes 0")
    assert {tuple(lp["panoramas"]): lp["ok"] for lp in loops} == {(0, 1, 2): False, (0, 1, 3): True,
                                                                   (0, 2, 3): False, (1, 2, 3): True}
    assert {tuple(lp["panoramas"]): round(lp["error_deg"], 6) for lp in loops if not lp["ok"]} == {
        (0, 1, 2): 7.0, (0, 2, 3): 7.0}
    assert [(e.i, e.j) for e in kept] == [(0, 1), (0, 3), (1, 2), (1, 3), (2, 3)]


def test_loop_filter_ties_on_evidence_go_to_fewer_inliers() -> None:
    # (0, 1) and (1, 2) both wrong and equally weak: the one with fewer inliers goes first
    rots = [_turn(20.0 * k) for k in range(4)]
    edges = _true_edges(rots)
    for (i, j), inl in (((0, 1), 30), ((1, 2), 40)):
        e = next(x for x in edges if (x.i, x.j) == (i, j))
        e.pose.R = _turn(50.0, (1.0, 0.0, 0.0)) @ e.pose.R
        e.pose.inliers = np.ones(inl, bool)
    _, rejected, _ = rg.loop_filter(edges, 3.0)
    assert list(rejected)[0] == (0, 1)


def test_components_largest_first_then_more_inliers_then_lowest_index() -> None:
    r = np.eye(3)
    edges = [_edge(0, 1, r, 10), _edge(2, 3, r, 50), _edge(4, 5, r, 50), _edge(5, 6, r, 1)]
    assert rg.components(8, edges) == [[4, 5, 6], [2, 3], [0, 1], [7]]
    assert rg.components(4, [_edge(2, 3, r, 5), _edge(0, 1, r, 5)]) == [[0, 1], [2, 3]]  # tie: lowest index
    assert rg.components(3, [_edge(0, 1, r, 5), _edge(1, 2, r, 5)]) == [[0, 1, 2]]  # chains join


def test_average_rotations_outvote_one_wrong_pair() -> None:
    # five panoramas, all pairs; one pair 20 deg off: the robust average stays on the other nine
    rots = [_turn(25.0 * k, (0.2, 1.0, 0.1)) for k in range(5)]
    edges = _true_edges(rots)
    bad = next(e for e in edges if (e.i, e.j) == (1, 3))
    bad.pose.R = _turn(20.0, (1.0, 0.0, 0.0)) @ bad.pose.R
    got = rg.average_rotations([0, 1, 2, 3, 4], edges)
    for k in range(5):
        assert rg.rotation_angle_deg(got[k].T @ rots[k]) < 0.5
    assert rg.edge_residual_deg(bad, got) == pytest.approx(20.0, abs=0.5)
    # two panoramas: the pair itself; a chain (fewer pairs than panoramas): composed along it
    two = rg.average_rotations([3, 5], [_edge(3, 5, rots[2].T @ rots[1])])
    assert rg.rotation_angle_deg(two[3]) < 1e-4 and rg.rotation_angle_deg(two[5].T @ rots[2] @ rots[1].T) < 1e-4
    chain = rg.average_rotations([0, 1, 2], [_edge(1, 2, rots[2].T @ rots[1]), _edge(0, 1, rots[1].T @ rots[0])])
    assert rg.rotation_angle_deg(chain[2].T @ rots[2]) < 1e-4
    # the tree also grows backwards along a pair (i, j) whose j is placed first
    fork = rg.average_rotations([0, 1, 2], [_edge(1, 2, rots[2].T @ rots[1], 90), _edge(0, 2, rots[2].T @ rots[0], 10)])
    assert rg.rotation_angle_deg(fork[1].T @ rots[1]) < 1e-4 and rg.rotation_angle_deg(fork[2].T @ rots[2]) < 1e-4
    back = rg.average_rotations([0, 1], [_edge(0, 1, rots[1].T @ rots[0])])
    assert rg.rotation_angle_deg(back[1].T @ rots[1]) < 1e-4


def test_rotation_averaging_drops_a_pair_no_loop_can_judge() -> None:
    # a square 0-1-2-3-0 (no triplet, so no loop check); pair (0, 3) 30 deg off and weakest: the
    # averaging rejects it, says by how much, and keeps everyone
    rots = [_turn(15.0 * k, (0.0, 1.0, 0.0)) for k in range(4)]
    edges = [e for e in _true_edges(rots) if (e.i, e.j) in ((0, 1), (1, 2), (2, 3), (0, 3))]
    for e in edges:
        e.log10_nfa = -10.0
    bad = next(e for e in edges if (e.i, e.j) == (0, 3))
    bad.pose.R = _turn(30.0, (1.0, 0.0, 0.0)) @ bad.pose.R
    bad.log10_nfa = -2.0
    reg = rg.register(4, edges, 3.0, {})
    assert not reg.loops
    assert reg.registered == [0, 1, 2, 3] and not reg.dropped
    assert "(0, 3)" not in str([(e.i, e.j) for e in reg.edges]) and (0, 3) in reg.rejected
    why = reg.rejected[(0, 3)]
    assert why.startswith("rotation averaging: ") and why.endswith(" deg from the averaged rotations (> 3 deg)")
    assert 3.0 < float(why.split()[2]) < 31.0
    for k in range(4):  # from the three consistent pairs
        assert rg.rotation_angle_deg(reg.rotations[k].T @ rots[k]) < 1e-4


def test_a_lone_panorama_says_why_its_pairs_failed() -> None:
    rots = [_turn(10.0 * k) for k in range(3)]
    edges = [_edge(0, 1, rots[1].T @ rots[0])]
    reg = rg.register(3, edges, 3.0, {(1, 2): "only 4 matches (< min_matches 20)", (0, 1): "unused"})
    assert reg.registered == [0, 1]
    assert reg.dropped[2] == "no consistent pair with any other panorama - (1, 2): only 4 matches (< min_matches 20)"
    assert rg.register(3, edges, 3.0, {}).dropped[2] == "no consistent pair with any other panorama"
    two = rg.register(3, edges, 3.0, {(0, 2): "only 3 matches", (1, 2): "only 4 matches"}).dropped[2]
    assert two == "no consistent pair with any other panorama - (0, 2): only 3 matches; (1, 2): only 4 matches"


def _report(why: list[str], features: list[int] | None = None) -> dict:
    pans = [{"index": k, "features": f} for k, f in enumerate(features or [900] * len(why))]
    return {"registered": [0], "panoramas": pans,
            "pairs": [{"i": 0, "j": k + 1, "rejected": w} for k, w in enumerate(why)]}


AMBIGUOUS = ("the pair models are ambiguous (repetitive texture, or too little overlap for the features): "
             "panoramas taken closer together, or more of them between these")
FEW_MATCHES = ("more features and a looser ratio test: --set prior.classical.feature_budget=8000 "
               "--set prior.classical.ratio_test=0.9, or panoramas taken closer together")
FEW_INLIERS = "a looser inlier threshold: --set prior.classical.inlier_threshold_px=2.5 (or min_inliers lower)"
DISAGREE = ("the pair models disagree: a moving object or a repeated pattern? try "
            "--set prior.classical.loop_tolerance_deg=5, or mask the capture rig (prior.mask.nadir_deg)")
GENERAL = "panoramas with more overlap (closer together), or more of them"


@pytest.mark.parametrize("why, fix", [
    (["only 4 matches (< min_matches 20)"], FEW_MATCHES),
    (["ambiguous: 3 candidate models disagree"], AMBIGUOUS),
    (["not reproduced by guided matching"], AMBIGUOUS),
    (["ambiguous: two models", "only 3 matches", "something else"], AMBIGUOUS),  # 1 of 3 >= 3 // 2
    (["ambiguous: two models", "only 3 matches", "only 2 matches", "only 1 matches"], FEW_MATCHES),  # 1 < 4 // 2
    (["only 3 matches", "only 2 matches"] + ["something else"] * 3, FEW_MATCHES),  # 2 of 5 >= 5 // 2
    (["only 3 matches", "only 2 matches"] + ["something else"] * 4, GENERAL),  # 2 of 6 < 3
    (["37 inliers (< min_inliers 40)"], FEW_INLIERS),
    (["120 matches, 37 inliers (< min_inliers 40)"], FEW_INLIERS),  # matches counted, inliers short
    (["loop check: breaks 2 rotation loop(s)"], DISAGREE),
    (["rotation averaging: 9.0 deg from the averaged rotations"], DISAGREE),
    (["something else"], GENERAL),
])
def test_first_thing_to_try_follows_why_the_pairs_failed(why: list[str], fix: str) -> None:
    assert rg.first_thing_to_try(_report(why)) == fix


def test_first_thing_to_try_names_panoramas_with_few_features_first() -> None:
    report = _report(["only 4 matches (< min_matches 20)"] * 3, features=[900, 99, 100, 12])
    assert rg.first_thing_to_try(report).startswith("check panoramas [1, 3] (few features")
    # half the failed pairs decide: one ambiguous pair of four is not the diagnosis
    mixed = _report(["ambiguous: two models", "only 3 matches", "only 2 matches", "only 1 matches"])
    assert "feature_budget" in rg.first_thing_to_try(mixed)


def test_failure_message_lists_six_pairs_and_counts_the_rest() -> None:
    report = _report([f"only {k} matches (< min_matches 20)" for k in range(8)])
    msg = rg.failure_message(report, 9)
    assert msg.startswith("only 1 of 9 could be registered; failed pairs: (0, 1) only 0 matches")
    assert "(0, 1) only 0 matches (< min_matches 20); (0, 2) only 1 matches" in msg
    assert "(0, 6) only 5 matches" in msg and "(0, 7)" not in msg and " and 2 more." in msg
    assert "more." not in rg.failure_message(_report([f"only {k} matches" for k in range(6)]), 7)
    assert " and 1 more." in rg.failure_message(_report([f"only {k} matches" for k in range(7)]), 8)
    assert "failed pairs: none estimated. First thing to try" in rg.failure_message(_report([]), 2)
    assert rg.failure_message({}, 3).startswith("only 0 of 3 could be registered; failed pairs: none estimated")


def test_first_thing_to_try_on_a_bare_report() -> None:
    assert "more overlap" in rg.first_thing_to_try({})  # nothing known: the general advice
    assert rg.first_thing_to_try({"panoramas": [{"index": 0}, {"index": 1, "features": 500}]}).startswith(
        "check panoramas [0]")  # no feature count: none found


def test_global_rotations_in_panorama_order() -> None:
    rots = [_turn(20.0 * k, (0.3, 1.0, 0.0)) for k in range(4)]
    got = rg.global_rotations(4, _true_edges(rots))
    assert len(got) == 4
    for k in range(4):
        assert rg.rotation_angle_deg(got[k].T @ rots[k]) < 1e-4


def test_registration_report_lists_the_closed_loops_per_pair() -> None:
    from types import SimpleNamespace

    from panoimager_ros.prior.feature_charts import FeatureStats

    rots = [_turn(10.0 * k) for k in range(4)]
    edges = _true_edges(rots)
    bad = next(e for e in edges if (e.i, e.j) == (2, 3))
    bad.pose.R = _turn(40.0, (1.0, 0.0, 0.0)) @ bad.pose.R
    reg = rg.register(5, edges, 3.0, {})  # panorama 4: no pair at all

    class Rec(SimpleNamespace):
        def to_json(self) -> dict:
            return {"i": self.i, "j": self.j, "rejected": reg.rejected.get((self.i, self.j))}

    stats = [FeatureStats(detected=500 + k, kept=5 + k, response_cut=0.1 * k, pixel_angle_deg=0.2 + k,
                          masked_frac=0.01 * k) for k in range(5)]
    st = SimpleNamespace(reg=reg, features=[np.zeros((5 + k, 3)) for k in range(5)], feature_stats=stats,
                         records=[Rec(i=e.i, j=e.j) for e in edges])
    rep = rg.registration_report(st)
    assert rep["registered"] == [0, 1, 2, 3] and rep["world_frame"] == 0
    assert rep["dropped"] == {"4": "no consistent pair with any other panorama"}
    assert rep["panoramas"][2] == {"index": 2, "features": 7, "detected": 502, "response_cut": 0.2,
                                   "pixel_angle_deg": 2.2, "masked_frac": 0.02, "registered": True, "reason": None}
    assert rep["panoramas"][4]["reason"] == "no consistent pair with any other panorama"
    assert not rep["panoramas"][4]["registered"]
    pairs = {(p["i"], p["j"]): p for p in rep["pairs"]}
    assert pairs[(0, 1)]["loops_closed"] == [[0, 1, 2], [0, 1, 3]]  # (0, 2, 3), (1, 2, 3) fail on (2, 3)
    assert pairs[(0, 2)]["loops_closed"] == [[0, 1, 2]]
    assert pairs[(2, 3)]["loops_closed"] == [] and pairs[(2, 3)]["rejected"].startswith("loop check")
    assert rep["loops"] == reg.loops and len(rep["loops"]) == 4
