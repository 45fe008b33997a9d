"""Tests of the benchmark harness: alignment, metric plumbing, geometry proxies, tables and the CLI path."""

from __future__ import annotations

import json
import math
import sys
from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from panoimager_ros.core.config import make_config
from panoimager_ros.core.errors import InputError
from panoimager_ros.core.types import ChartGeometry, PriorResult, ScaleKind
from panoimager_ros.eval import eval_geometry as eg
from panoimager_ros.eval import harness
from panoimager_ros.eval.eval_views import (
    SceneRenderer,
    align_trajectory,
    held_out_views,
    invert_sim3,
    transform_pose,
    warp_coverage,
)
from panoimager_ros.eval.evaluate import PSNR_CAP_DB, EvalOptions, evaluate_result, trajectory_metrics
from panoimager_ros.geometry.charts import decompose
from panoimager_ros.geometry.pinhole import intrinsics_from_fov
from panoimager_ros.geometry.se3 import axis_angle_to_matrix, make_pose
from panoimager_ros.io.tum import read_tum
from panoimager_ros.prior.oracle import OraclePrior
from panoimager_ros.prior.rig import Sim3, apply_world_sim3
from panoimager_ros.synthetic.scenes import make_capture
from panoimager_ros.synthetic.trajectories import TrajectoryKind

TINY = ["splat.iterations=20", "charts.size=32", "completion.num_targets=2", "completion.size=32",
        "splat.init_budget=2000", "splat.max_gaussians=3000"]
SIM = Sim3(1.7, axis_angle_to_matrix(np.array([0.2, -0.4, 0.9])), np.array([0.5, -1.0, 2.0]))  # est_from_gt


@pytest.fixture(scope="module")
def capture():
    return make_capture(TrajectoryKind.ORBIT, num_panos=3, height=32, seed=0)


@pytest.fixture(scope="module")
def cfg():
    return make_config("fast", None, ["charts.size=24"], "oracle", None)


def _oracle_result(capture, cfg, est_from_gt: Sim3 | None = None):
    """A perfect reconstruction stand-in: oracle prior, optionally expressed in a similar world."""
    charts = [c for p in capture.panoramas for c in decompose(p.image, p.index, cfg.charts)]
    prior = OraclePrior().estimate(capture.panoramas, charts)
    if est_from_gt is not None:
        geos = [ChartGeometry(apply_world_sim3(est_from_gt, g.cam_from_world), g.K, g.depth * est_from_gt.scale,
                              g.confidence) for g in prior.charts]
        prior = PriorResult(geos, [transform_pose(est_from_gt, w) for w in prior.pano_world_from_cam],
                            ScaleKind.UP_TO_SCALE, prior.diagnostics)
    return SimpleNamespace(panoramas=capture.panoramas, charts=charts, prior=prior)


def test_align_trajectory_recovers_a_similarity(capture) -> None:
    gt = [p.world_from_cam_gt for p in capture.panoramas]
    est = [transform_pose(SIM, w) for w in gt]
    al = align_trajectory(est, gt)
    assert not al.rotation_only
    assert al.gt_from_est.scale == pytest.approx(1.0 / SIM.scale)
    for e, g in zip(est, gt):
        np.testing.assert_allclose(al.gt_pose(e), g, atol=1e-9)
        np.testing.assert_allclose(al.est_pose(g), e, atol=1e-9)  # round trip
    row, _ = trajectory_metrics(est, gt, rotation_only=False)
    assert row["ate_rmse_m"] < 1e-9 and row["rpe_trans_m"] < 1e-9 and row["rot_err_deg"] < 1e-6


def test_rotation_only_alignment_uses_depth_scale() -> None:
    gt_centres = np.array([[0.0, 0.0, 1.4], [0.01, 0.0, 1.4], [0.0, 0.01, 1.41]])
    gt = [make_pose(axis_angle_to_matrix(np.array([0.0, 0.0, 1.5 * i])), c) for i, c in enumerate(gt_centres)]
    est = [make_pose(w[:3, :3], np.zeros(3)) for w in gt]  # centres collapsed, as a degenerate prior returns
    al = align_trajectory(est, gt, rotation_only=True, depth_scale=3.0)
    assert al.rotation_only and al.gt_from_est.scale == 3.0 and "scale from depth" in al.note
    np.testing.assert_allclose(al.gt_from_est.rotation, np.eye(3), atol=1e-9)
    row, _ = trajectory_metrics(est, gt, rotation_only=True)
    spread = np.sqrt(np.mean(np.sum((gt_centres - gt_centres.mean(0)) ** 2, 1)))
    assert row["ate_rmse_m"] == pytest.approx(spread) and row["rot_err_deg"] < 1e-6


