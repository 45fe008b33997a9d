"""Tests of the real-photo comparison helpers (panoimager_ros/eval/bench_real_colmap.py)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from panoimager_ros.core.errors import InputError
from panoimager_ros.core.types import Panorama
from panoimager_ros.eval.bench_real_colmap import agreement, main, pair_errors
from panoimager_ros.geometry.se3 import axis_angle_to_matrix, make_pose


def _panos(gt: list[np.ndarray]) -> list[Panorama]:
    return [Panorama(np.zeros((8, 16, 3), np.uint8), index=k, world_from_cam_gt=g) for k, g in enumerate(gt)]


def test_pair_errors_skip_unregistered_and_are_gauge_free() -> None:
    gt = [make_pose(axis_angle_to_matrix([0, 0.3 * k, 0]), np.array([k, 0.0, 0.5 * k])) for k in range(3)]
    world = make_pose(axis_angle_to_matrix([0.2, -1.0, 0.4]), np.array([3.0, 1.0, 2.0]))
    est = [world @ g for g in gt]
    est[1] = None
    rot, tdir = pair_errors(est, _panos(gt))
    assert len(rot) == len(tdir) == 1 and rot[0] < 1e-6 and tdir[0] < 1e-4
    bad = [world @ g for g in gt]
    bad[2] = bad[2] @ make_pose(axis_angle_to_matrix([0, np.radians(10.0), 0]), np.zeros(3))
    rot, _ = pair_errors(bad, _panos(gt))
    assert max(rot) == pytest.approx(10.0, abs=1e-6)


def test_agreement_compares_common_pairs_only() -> None:
    a = [make_pose(axis_angle_to_matrix([0, 0.5 * k, 0]), np.zeros(3)) for k in range(3)]
    b = [a[0], a[1], None]
    assert agreement(a, b) == pytest.approx(0.0, abs=1e-6)
    assert agreement(a, [a[0], None, None]) is None


def test_main_skips_absent_sets(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    main(["--data", str(tmp_path), "--no-colmap"])
    out = capsys.readouterr().out
    assert "zind: skipped" in out and "chester: skipped" in out


def test_score_tum_reads_poses_in_file_name_order(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A refine output's poses.tum is in file-name order; the CSV is not: the GT is sorted to match."""
    import cv2

    from panoimager_ros.eval.bench_real import zind_world_from_cam
    from panoimager_ros.eval.bench_real_colmap import score_tum
    from panoimager_ros.io.tum import write_tum

    (tmp_path / "panos").mkdir()
    rows = [("b", 0.0, 0.0, 10.0), ("a", 1.5, 0.2, 40.0), ("c", -1.0, 2.0, 95.0)]  # CSV order != name order
    lines = ["complete_room,partial_room,pano,label,primary,x_m,y_m,yaw_deg,cam_height_m,ceiling_height_m,image"]
    for name, x, y, yaw in rows:
        cv2.imwrite(str(tmp_path / "panos" / f"{name}.jpg"), np.zeros((8, 16, 3), np.uint8))
        lines.append(f"r,p,{name},l,False,{x},{y},{yaw},1.4,2.3,panos/{name}.jpg")
    (tmp_path / "poses_metric.csv").write_text("\n".join(lines) + "\n")
    by_name = sorted(rows)
    poses = [zind_world_from_cam(x, y, yaw, 1.4) for _, x, y, yaw in by_name]
    write_tum(tmp_path / "poses.tum", [0.0, 1.0, 2.0], poses)
    score_tum(tmp_path, tmp_path / "poses.tum")
    assert "rotation error max 0.00 median 0.00" in capsys.readouterr().out
    write_tum(tmp_path / "poses.tum", [0.0, 1.0, 2.0], [zind_world_from_cam(x, y, yaw, 1.4) for _, x, y, yaw in rows])
    score_tum(tmp_path, tmp_path / "poses.tum")  # CSV order is the wrong order: large errors
    assert "rotation error max 0.00" not in capsys.readouterr().out
    some = tmp_path / "some"  # refine read a folder of "a" and "c" only: the GT is those rows
    some.mkdir()
    for name in ("a", "c"):
        (some / f"{name}.jpg").symlink_to(tmp_path / "panos" / f"{name}.jpg")
    write_tum(tmp_path / "two.tum", [0.0, 1.0], [poses[0], poses[2]])
    score_tum(tmp_path, tmp_path / "two.tum", some)
    assert "rotation error max 0.00 median 0.00" in capsys.readouterr().out
    write_tum(tmp_path / "two.tum", [0.0, 1.0], [poses[0], poses[1]])  # "b" is not in the folder
    score_tum(tmp_path, tmp_path / "two.tum", some)
    assert "rotation error max 0.00" not in capsys.readouterr().out
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="expected some of the ZInD photos"):
        score_tum(tmp_path, tmp_path / "two.tum", tmp_path / "empty")
    with pytest.raises(InputError, match="expected the folder"):
        score_tum(tmp_path, tmp_path / "two.tum", tmp_path / "absent")


def test_seed_spread_is_the_largest_disagreement_between_runs() -> None:
    from panoimager_ros.eval.bench_real_colmap import seed_spread

    a = [make_pose(axis_angle_to_matrix([0, 0.5 * k, 0]), np.zeros(3)) for k in range(3)]
    moved = [a[0], a[1], a[2] @ make_pose(axis_angle_to_matrix([0, np.radians(7.0), 0]), np.zeros(3))]
    assert seed_spread([a, a, [a[0], None, None]]) == pytest.approx(0.0, abs=1e-6)
    assert seed_spread([a, moved, a]) == pytest.approx(7.0, abs=1e-6)
    assert seed_spread([[a[0], None, None], [None, a[1], None]]) is None  # no pair registered twice


def test_seeds_mode_skips_absent_sets(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    main(["--data", str(tmp_path), "--seeds", "0", "1"])
    out = capsys.readouterr().out
    assert "zind: skipped" in out and "chester: skipped" in out


def test_loops_text_counts_the_closed_loops_and_names_the_worst() -> None:
    """'closed/checked (largest error)', and 'none formed' when no triplet had all three pairs."""
    from panoimager_ros.eval.bench_real_colmap import loops_text

    assert loops_text([]) == "none formed"
    loops = [{"panoramas": [0, 1, 2], "error_deg": 0.4, "ok": True},
             {"panoramas": [0, 1, 3], "error_deg": 7.6, "ok": False},
             {"panoramas": [0, 2, 3], "error_deg": 1.25, "ok": True}]
    assert loops_text(loops) == "2/3 (7.60)"
