"""prior/pairs.py: the a-contrario significance of a pair model."""

from __future__ import annotations

import math

import pytest

from panoimager_ros.prior.pairs import log10_nfa


def _exact(n: int, k: int, sample: int, p: float, hypotheses: int) -> float:
    m, j = n - sample, k - sample
    tail = sum(math.comb(m, x) * p ** x * (1 - p) ** (m - x) for x in range(j, m + 1))
    return math.log10(hypotheses) + math.log10(tail)


@pytest.mark.parametrize("rotation", [False, True])
def test_matches_the_exact_binomial_tail_on_small_counts(rotation: bool) -> None:
    thr = math.radians(0.5)
    p = (1 - math.cos(thr)) / 2 if rotation else math.sin(thr)
    for n, k in ((40, 12), (120, 30), (300, 9)):
        assert log10_nfa(n, k, 5, thr, 1000, rotation) == pytest.approx(_exact(n, k, 5, p, 1000), abs=1e-9)


def test_thousands_of_matches_do_not_overflow() -> None:
    """A rotation scan at 1024x512 gives thousands of matches; comb() * p**x overflowed a float there."""
    thr = math.radians(0.5)
    strong = log10_nfa(6000, 3000, 5, thr, 200_000, rotation=False)
    weak = log10_nfa(6000, 120, 5, thr, 200_000, rotation=False)  # about the chance count (m p = 52)
    assert math.isfinite(strong) and strong < -1000  # overwhelmingly significant
    assert weak < log10_nfa(6000, 60, 5, thr, 200_000, rotation=False)  # more inliers, less likely by chance
    assert log10_nfa(6000, 60, 5, thr, 200_000, rotation=False) > 0  # at the chance level: not significant
    assert log10_nfa(6000, 5, 5, thr, 200_000, rotation=False) == math.inf  # no inlier beyond the sample


# ------------------------------------------------------------ candidate models of a pair