def test_warp_coverage_known_values() -> None:
    capture = make_capture(TrajectoryKind.ORBIT, num_panos=2, height=64, seed=0)  # 32 rows: edge filter eats it
    p0 = capture.panoramas[0]
    cam = np.linalg.inv(p0.world_from_cam_gt)
    assert warp_coverage(capture.panoramas, cam, 90.0, 16) > 0.8  # an input's own view (edges are dropped)
    blind = [SimpleNamespace(image=p.image, depth_gt=np.zeros_like(p.depth_gt),
                             world_from_cam_gt=p.world_from_cam_gt) for p in capture.panoramas]
    assert warp_coverage(blind, cam, 90.0, 8) == 0.0
    with pytest.raises(InputError, match="^panorama 0:"):
        warp_coverage([SimpleNamespace(image=p0.image, depth_gt=None, world_from_cam_gt=None)], cam, 90.0, 8)


def _plane_view(x: float, depth: float) -> eg.DepthView:
    k = intrinsics_from_fov(60.0, 24, 24)
    cam = make_pose(np.eye(3), np.array([-x, 0.0, 0.0]))  # camera centre at (x, 0, 0), looking along +z
    gt = np.full((24, 24), 2.0, np.float32)
    return eg.DepthView(cam, k, gt, np.full((24, 24), depth, np.float32), np.ones((24, 24), np.float32))


def test_reprojection_error_known_value() -> None:
    a, b = _plane_view(0.0, 2.0), _plane_view(0.1, 2.0)
    assert eg.pair_reprojection_errors(a, b).max() < 1e-6  # consistent depth: zero error
    bad = _plane_view(0.0, 2.2)
    errs = eg.pair_reprojection_errors(bad, b)
    assert errs.size > 100 and np.allclose(errs, 0.2, atol=1e-5)  # the plane pushed 0.2 m back
    e, n = eg.reprojection_error([bad, b], [(0, 1)])
    assert e == pytest.approx(0.2, abs=1e-5) and n == errs.size
    assert eg.overlapping_pairs([a, b]) == [(0, 1), (1, 0)]


def test_free_space_iou_known_values() -> None:
    dirs = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
    gt = np.array([2.0, 1.0, 1.5])
    o = [np.zeros(3)]
    assert eg.free_space_iou(o, [dirs], [gt], [gt], voxel=0.1) == 1.0
    assert eg.free_space_iou(o, [dirs], [gt], [np.zeros(3)], voxel=0.1) == 0.0  # claims nothing
    half = eg.free_space_iou(o, [dirs], [gt], [gt / 2], voxel=0.1)
    assert 0.2 < half < 0.6
    floater = eg.free_space_iou(o, [dirs], [gt], [gt * 0.9], voxel=0.1)
    assert half < floater < 1.0


def _check_perfect(row: dict) -> None:
    assert row["ate_rmse_m"] < 1e-6 and row["rot_err_deg"] < 1e-4
    assert row["depth_abs_rel"] < 0.05 and row["depth_conf_frac"] > 0.95
    assert row["ho_psnr"] == PSNR_CAP_DB and row["ho_ssim"] == pytest.approx(1.0)
    assert row["vis_psnr"] > 20.0  # charts are resampled from the ERP, renders are ray traced
    assert row["e_reproj_m"] < 1e-3 and row["free_iou"] == pytest.approx(1.0)
    assert row["render_depth_abs_rel"] < 1e-4


