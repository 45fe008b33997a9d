"""Tests of panoimager_ros/prior/regime.py: ray angles, the label, and a jitter sweep."""

from __future__ import annotations

import math

import numpy as np
import pytest

from panoimager_ros.core.errors import ConfigError, InputError
from panoimager_ros.prior.regime import (
    MotionRegime,
    RegimeConfig,
    ground_truth_regime,
    motion_regime,
    ray_angles,
)
from panoimager_ros.synthetic.scenes import make_capture
from panoimager_ros.synthetic.trajectories import TrajectoryKind, level_pose


def test_ray_angle_known_value() -> None:
    # a point 2 m in front of camera i, camera j 0.1 m to the side: the angle is atan(0.1 / 2)
    ang = ray_angles(np.zeros(3), np.array([[0.0, 0.0, 2.0]]), np.array([0.1, 0.0, 0.0]))
    assert ang[0] == pytest.approx(math.degrees(math.atan2(0.1, 2.0)), abs=1e-9)
    assert ray_angles(np.zeros(3), np.array([[0.0, 0.0, 2.0]]), np.zeros(3))[0] == pytest.approx(0.0, abs=1e-6)


def _constant_depth(n: int, d: float, h: int = 16) -> list[np.ndarray]:
    return [np.full((h, 2 * h), d, np.float32) for _ in range(n)]


def test_label_follows_the_baseline_over_the_depth() -> None:
    cfg = RegimeConfig(grid_height=16)
    same = [level_pose(np.zeros(3), y) for y in (0.0, 1.5, 3.0)]
    r = motion_regime(same, _constant_depth(3, 2.0), None, cfg)
    assert r.label is MotionRegime.PURE_ROTATION and r.mean_observable == 0.0
    # 1 m baselines at 2 m depth: ~28 deg, everything observable
    far = [level_pose(np.array([x, 0.0, 0.0]), 0.0) for x in (0.0, 1.0, 2.0)]
    r = motion_regime(far, _constant_depth(3, 2.0), None, cfg)
    assert r.label is MotionRegime.WELL_CONDITIONED and min(r.observable_fraction) > 0.9
    assert r.pairs[0]["baseline"] == pytest.approx(1.0) and r.pairs[0]["median_angle_deg"] > 10.0
    # the same motion seen at 200 m: nothing observable any more
    r = motion_regime(far, _constant_depth(3, 200.0), None, cfg)
    assert r.label is MotionRegime.PURE_ROTATION


