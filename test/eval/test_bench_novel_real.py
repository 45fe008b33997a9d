"""Tests of panoimager_ros/eval/bench_novel_real.py: the leave-one-out plumbing on a tiny rendered set.

A perfect reconstruction (the GT scene seen through a similarity) stands in for the pipeline, so
the test checks the alignment, the render pose, the baseline and the files in seconds; the real
ZInD run needs ../shared and is skipped without it.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from panoimager_ros.core.errors import InputError
from panoimager_ros.eval import bench_novel_real as bn
from panoimager_ros.eval.eval_views import SceneRenderer, invert_sim3, transform_pose
from panoimager_ros.geometry.se3 import axis_angle_to_matrix
from panoimager_ros.prior.rig import Sim3
from panoimager_ros.synthetic.scenes import make_capture, render_scene_erp
from panoimager_ros.synthetic.trajectories import TrajectoryKind

H = 24  # tiny panoramas: seconds
ZIND = Path(__file__).resolve().parents[3] / "shared" / "data" / "zind_living"


@pytest.fixture(scope="module")
def capture():
    return make_capture(TrajectoryKind.ORBIT, 5, H, seed=0, radius=0.6)


def photos_of(cap) -> list[bn.Photo]:
    return [bn.Photo(f"p{i}", p.image, p.world_from_cam_gt) for i, p in enumerate(cap.panoramas)]


def perfect_fit(cap, gt_from_est: Sim3) -> bn.FitFn:
    """A map whose frame is the GT world through ``gt_from_est``, rendering the true scene."""
    est_from_gt = invert_sim3(gt_from_est)
    renderer = SceneRenderer(cap.scene, gt_from_est, supersample=1)

    def fit(photos: list[bn.Photo]) -> bn.FitResult:
        est = [transform_pose(est_from_gt, p.world_from_cam_gt) for p in photos]
        return bn.FitResult(list(range(len(photos))), est, lambda pose, h: renderer.erp(pose, h)[0], 0.0, {})

    return fit


def test_leave_one_out_aligns_renders_and_writes(capture, tmp_path: Path) -> None:
    sim = Sim3(0.37, axis_angle_to_matrix(np.array([0.3, -1.1, 0.4])), np.array([2.0, -1.0, 0.5]))
    photos = photos_of(capture)
    for ph in photos:  # the GT of the comparison, rendered like the fake map renders
        ph.eval_image = render_scene_erp(capture.scene, ph.world_from_cam_gt, H, 2 * H, 1)[0]
    rows = bn.leave_one_out(photos, perfect_fit(capture, sim), H, 0.05, None, tmp_path)
    centres = np.array([p.world_from_cam_gt[:3, 3] for p in photos])
    assert len(rows) >= 1 and len(rows) < len(photos)  # some, not all, lie inside the others' extent
    for r in rows:
        assert r["align_scale"] == pytest.approx(sim.scale, rel=1e-6) and r["centre_rms_m"] < 1e-6
        assert r["render_psnr"] >= 40.0 and r["render_zncc"] > 0.999  # the render is at the GT pose
        assert r["nearest_psnr"] < r["render_psnr"] - 5.0  # the photo from elsewhere is not
        k = [p.name for p in photos].index(r["view"])
        d = np.linalg.norm(np.delete(centres, k, 0) - centres[k], axis=1)
        assert r["nearest_dist_m"] == pytest.approx(d.min())
        png = cv2.imread(str(tmp_path / r["png"]))
        assert png.shape[0] == H and png.shape[1] > 3 * 2 * H


def test_a_wrong_alignment_shows_in_the_scores(capture) -> None:
    sim = Sim3(1.0, np.eye(3), np.zeros(3))
    photos = photos_of(capture)
    good = bn.leave_one_out(photos, perfect_fit(capture, sim), H, 0.05, None, None)
    fit = perfect_fit(capture, sim)

    def shifted(ph: list[bn.Photo]) -> bn.FitResult:
        fr = fit(ph)
        fr.est[0] = fr.est[0].copy()
        fr.est[0][:3, 3] += 0.5  # one camera misplaced: the centres no longer fit
        return fr

    bad = bn.leave_one_out(photos, shifted, H, 0.05, None, None)
    assert all(b["centre_rms_m"] > 0.05 for b in bad)
    assert np.mean([b["render_psnr"] for b in bad]) < np.mean([g["render_psnr"] for g in good])


def test_captured_views_render_each_registered_photo_at_its_estimated_pose(capture, tmp_path: Path) -> None:
    sim = Sim3(0.37, axis_angle_to_matrix(np.array([0.3, -1.1, 0.4])), np.array([2.0, -1.0, 0.5]))
    photos = photos_of(capture)
    for ph in photos:
        ph.eval_image = render_scene_erp(capture.scene, ph.world_from_cam_gt, H, 2 * H, 1)[0]
    rows = bn.leave_one_out(photos, perfect_fit(capture, sim), H, 0.05, None, tmp_path, captured=True)
    held = [r for r in rows if r["set"] == "zind"]
    cap = [r for r in rows if r["set"] == "zind_captured"]
    assert len(cap) == len(held) * (len(photos) - 1)  # every photo of every fit, held-out one excluded
    for r in cap:
        assert r["render_psnr"] >= 40.0 and "nearest_psnr" not in r  # the map's own frame: no alignment needed
        assert cv2.imread(str(tmp_path / r["png"])).shape[1] < 3 * 2 * H  # GT | render, no baseline
    assert "| zind_captured | **mean of" in bn.table(rows, "fast")
    fit = perfect_fit(capture, sim)

    def misplaced(ph: list[bn.Photo]) -> bn.FitResult:
        fr = fit(ph)
        fr.est = [e.copy() for e in fr.est]
        for e in fr.est:
            e[:3, 3] += 0.3  # in the map's frame: every captured render moves off its photo
        return fr

    bad = [r for r in bn.leave_one_out(photos, misplaced, H, 0.05, None, None, captured=True)
           if r["set"] == "zind_captured"]
    assert max(r["render_psnr"] for r in bad) < min(r["render_psnr"] for r in cap) - 5.0


def test_table_has_a_mean_row_and_the_gain() -> None:
    rows = [{"set": "zind", "view": v, "render_psnr": p, "render_ssim": 0.5, "render_zncc": 0.6, "render_lpips": None,
             "nearest_psnr": 14.0, "nearest_ssim": 0.4, "nearest_zncc": 0.2, "nearest_lpips": None,
             "nearest_dist_m": 1.0, "fit_s": 10.0} for v, p in (("a", 17.0), ("b", 19.0))]
    text = bn.table(rows + [{"set": "line", "view": "-", "skipped": "why"}], "fast")
    assert "| zind | **mean of 2** | gaussian | fast | 18.00 |" in text and "+4.00" in text and "skipped: why" in text
    photos = [{**r, "render": "photos", "render_psnr": r["render_psnr"] + 2.0} for r in rows]
    both = bn.table(rows + photos, "fast")  # one mean per renderer, never mixed
    assert "| zind | **mean of 2** | gaussian | fast | 18.00 |" in both
    assert "| zind | **mean of 2** | photos | fast | 20.00 |" in both


def test_main_refuses_a_used_folder_and_reports_absent_data(tmp_path: Path, capsys) -> None:
    (tmp_path / "used").mkdir()
    (tmp_path / "used" / "mine.txt").write_text("keep")
    assert bn.main(["-o", str(tmp_path / "used"), "--rows"]) == 2
    assert "expected a new or empty folder" in capsys.readouterr().err
    assert (tmp_path / "used" / "mine.txt").read_text() == "keep"
    assert bn.main(["-o", str(tmp_path / "out"), "--data", str(tmp_path / "nothing"), "--rows"]) == 0
    data = json.loads((tmp_path / "out" / "results.json").read_text())
    assert data["rows"][0]["skipped"].endswith("absent") and "load_start" in data


def test_load_zind_rejects_a_folder_without_poses(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="poses_metric.csv"):
        bn.load_zind(tmp_path, 16, 16)


@pytest.mark.skipif(not ZIND.is_dir(), reason="no ../shared data (zind_living absent)")
def test_real_zind_photos_load_with_their_poses() -> None:
    photos = bn.load_zind(ZIND, 32, 16)
    assert len(photos) >= 3 and photos[0].image.shape == (32, 64, 3) and photos[0].at_eval().shape == (16, 32, 3)
    centres = np.array([p.world_from_cam_gt[:3, 3] for p in photos])
    from panoimager_ros.eval.view_metrics import inside_extent

    assert any(inside_extent(centres, k, 0.1) for k in range(len(photos)))
