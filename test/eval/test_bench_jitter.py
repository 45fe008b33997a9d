"""Tests of panoimager_ros/eval/bench_jitter.py on tiny scenes."""

from __future__ import annotations

import numpy as np
import pytest

from panoimager_ros.core.errors import InputError
from panoimager_ros.eval.bench_jitter import make_row_capture, novel_poses, run_row, table

TINY = ["max_pano_height=32", "charts.size=24", "completion.num_targets=2", "completion.size=24",
        "completion.pano_height=16", "splat.iterations=10", "splat.init_budget=800", "splat.max_gaussians=1600",
        "output.render_height=16"]


def test_row_names() -> None:
    cap, why = make_row_capture("j5", 16, 0)
    c = np.array([p.world_from_cam_gt[:3, 3] for p in cap.panoramas])
    assert why is None and len(cap.panoramas) == 4 and np.linalg.norm(c - c.mean(0), axis=1).max() < 0.1
    assert make_row_capture("outdoor", 16, 0)[0].scene.sky
    yard, _ = make_row_capture("oj5", 16, 0)  # the yard turned in place
    cy = np.array([p.world_from_cam_gt[:3, 3] for p in yard.panoramas])
    assert yard.scene.sky and 0.0 < np.linalg.norm(cy - cy.mean(0), axis=1).max() < 0.1
    with pytest.raises(InputError, match="--rows"):
        make_row_capture("spiral", 16, 0)


def test_gt_depth_rows_supply_their_ground_truth() -> None:
    plain, _ = make_row_capture("j2", 16, 0)
    exact, _ = make_row_capture("j2", 16, 0, gt_depth=True)
    assert all(p.depth is None for p in plain.panoramas)
    assert all(p.depth is not None and np.array_equal(p.depth, p.depth_gt) for p in exact.panoramas)


def test_novel_poses_are_at_the_centre_and_20_to_30_cm_away() -> None:
    cap, _ = make_row_capture("j2", 16, 0)
    yaw, trans = novel_poses(cap, 0)
    centres = np.array([p.world_from_cam_gt[:3, 3] for p in cap.panoramas])
    assert all(np.allclose(p[:3, 3], centres.mean(0)) for p in yaw)
    assert all(0.2 <= np.min(np.linalg.norm(centres - p[:3, 3], axis=1)) <= 0.3 for p in trans)


def test_one_row_end_to_end() -> None:
    # oracle poses, refinement off: the ATE is then exactly the oracle's (zero)
    row = run_row("j0", "fast", 32, "oracle", 0, [*TINY, "splat.pose_refine.mode=off"], eval_height=16)
    assert row["regime"] == row["gt_regime"] == "pure_rotation"
    assert row["coverage_min"] > 0.98 and 0 < row["captured_min"] <= row["captured_mean"]
    assert row["yaw_psnr"] > 0 and row["trans_psnr"] > 0 and row["ate_m"] < 1e-6
    lines = table([row, {"row": "mesh", "preset": "fast", "skipped": "no data"}]).splitlines()
    assert len(lines) == 4 and "pure_rotation" in lines[2] and "no data" in lines[3]