def test_unconfident_and_missing_depth_is_not_observable() -> None:
    cfg = RegimeConfig(grid_height=16)
    poses = [level_pose(np.array([x, 0.0, 0.0]), 0.0) for x in (0.0, 0.5)]
    depth = _constant_depth(2, 2.0)
    full = motion_regime(poses, depth, None, cfg)
    assert full.observable_fraction == pytest.approx([1.0, 1.0], abs=0.02)  # all but the epipoles
    conf = [np.ones_like(d) for d in depth]
    for c in conf:
        c[:, : c.shape[1] // 4] = 0.0  # a quarter unconfident (e.g. wrongly placed near)
    part = motion_regime(poses, depth, conf, cfg)
    assert part.observable_fraction == pytest.approx([0.75, 0.75], abs=0.02)
    sky = [d.copy() for d in depth]
    for d in sky:
        d[: d.shape[0] // 2] = 0.0  # no depth: the sky at infinity
    assert motion_regime(poses, sky, None, cfg).observable_fraction == pytest.approx([0.5, 0.5], abs=0.02)
    # no depth at all: a scene 20 camera spreads away, ~3 deg apart -> observable at 2 deg
    assert motion_regime(poses, None, None, cfg).mean_observable > 0.5


def test_jitter_sweep_labels() -> None:
    """Ground-truth geometry of the benchmark's scans: exact rotation, 5 cm wobble, orbit."""
    cfg = RegimeConfig()
    labels, fracs = {}, {}
    for name, kind, jitter in (("j0", TrajectoryKind.ROTATION, 0.0), ("j2", TrajectoryKind.ROTATION, 0.02),
                               ("j5", TrajectoryKind.ROTATION, 0.05), ("j10", TrajectoryKind.ROTATION, 0.10),
                               ("orbit", TrajectoryKind.ORBIT, None)):
        cap = make_capture(kind, num_panos=4, height=32, seed=0, jitter=jitter)
        r = ground_truth_regime(cap.panoramas, cfg)
        labels[name], fracs[name] = r.label, r.mean_observable
    assert labels["j0"] is MotionRegime.PURE_ROTATION and fracs["j0"] == 0.0
    assert labels["j5"] is MotionRegime.WEAK_PARALLAX
    assert labels["orbit"] is MotionRegime.WELL_CONDITIONED
    assert fracs["j0"] <= fracs["j2"] <= fracs["j5"] <= fracs["j10"] <= fracs["orbit"]


def test_report_parts_and_validation() -> None:
    poses = [level_pose(np.array([x, 0.0, 0.0]), 0.0) for x in (0.0, 0.05)]
    r = motion_regime(poses, _constant_depth(2, 2.0), None, RegimeConfig(grid_height=8))
    d = r.to_dict()
    assert d["label"] == r.label.value and d["implication"] and len(d["observable_fraction"]) == 2
    assert r.label.value in r.summary_line()
    with pytest.raises(InputError, match="at least 2"):
        motion_regime(poses[:1], None, None, RegimeConfig())
    with pytest.raises(ConfigError, match="regime.min_triangulation_deg"):
        RegimeConfig(min_triangulation_deg=0.0)
    with pytest.raises(ConfigError, match="regime.rotation_fraction"):
        RegimeConfig(rotation_fraction=0.6, weak_fraction=0.5)


def test_a_prior_without_panorama_depth_is_judged_on_its_charts() -> None:
    import dataclasses

    from panoimager_ros.core.config import make_config
    from panoimager_ros.geometry.charts import decompose
    from panoimager_ros.pipeline.run import prepare_panoramas
    from panoimager_ros.prior.oracle import OracleConfig, OraclePrior
    from panoimager_ros.prior.regime import prior_regime

    cap = make_capture(TrajectoryKind.ORBIT, num_panos=3, height=32, seed=0)
    cfg = make_config("fast", overrides=["max_pano_height=32", "charts.size=48"], prior="oracle")
    panos = prepare_panoramas(cap.panoramas, 32)
    charts = [c for p in panos for c in decompose(p.image, p.index, cfg.charts)]
    prior = OraclePrior(OracleConfig()).estimate(panos, charts)
    with_pano = prior_regime(prior, RegimeConfig())
    charts_only = prior_regime(dataclasses.replace(prior, pano_depth=None, pano_confidence=None), RegimeConfig())
    assert with_pano.label is charts_only.label is MotionRegime.WELL_CONDITIONED
    assert charts_only.mean_observable == pytest.approx(with_pano.mean_observable, abs=0.1)


def test_feature_parallax_turns_a_discarded_translation_into_weak_parallax() -> None:
    from panoimager_ros.prior.regime import with_feature_parallax

    cfg = RegimeConfig(grid_height=8)
    same = [level_pose(np.zeros(3), y) for y in (0.0, 1.5)]

    def rotation():
        return motion_regime(same, _constant_depth(2, 2.0, 8), None, cfg)

    assert with_feature_parallax(rotation(), [0.2, 0.5], cfg).label is MotionRegime.PURE_ROTATION
    weak = with_feature_parallax(rotation(), [0.3, 1.3], cfg)
    assert weak.label is MotionRegime.WEAK_PARALLAX and "1.30 deg" in weak.note and weak.to_dict()["note"]
    far = [level_pose(np.array([x, 0.0, 0.0]), 0.0) for x in (0.0, 1.0)]
    well = motion_regime(far, _constant_depth(2, 2.0, 8), None, cfg)
    assert with_feature_parallax(well, [5.0], cfg).label is MotionRegime.WELL_CONDITIONED


def test_a_prior_is_judged_on_its_triangulated_depth_not_only_the_confident() -> None:
    """The classical prior's cross-check drops correct low-parallax pixels; they stay observable. Filled ones don't."""
    from panoimager_ros.core.types import PriorDiagnostics, PriorResult, ScaleKind
    from panoimager_ros.prior.regime import prior_regime

    cfg = RegimeConfig(grid_height=16)
    poses = [level_pose(np.array([x, 0.0, 0.0]), 0.0) for x in (0.0, 0.5)]
    filled = _constant_depth(2, 2.0)  # the prior's depth: measured or filled everywhere
    conf = [np.full_like(d, 0.1) for d in filled]  # filled: fill confidence
    tri = [np.zeros_like(d) for d in filled]
    for c, t, d in zip(conf, tri, filled):
        c[:, : c.shape[1] // 4] = 1.0  # a quarter confident
        t[:, : t.shape[1] // 2] = d[:, : d.shape[1] // 2]  # half triangulated: the confident quarter and a quarter
        #   the cross-check dropped
    prior = PriorResult([], poses, ScaleKind.UP_TO_SCALE, PriorDiagnostics(), filled, conf, tri)
    assert prior_regime(prior, cfg).observable_fraction == pytest.approx([0.5, 0.5], abs=0.02)
    # without triangulated depth (other priors): the confident quarter only, never the filled depth
    import dataclasses

    other = dataclasses.replace(prior, pano_triangulated_depth=None)
    assert prior_regime(other, cfg).observable_fraction == pytest.approx([0.25, 0.25], abs=0.02)
    far = dataclasses.replace(prior, pano_triangulated_depth=[np.where(t > 0, 200.0, 0.0) for t in tri])
    assert prior_regime(far, cfg).label is MotionRegime.PURE_ROTATION  # the angles still decide


def test_depth_measured_later_only_ever_raises_the_label() -> None:
    from panoimager_ros.prior.regime import with_measured_depth

    cfg = RegimeConfig(grid_height=16)
    poses = [level_pose(np.array([x, 0.0, 0.0]), 0.0) for x in (0.0, 0.1)]  # 10 cm apart
    prior = motion_regime(poses, _constant_depth(2, 200.0), None, cfg)  # the prior: everything far
    assert prior.label is MotionRegime.PURE_ROTATION
    floor = _constant_depth(2, 0.0)
    for d in floor:
        d[12:] = 1.5  # a floor a quarter of the rows, 1.5 m away: ~4 deg of ray angle
    later = with_measured_depth(prior, poses, floor, cfg, "a floor sweep")
    assert later.label is MotionRegime.WEAK_PARALLAX and later.mean_observable == pytest.approx(0.25, abs=0.03)
    assert later.note.startswith("a floor sweep measured") and "pure_rotation" in later.note
    nothing = with_measured_depth(prior, poses, _constant_depth(2, 0.0), cfg, "a floor sweep")
    assert nothing is prior  # no more observable directions: the prior's regime stands
    well = motion_regime(poses, _constant_depth(2, 1.5), None, cfg)
    assert with_measured_depth(well, poses, floor, cfg, "a floor sweep") is well  # never lowered