def test_perfect_stand_in_scores_perfectly(capture, cfg, tmp_path) -> None:
    views = held_out_views(capture, cfg.charts, directions=(0, 2, 4, 8, 16, 17))
    row = evaluate_result(capture, _oracle_result(capture, cfg), cfg, SceneRenderer(capture.scene, supersample=2),
                          views=views, opts=EvalOptions(free_space_height=16), out_dir=tmp_path, tag="perfect")
    _check_perfect(row)
    assert row["ate_scale"] == pytest.approx(1.0)
    assert row["ho_count"] == len(views) == 6 * len(capture.held_out)
    for name in ("perfect_traj.png", "perfect_heldout_err.png", "perfect_visible_err.png"):
        assert cv2.imread(str(tmp_path / "plots" / name)) is not None
    stamps, poses = read_tum(tmp_path / "traj" / "perfect_gt.tum")
    assert len(poses) == len(capture.panoramas)
    np.testing.assert_allclose(poses[1], capture.panoramas[1].world_from_cam_gt, atol=1e-6)

    # the same perfect reconstruction expressed in a similar world: the alignment must undo it
    sim_row = evaluate_result(capture, _oracle_result(capture, cfg, SIM), cfg,
                              SceneRenderer(capture.scene, invert_sim3(SIM), supersample=2), views=views,
                              opts=EvalOptions(free_space_height=16, plots=False))
    _check_perfect(sim_row)
    assert sim_row["ate_scale"] == pytest.approx(1.0 / SIM.scale)

    class Grey:  # a reconstruction that is wrong everywhere
        def pinhole(self, cam, K, w, h):
            return np.full((h, w, 3), 0.5, np.float32), np.full((h, w), 0.5, np.float32), np.ones((h, w), np.float32)

        def erp(self, pose, h):
            return np.full((h, 2 * h, 3), 0.5, np.float32), np.full((h, 2 * h), 0.5, np.float32), np.ones((h, 2 * h))

    bad = evaluate_result(capture, _oracle_result(capture, cfg), cfg, Grey(), views=views,
                          opts=EvalOptions(free_space_height=16, plots=False))
    assert bad["ho_psnr"] < 20.0 and bad["ho_ssim"] < 0.5 and bad["free_iou"] < 0.2
    assert bad["render_depth_abs_rel"] > 0.5


def test_ablation_variants_set_the_switches() -> None:
    names = [n for n, _ in harness.variants(True)]
    assert names == ["Lc+Ld", "Lc+Ld+Lg", "Lc+Ld+La", "all", "w/o completion"]
    assert [n for n, _ in harness.variants(False)] == ["all"]
    expect = {"Lc+Ld": (False, False, True), "Lc+Ld+Lg": (True, False, True), "Lc+Ld+La": (False, True, True),
              "all": (True, True, True), "w/o completion": (True, True, False)}
    for name, extra in harness.variants(True):
        sw = make_config("fast", None, list(extra), "oracle", None).splat.switches
        assert (sw.use_l_g, sw.use_l_a, sw.use_synthetic) == expect[name] and sw.use_l_d


def test_scene_and_baseline_fallbacks(monkeypatch) -> None:
    import panoimager_ros.synthetic.mesh_scene as ms

    monkeypatch.setattr(ms, "mesh_scene_available", lambda root=None: False)
    cap, why = harness.make_scene("mesh", 3, 32, 0)
    assert cap is None and "mesh scene skipped" in why
    with pytest.raises(InputError, match="^--scenes:"):
        harness.make_scene("castle", 3, 32, 0)
    monkeypatch.setitem(sys.modules, "panoimager_ros.eval.colmap_baseline", None)
    row, note = harness.colmap_row(SimpleNamespace(name="x"), __import__("pathlib").Path("."), None)
    assert row is None and "COLMAP baseline skipped" in note


def test_metrics_table_markdown() -> None:
    rows = [{"scene": "room_line", "prior": "oracle", "variant": v, "vis_psnr": 30.0 + i, "vis_ssim": 0.9,
             "ate_rmse_m": 0.0125, "free_iou": None} for i, v in enumerate(["Lc+Ld", "all"])]
    md = harness.metrics_table_markdown(rows, ["a note"])
    assert "| room_line | oracle | Lc+Ld |" in md and "0.013" in md and "30.00" in md
    assert "### Ablation (visible PSNR / SSIM / LPIPS)" in md and "31.00 / 0.900 / –" in md
    assert md.rstrip().endswith("- a note")
    assert "Ablation" not in harness.metrics_table_markdown(rows[:1])


REQUIRED = ["rot_err_deg", "ate_rmse_m", "rpe_trans_m", "depth_abs_rel", "depth_delta1", "depth_conf_frac",
            "vis_psnr", "vis_ssim", "ho_psnr", "ho_ssim", "e_reproj_m", "free_iou", "t_splat_s", "t_pipeline_s",
            "peak_rss_mib"]