def _level_features(seed: int = 0) -> tuple:
    """Features of a level pair (400 room points, distinct descriptors) and the true cam_j_from_cam_i (R, t)."""
    import numpy as np

    from panoimager_ros.geometry.se3 import make_pose
    from panoimager_ros.prior.features import Detector, PanoFeatures
    from panoimager_ros.prior.upright import yaw_matrix

    rng = np.random.default_rng(seed)
    d = rng.normal(size=(400, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    half = np.array([3.0, 1.5, 2.5])
    x = d * np.min(half / np.maximum(np.abs(d), 1e-9), axis=1, keepdims=True)  # points on a 6 x 3 x 5 box
    world_from_j = make_pose(yaw_matrix(0.6), np.array([0.8, 0.0, 0.3]))
    f_i = x / np.linalg.norm(x, axis=1, keepdims=True)
    local = (x - world_from_j[:3, 3]) @ world_from_j[:3, :3]
    f_j = local / np.linalg.norm(local, axis=1, keepdims=True)
    desc = rng.normal(size=(400, 32)).astype(np.float32)
    a = PanoFeatures(f_i, desc, np.zeros(400, np.int64), Detector.SIFT, np.radians(0.2))
    b = PanoFeatures(f_j, desc + 0.05 * rng.normal(size=desc.shape).astype(np.float32), np.zeros(400, np.int64),
                     Detector.SIFT, np.radians(0.2))
    j_from_i = np.linalg.inv(world_from_j)
    return a, b, j_from_i[:3, :3], j_from_i[:3, 3]


def _candidate(r, t, first_inliers: int, n: int, runs: int = 2):
    import numpy as np

    from panoimager_ros.prior import relpose as rp
    from panoimager_ros.prior.pairs import _Candidate

    inl = np.zeros(n, bool)
    inl[:first_inliers] = True
    pose = rp.PairPose(rp.PairModel.ESSENTIAL, r, t / np.linalg.norm(t), inl, 0.1, 5.0, 0, first_inliers, True)
    return _Candidate(pose, np.stack([np.arange(n), np.arange(n)], 1), first_inliers, -20.0, True, r, runs)


def test_the_candidate_with_the_most_guided_support_is_kept(monkeypatch: pytest.MonkeyPatch) -> None:
    """A decoy with more descriptor inliers, 3 deg off in yaw, loses to the true model that guided
    matching supports; a rival under candidate_min_ratio of the best does not take part."""
    import numpy as np

    from panoimager_ros.geometry.se3 import rotation_error_deg
    from panoimager_ros.prior import pairs
    from panoimager_ros.prior.classical_config import ClassicalConfig
    from panoimager_ros.prior.upright import yaw_matrix

    a, b, r, t = _level_features()
    decoy_r = yaw_matrix(np.radians(3.0)) @ r
    cfg = ClassicalConfig(pair_candidates=2)
    for true_first, want_true in ((36, True), (20, False)):  # 36 >= 0.8 * 40 takes part; 20 does not
        cands = [_candidate(decoy_r, t, 40, 400), _candidate(r, t, true_first, 400)]
        monkeypatch.setattr(pairs, "_candidates", lambda *args, c=cands, **kw: c)
        edge, rec = pairs.estimate_one(a, b, 0, 1, cfg)
        assert edge is not None and rec.candidates == (2 if want_true else 1)
        if want_true:
            assert rotation_error_deg(edge.pose.R, r) < 0.3 and rec.first_inliers == true_first
            assert rec.inliers > 0.9 * 400


def test_candidate_runs_share_the_hypothesis_budget_and_are_distinct(monkeypatch: pytest.MonkeyPatch) -> None:
    import numpy as np

    from panoimager_ros.prior import pairs
    from panoimager_ros.prior.classical_config import ClassicalConfig
    from panoimager_ros.prior.features import match_features

    a, b, _, _ = _level_features(1)
    m = match_features(a, b)
    seen: list[tuple[int, int]] = []
    real_fit = pairs._fit

    def spy(fa, fb, mm, p, hint=None):
        seen.append((p.seed, p.iterations))
        return real_fit(fa, fb, mm, p, hint)

    monkeypatch.setattr(pairs, "_fit", spy)
    cfg = ClassicalConfig(pair_candidates=4, ransac_iterations=8000, seed=3)
    p = cfg.ransac(a.pixel_angle_rad)
    cands = pairs._candidates(a, b, m, p, cfg, 1)
    assert sorted({s for s, _ in seen}) == [3 + pairs.SEED_STRIDE * k for k in range(4)]
    assert all(cap == 2000 for _, cap in seen)  # 4 runs x 2000 = the pair's 8000
    assert [c.first_inliers for c in cands] == sorted((c.first_inliers for c in cands), reverse=True)
    assert all(not np.array_equal(x.pose.inliers, y.pose.inliers) for k, x in enumerate(cands) for y in cands[k + 1:])
    seen.clear()
    one = pairs._candidates(a, b, m, ClassicalConfig(pair_candidates=1, ransac_iterations=8000, seed=3).ransac(
        a.pixel_angle_rad), ClassicalConfig(pair_candidates=1, ransac_iterations=8000, seed=3), 1)
    assert len(one) == 1 and seen[0] == (3, 8000)  # one candidate: the single run, with the whole budget


@pytest.mark.parametrize(("decoy_deg", "ambiguous"), [(10.0, True), (2.0, False)])
def test_candidates_that_disagree_make_the_pair_ambiguous(monkeypatch: pytest.MonkeyPatch, decoy_deg: float,
                                                          ambiguous: bool) -> None:
    """Two models of comparable support 10 deg apart: neither is trusted; 2 deg apart (< loop_tolerance_deg): kept."""
    import numpy as np

    from panoimager_ros.prior import pairs
    from panoimager_ros.prior.classical_config import ClassicalConfig
    from panoimager_ros.prior.upright import yaw_matrix

    a, b, r, t = _level_features()
    cands = [_candidate(r, t, 40, 400), _candidate(yaw_matrix(np.radians(decoy_deg)) @ r, t, 38, 400)]
    monkeypatch.setattr(pairs, "_candidates", lambda *args, **kw: cands)
    monkeypatch.setattr(pairs, "_guided", lambda fa, fb, c, p, ratio: c)  # support = the descriptor inliers
    edge, rec = pairs.estimate_one(a, b, 0, 1, ClassicalConfig(pair_candidates=2))
    assert rec.candidate_spread_deg == pytest.approx(decoy_deg, abs=1e-6)
    assert (edge is None) is ambiguous
    assert (rec.rejected or "").startswith("ambiguous") is ambiguous


def test_a_model_no_second_run_reproduces_is_not_used(monkeypatch: pytest.MonkeyPatch) -> None:
    """Each of 3 runs found another model (chance agreement at the significance edge): no model is trusted."""
    import numpy as np

    from panoimager_ros.prior import pairs
    from panoimager_ros.prior.classical_config import ClassicalConfig
    from panoimager_ros.prior.upright import yaw_matrix

    a, b, r, t = _level_features()
    cands = [_candidate(yaw_matrix(np.radians(d)) @ r, t, k, 400, runs=1) for d, k in ((0, 40), (20, 30), (50, 25))]
    monkeypatch.setattr(pairs, "_candidates", lambda *args, **kw: cands)
    edge, rec = pairs.estimate_one(a, b, 0, 1, ClassicalConfig(pair_candidates=3))
    assert edge is None and (rec.rejected or "").startswith("not reproduced") and rec.candidate_runs_agree == 1
    cands[1] = _candidate(yaw_matrix(np.radians(1.0)) @ r, t, 30, 400, runs=1)  # a second run agrees to 1 deg
    edge, rec = pairs.estimate_one(a, b, 0, 1, ClassicalConfig(pair_candidates=3))
    assert edge is not None and rec.candidate_runs_agree == 2


def test_a_later_run_with_more_first_inliers_stands_for_its_model(monkeypatch: pytest.MonkeyPatch) -> None:
    """Issue 28's crash: run 2 finds run 1's model again with more descriptor inliers while another model
    (the same PairModel, so the dataclass ``__eq__`` compared its arrays) comes first in the list."""
    import numpy as np

    from panoimager_ros.prior import pairs
    from panoimager_ros.prior.classical_config import ClassicalConfig
    from panoimager_ros.prior.upright import yaw_matrix

    a, b, r, t = _level_features()
    other = yaw_matrix(np.radians(25.0)) @ r
    script = [_candidate(other, t, 30, 400, runs=1), _candidate(r, t, 25, 400, runs=1),
              _candidate(yaw_matrix(np.radians(0.05)) @ r, t, 35, 400, runs=1), _candidate(r, t, 28, 400, runs=1)]
    calls = iter(script)
    monkeypatch.setattr(pairs, "_first_model", lambda *args, **kw: next(calls))
    cfg = ClassicalConfig(pair_candidates=4)
    cands = pairs._candidates(a, b, np.zeros((400, 2), np.int64), cfg.ransac(a.pixel_angle_rad), cfg, 1)
    assert [c.first_inliers for c in cands] == [35, 30]  # most descriptor inliers first
    assert cands[0].pose is script[2].pose and cands[0].runs == 3  # runs 1, 2 and 3 found it; run 2 had the most
    assert cands[1].pose is script[0].pose and cands[1].runs == 1


def _two_model_features(seed: int, n_decoy: int, n_outliers: int, noise_deg: float) -> tuple:
    """Matches of a level pair: 150 true, ``n_decoy`` of a second motion (35 deg more yaw, another baseline:
    repeated structure), ``n_outliers`` random, bearings jittered by ``noise_deg``; and the two cam_j_from_cam_i R."""
    import numpy as np

    from panoimager_ros.geometry.se3 import make_pose
    from panoimager_ros.prior.features import Detector, PanoFeatures
    from panoimager_ros.prior.upright import yaw_matrix

    rng = np.random.default_rng(seed)

    def unit(v):
        return v / np.linalg.norm(v, axis=-1, keepdims=True)

    def seen(n: int, world_from_j: np.ndarray) -> tuple:
        x = unit(rng.normal(size=(n, 3)))
        half = np.array([3.0, 1.5, 2.5])
        x = x * np.min(half / np.maximum(np.abs(x), 1e-9), axis=1, keepdims=True)  # a 6 x 3 x 5 box
        f_j = (x - world_from_j[:3, 3]) @ world_from_j[:3, :3]
        return tuple(unit(f + np.radians(noise_deg) * rng.normal(size=f.shape)) for f in (x, f_j))

    true = make_pose(yaw_matrix(0.6), np.array([0.8, 0.0, 0.3]))
    decoy = make_pose(yaw_matrix(0.6 + np.radians(35.0)), np.array([-0.5, 0.0, 0.6]))
    parts = [seen(150, true), seen(n_decoy, decoy), tuple(unit(rng.normal(size=(2, n_outliers, 3))))]
    f_i, f_j = (np.concatenate([p[k] for p in parts]) for k in (0, 1))
    n = len(f_i)

    def feats(f: np.ndarray) -> PanoFeatures:
        return PanoFeatures(f, np.zeros((n, 8), np.float32), np.zeros(n, np.int64), Detector.SIFT, np.radians(0.2))

    return feats(f_i), feats(f_j), np.stack([np.arange(n)] * 2, 1), true[:3, :3].T, decoy[:3, :3].T


@pytest.mark.parametrize(("seed", "n_decoy", "n_outliers", "noise_deg"),
                         [(6, 120, 200, 0.15), (1, 120, 200, 0.15)])
def test_candidates_of_real_runs_on_two_motions_with_noise_and_outliers(
        monkeypatch: pytest.MonkeyPatch, seed: int, n_decoy: int, n_outliers: int, noise_deg: float) -> None:
    """Real RANSAC runs (no stub) on two motions: every run is counted once, each candidate has the most
    descriptor inliers of the runs that found its model, a later run with more of them stands for its model
    (in case 6 while the decoy's candidate comes first in the list: issue 28's crash), and the true motion
    comes first although a decoy run came first in both cases."""
    from panoimager_ros.geometry.se3 import rotation_error_deg
    from panoimager_ros.prior import pairs
    from panoimager_ros.prior.classical_config import ClassicalConfig

    a, b, m, r_true, r_decoy = _two_model_features(seed, n_decoy, n_outliers, noise_deg)
    runs: list = []
    real = pairs._first_model
    monkeypatch.setattr(pairs, "_first_model", lambda *args, **kw: runs.append(real(*args, **kw)) or runs[-1])
    cfg = ClassicalConfig(pair_candidates=8, ransac_iterations=800, seed=seed)
    p = cfg.ransac(a.pixel_angle_rad)
    cands = pairs._candidates(a, b, m, p, cfg, 1)
    assert len(runs) == 8 and sum(c.runs for c in cands) == 8
    assert [c.first_inliers for c in cands] == sorted((c.first_inliers for c in cands), reverse=True)
    assert rotation_error_deg(cands[0].pose.R, r_true) < 0.5  # 150 true matches beat the decoy's n_decoy
    assert any(rotation_error_deg(r.pose.R, r_decoy) < 1.0 for r in runs)  # the decoy was found: two models
    for c in cands:
        assert any(c.pose is r.pose for r in runs)
        same = [r for r in runs if pairs._same_model(r.pose, c.pose, p.threshold_deg)]
        assert c.first_inliers == max(r.first_inliers for r in same)
    # a later run replaced an earlier fit of its model (the branch of issue 28)
    assert any(c.pose is not next(r for r in runs if pairs._same_model(r.pose, c.pose, p.threshold_deg)).pose
               for c in cands)


def _scripted_runs(monkeypatch: pytest.MonkeyPatch, script: list) -> list[tuple[int, int]]:
    """``pairs._first_model`` returns the scripted candidates run by run; returns the (seed, cap) of each run."""
    from panoimager_ros.prior import pairs

    calls: list[tuple[int, int]] = []

    def first_model(fa, fb, m, p, cfg, num_pairs):
        calls.append((p.seed, p.iterations))
        return script[len(calls) - 1]

    monkeypatch.setattr(pairs, "_first_model", first_model)
    return calls


def _model(kind: str, yaw_deg: float, first_inliers: int, n: int = 400, offset: int = 0):
    """A scripted candidate: an essential or rotation model at ``yaw_deg``, its inliers from ``offset`` on."""
    import numpy as np

    from panoimager_ros.prior import relpose as rp
    from panoimager_ros.prior.pairs import _Candidate
    from panoimager_ros.prior.upright import yaw_matrix

    r = yaw_matrix(np.radians(yaw_deg))
    inl = np.zeros(n, bool)
    inl[offset:offset + first_inliers] = True
    model = rp.PairModel.ROTATION if kind == "rotation" else rp.PairModel.ESSENTIAL
    t = np.zeros(3) if kind == "rotation" else np.array([1.0, 0.0, 0.0])
    pose = rp.PairPose(model, r, t, inl, 0.1, 5.0, first_inliers, first_inliers, True)
    return _Candidate(pose, np.stack([np.arange(n), np.arange(n)], 1), first_inliers, -20.0, True, r)


def test_candidates_merge_runs_of_one_model_and_sort_by_support(monkeypatch: pytest.MonkeyPatch) -> None:
    """Five runs find three models (one twice with more support the second time, one twice with less):
    each model is one candidate counting its runs, the better-supported fit stands for it, most support first."""
    import numpy as np

    from panoimager_ros.prior import pairs
    from panoimager_ros.prior.classical_config import ClassicalConfig

    a_first, b, a_better, b_worse, c = (_model("essential", 0.0, 30), _model("essential", 10.0, 50, offset=100),
                                        _model("essential", 0.01, 35, offset=3), _model("essential", 10.01, 45, offset=90),
                                        _model("rotation", 20.0, 40, offset=200))
    calls = _scripted_runs(monkeypatch, [a_first, b, a_better, b_worse, c])
    cfg = ClassicalConfig(pair_candidates=5, ransac_iterations=1000, seed=11)
    p = cfg.ransac(np.radians(0.2))
    out = pairs._candidates(None, None, np.zeros((400, 2), np.int64), p, cfg, 1)
    assert calls == [(11 + pairs.SEED_STRIDE * r, 200) for r in range(5)]
    assert [(o.first_inliers, o.runs) for o in out] == [(50, 2), (40, 1), (35, 2)]
    assert out[0].pose is b.pose and out[1].pose is c.pose and out[2].pose is a_better.pose
    assert not np.array_equal(out[2].first_R, a_first.first_R)  # the better fit's own first model


def test_candidates_keep_the_run_order_on_ties_and_one_run_without_guiding(monkeypatch: pytest.MonkeyPatch) -> None:
    import numpy as np

    from panoimager_ros.prior import pairs
    from panoimager_ros.prior.classical_config import ClassicalConfig

    x, y = _model("essential", 0.0, 40), _model("essential", 15.0, 40, offset=50)
    _scripted_runs(monkeypatch, [x, y])
    cfg = ClassicalConfig(pair_candidates=2, ransac_iterations=1000)
    out = pairs._candidates(None, None, np.zeros((400, 2), np.int64), cfg.ransac(np.radians(0.2)), cfg, 1)
    assert [o.pose for o in out] == [x.pose, y.pose]
    calls = _scripted_runs(monkeypatch, [x, y])
    cfg = ClassicalConfig(pair_candidates=2, ransac_iterations=1000, guided_matching=False)
    out = pairs._candidates(None, None, np.zeros((400, 2), np.int64), cfg.ransac(np.radians(0.2)), cfg, 1)
    assert len(calls) == 1 and calls[0][1] == 1000 and [o.pose for o in out] == [x.pose]


def test_same_model_is_the_model_kind_rotation_and_direction_to_the_threshold() -> None:
    import numpy as np

    from panoimager_ros.prior import relpose as rp
    from panoimager_ros.prior.pairs import _same_model

    base = _model("essential", 0.0, 30).pose
    assert _same_model(base, _model("essential", 50.0, 30).pose, 0.5)  # the same inliers: one model
    assert _same_model(base, _model("essential", 0.4, 30, offset=1).pose, 0.5)
    assert not _same_model(base, _model("essential", 0.6, 30, offset=1).pose, 0.5)
    assert not _same_model(base, _model("rotation", 0.0, 30, offset=1).pose, 0.5)
    for deg, same in ((1.4, True), (1.6, False)):  # translation direction: to 3 x the threshold
        t = np.array([np.cos(np.radians(deg)), np.sin(np.radians(deg)), 0.0])
        other = rp.PairPose(rp.PairModel.ESSENTIAL, base.R, t, np.roll(base.inliers, 1), 0.1, 5.0, 0, 30, True)
        assert _same_model(base, other, 0.5) is same
    rot = _model("rotation", 0.0, 30).pose
    assert _same_model(rot, _model("rotation", 0.4, 30, offset=1).pose, 0.5)  # no translation to compare


# ------------------------------------------------------------ one pair, end to end (no stub)
def _expected_nfa(a, b, cfg, first_inliers: int, sample: int, num_pairs: int) -> float:
    """The significance estimate_one must record, from the public log10_nfa and the config alone."""
    import numpy as np

    from panoimager_ros.prior.features import match_features

    n = len(match_features(a, b, cfg.ratio_test, cfg.mutual_check))
    thr = np.radians(cfg.ransac(max(a.pixel_angle_rad, b.pixel_angle_rad)).threshold_deg)
    return log10_nfa(n, first_inliers, sample, thr, cfg.ransac_iterations * 3 * num_pairs, False)


def test_estimate_one_recovers_a_level_pair_and_records_it() -> None:
    import numpy as np

    from panoimager_ros.geometry.se3 import rotation_error_deg
    from panoimager_ros.prior import relpose as rp
    from panoimager_ros.prior.classical_config import ClassicalConfig
    from panoimager_ros.prior.features import match_features
    from panoimager_ros.prior.pairs import estimate_one

    a, b, r, t = _level_features()
    cfg = ClassicalConfig(ransac_iterations=2000)
    edge, rec = estimate_one(a, b, 2, 5, cfg, num_pairs=3)
    assert edge is not None and rec.rejected is None and (edge.i, edge.j, rec.i, rec.j) == (2, 5, 2, 5)
    assert rotation_error_deg(edge.pose.R, r) < 0.3 and float(rp.angle_deg(edge.pose.t, t / np.linalg.norm(t))) < 2.0
    assert edge.pose.model is rp.PairModel.ESSENTIAL and edge.pose.upright and rec.upright and rec.model == "essential"
    assert rec.inliers == int(edge.pose.inliers.sum()) > 0.9 * 400 and rec.matches == len(edge.matches)
    assert len(match_features(a, b)) <= rec.matches  # guided matching keeps at least the descriptor matches
    assert rec.residual_deg == edge.pose.residual_deg and rec.parallax_deg == edge.pose.parallax_deg > 1.0
    assert rec.threshold_deg == cfg.ransac(a.pixel_angle_rad).threshold_deg
    assert rec.log10_nfa == edge.log10_nfa == pytest.approx(_expected_nfa(a, b, cfg, rec.first_inliers, 5, 3))
    assert rec.log10_nfa < cfg.max_log10_nfa and rec.first_inliers > 0.8 * 400
    assert rec.candidates >= 1 and rec.candidate_runs_agree >= 2 and rec.candidate_spread_deg <= cfg.loop_tolerance_deg


def test_estimate_one_says_why_a_pair_is_not_used() -> None:
    from panoimager_ros.prior.classical_config import ClassicalConfig
    from panoimager_ros.prior.features import match_features
    from panoimager_ros.prior.pairs import estimate_one

    a, b, _, _ = _level_features()
    n = len(match_features(a, b))
    edge, rec = estimate_one(a, b, 0, 1, ClassicalConfig(min_matches=n + 1))
    assert edge is None and rec.rejected == f"only {n} matches (< min_matches {n + 1})" and rec.matches == n
    assert (rec.inliers, rec.model, rec.log10_nfa) == (0, None, None)
    cfg = ClassicalConfig(ransac_iterations=2000, max_log10_nfa=-1e6)
    edge, rec = estimate_one(a, b, 0, 1, cfg)
    assert edge is None and rec.inliers == rec.first_inliers and rec.model == "essential"
    assert rec.rejected == (f"not significant: {rec.inliers} essential inliers of {n} matches could be chance "
                            f"(log10 NFA {rec.log10_nfa:.1f} > max_log10_nfa -1e+06)")
    edge, rec = estimate_one(a, b, 0, 1, ClassicalConfig(ransac_iterations=2000, min_inliers=n + 1))
    assert edge is None and 0.8 * n < rec.inliers <= n and rec.model == "essential" and rec.upright is False
    assert rec.rejected == f"only {rec.inliers} essential inliers of {rec.matches} matches (< min_inliers {n + 1})"


def test_first_model_tries_the_upright_model_first_and_falls_back_to_the_general_one() -> None:
    import numpy as np

    from panoimager_ros.prior.classical_config import ClassicalConfig
    from panoimager_ros.prior.features import match_features
    from panoimager_ros.prior.pairs import _first_model

    a, b, _, _ = _level_features()
    m = match_features(a, b)
    cfg = ClassicalConfig(ransac_iterations=2000)
    c = _first_model(a, b, m, cfg.ransac(a.pixel_angle_rad), cfg, 2)
    assert c.pose.upright and not c.general_done and c.matches is m and np.array_equal(c.first_R, c.pose.R)
    assert c.first_inliers == int(c.pose.inliers.sum()) and c.log10_nfa == pytest.approx(
        _expected_nfa(a, b, cfg, c.first_inliers, 5, 2))
    strict = ClassicalConfig(ransac_iterations=2000, min_inliers=len(m) + 1)  # the upright fit is "too weak"
    c = _first_model(a, b, m, strict.ransac(a.pixel_angle_rad), strict, 1)
    assert c.general_done and not c.pose.upright
    assert c.log10_nfa == pytest.approx(_expected_nfa(a, b, strict, c.first_inliers, 8, 1))
    plain = ClassicalConfig(ransac_iterations=2000, guided_matching=False)  # one fit, upright allowed
    c = _first_model(a, b, m, plain.ransac(a.pixel_angle_rad), plain, 1)
    assert c.general_done and c.pose.upright


def test_estimate_pairs_runs_each_usable_pair_within_the_gap(monkeypatch: pytest.MonkeyPatch) -> None:
    from panoimager_ros.prior import pairs
    from panoimager_ros.prior.classical_config import ClassicalConfig

    seen = []

    def one(fa, fb, i, j, cfg, num_pairs):
        seen.append((fa, fb, i, j, num_pairs))
        rec = pairs.PairRecord(i, j, 0, 0, None, False, None, None, 0.5)
        return (f"edge {i}-{j}" if (i + j) % 2 else None), rec

    monkeypatch.setattr(pairs, "estimate_one", one)
    feats = ["f0", "f1", "f2", "f3"]
    edges, records = pairs.estimate_pairs(feats, ClassicalConfig(max_pair_gap=2, workers=1), [True, True, False, True])
    assert [(i, j) for _, _, i, j, _ in seen] == [(0, 1), (1, 3)] == [(r.i, r.j) for r in records]
    assert all(fa == feats[i] and fb == feats[j] and k == 2 for fa, fb, i, j, k in seen)
    assert edges == ["edge 0-1"]


def test_log10_nfa_limits() -> None:
    thr = math.radians(0.5)
    assert log10_nfa(40, 41, 5, thr, 100, False) == math.inf  # more inliers than matches
    exact_all = math.log10(100) + (40 - 5) * math.log10(math.sin(thr))  # k = n: every non-sample match agrees
    assert log10_nfa(40, 40, 5, thr, 100, False) == pytest.approx(exact_all)
    assert log10_nfa(40, 20, 5, 0.0, 100, False) == pytest.approx(2.0 - 300.0)  # no chance agreement at all
    assert log10_nfa(40, 20, 5, math.pi / 2, 100, False) == pytest.approx(2.0)  # every bearing agrees
    assert log10_nfa(40, 20, 5, thr, 0, False) == log10_nfa(40, 20, 5, thr, 1, False)  # at least one hypothesis
    assert log10_nfa(40, 20, 5, 0.0, 0, False) == pytest.approx(-300.0)
    assert log10_nfa(40, 20, 5, math.pi / 2, 0, False) == 0.0
