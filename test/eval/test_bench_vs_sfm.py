"""The paired time-to-map bench: its ratio, and our side's timing row."""

from __future__ import annotations

import pytest

from panoimager_ros.eval import bench_vs_sfm as B

TINY = ["max_pano_height=32", "charts.size=16", "completion.num_targets=2", "completion.size=16",
        "completion.pano_height=16", "splat.iterations=4", "splat.init_budget=300", "splat.max_gaussians=600",
        "output.render_height=16"]


def test_summary_pairs_the_means() -> None:
    rows = [{"which": "ours", "wall_s": 10.0, "cpu_s": 18.0}, {"which": "colmap", "wall_s": 20.0, "cpu_s": 30.0},
            {"which": "ours", "wall_s": 14.0, "cpu_s": 22.0}, {"which": "colmap", "wall_s": 20.0, "cpu_s": 34.0}]
    s = B.summary(rows)
    assert s["ours_wall_s"] == pytest.approx(12.0) and s["colmap_cpu_s"] == pytest.approx(32.0)
    assert s["ratio_wall"] == pytest.approx(0.6)


def test_our_side_times_the_whole_pipeline_and_counts_the_registered() -> None:
    r = B.run_ours("fast", "line", 3, 32, TINY)
    assert r["wall_s"] > 0 and r["registered"] == 3
    assert {"prior", "splat"} <= set(r["stages_s"])