def test_cli_bench_writes_metrics_and_plots(tmp_path) -> None:
    from panoimager_ros.cli import main

    out = tmp_path / "bench"
    argv = ["bench", "--scenes", "orbit", "--prior", "oracle", "--height", "64", "-o", str(out)]
    for kv in TINY:
        argv += ["--set", kv]
    assert main(argv) == 0
    data = json.loads((out / "metrics.json").read_text())
    (row,) = data["rows"]
    assert "error" not in row, row.get("error")
    for key in REQUIRED:
        assert isinstance(row[key], (int, float)) and math.isfinite(row[key]), key
    assert row["ate_rmse_m"] < 1e-6  # oracle poses
    assert 0.0 <= row["free_iou"] <= 1.0 and row["ho_count"] > 0 and row["vis_psnr"] > 10.0
    assert "### Appearance" in (out / "metrics.md").read_text()
    tag = row["tag"]
    for name in (f"{tag}_traj.png", f"{tag}_heldout_err.png", f"{tag}_visible_err.png"):
        img = cv2.imread(str(out / "plots" / name))
        assert img is not None and img.ndim == 3 and img.shape[0] > 20
    _, est = read_tum(out / "traj" / f"{tag}_est.tum")
    assert len(est) == 4


def test_colmap_row_scores_registered_panoramas(monkeypatch, capture, tmp_path) -> None:
    import types

    gt = [p.world_from_cam_gt for p in capture.panoramas]
    fake = types.ModuleType("panoimager_ros.eval.colmap_baseline")

    def run_colmap_baseline(panoramas, workdir=None):
        assert len(panoramas) == len(gt) and workdir is not None
        return SimpleNamespace(registered_fraction=1.0, num_points3d=10, time_s=0.5, error=None,
                               mode=SimpleNamespace(value="charts"),
                               world_from_cam=[transform_pose(SIM, w) for w in gt])

    fake.run_colmap_baseline = run_colmap_baseline
    monkeypatch.setitem(sys.modules, "panoimager_ros.eval.colmap_baseline", fake)
    row, note = harness.colmap_row(capture, tmp_path, None)
    assert row["ate_rmse_m"] < 1e-9 and row["ate_scale"] == pytest.approx(1.0 / SIM.scale)
    assert row["registered_fraction"] == 1.0 and row["t_pipeline_s"] == 0.5 and note.endswith("ok")


def test_lpips_hook_fallback_and_sizes(monkeypatch) -> None:
    from panoimager_ros.eval import eval_views

    fn, note = eval_views.lpips_function()
    if fn is not None:  # weights present on this machine
        rng = np.random.default_rng(0)
        a = rng.random((40, 40, 3)).astype(np.float32)
        assert fn(a, a) == pytest.approx(0.0, abs=1e-6) and fn(a, 1 - a) > 0.05
        assert math.isnan(fn(a[:8, :8], a[:8, :8]))  # too small for AlexNet
    import panoimager_ros.eval

    monkeypatch.setitem(sys.modules, "panoimager_ros.eval.lpips", None)
    monkeypatch.delattr(panoimager_ros.eval, "lpips", raising=False)
    fn, note = eval_views.lpips_function()
    assert fn is None and note.startswith("LPIPS skipped")


def test_alignment_of_collinear_centres_takes_rotation_from_orientations() -> None:
    """Collinear centres leave the rotation about their line free; the cameras' orientations fix it."""
    from panoimager_ros.eval.eval_views import align_trajectory
    from panoimager_ros.geometry.se3 import axis_angle_to_matrix, make_pose

    r_true = axis_angle_to_matrix(np.array([0.3, -0.2, 0.5]))
    gt = [make_pose(axis_angle_to_matrix(np.array([0.0, 0.0, 0.4 * k])), np.array([0.1 * k, 0.0, 1.4]))
          for k in range(4)]
    s_true, t_true = 2.5, np.array([1.0, -2.0, 0.5])
    est = [make_pose(r_true.T @ p[:3, :3], r_true.T @ (p[:3, 3] - t_true) / s_true) for p in gt]
    al = align_trajectory(est, gt)
    np.testing.assert_allclose(al.gt_from_est.rotation, r_true, atol=1e-6)
    assert al.gt_from_est.scale == pytest.approx(s_true, rel=1e-6)
    for e, g in zip(est, gt):
        np.testing.assert_allclose(al.gt_pose(e), g, atol=1e-6)
