"""Tests of the real-photo comparison helpers (panoimager_ros/eval/bench_real_colmap.py)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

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
