"""Tests of the pure helpers of panoimager_ros/eval/bench_real.py (synthetic input, no ../shared needed)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from panoimager_ros.core.errors import InputError
from panoimager_ros.core.types import PriorDiagnostics, PriorResult, ScaleKind
from panoimager_ros.eval import bench_real as br
from panoimager_ros.eval.metrics import rotation_error_deg
from panoimager_ros.geometry.erp import dir_to_lonlat, erp_directions
from panoimager_ros.geometry.se3 import axis_angle_to_matrix, invert_pose, make_pose, transform_points

CSV = """complete_room,pano,x_m,y_m,yaw_deg,cam_height_m,image
r6,pano_2,-0.0041,0.1195,-359.4647,1.435,panos/a.jpg
r6,pano_3,0.5,-2.0,30.0,1.2,panos/b.jpg
"""


def zind_pixel_angles(p_floor: np.ndarray, t: np.ndarray, yaw_deg: float, cam_h: float):
    """ZInD's own projection (transformations.py): global point -> pano-local -> (azimuth, elevation)."""
    a = np.radians(yaw_deg)
    rot = np.array([[np.cos(a), np.sin(a)], [-np.sin(a), np.cos(a)]])  # to_global: local @ rot + t
    local_xy = (p_floor[:, :2] - t) @ rot.T  # inverse of row-vector local @ rot
    z = p_floor[:, 2] - cam_h
    rho = np.sqrt(np.sum(local_xy**2, axis=1) + z**2)
    return np.arctan2(-local_xy[:, 0], local_xy[:, 1]), np.arcsin(z / rho)


def test_parse_zind_csv_known_values() -> None:
    rows = br.parse_zind_csv(CSV)
    assert [r.name for r in rows] == ["pano_2", "pano_3"]
    assert rows[0].x_m == pytest.approx(-0.0041) and rows[0].yaw_deg == pytest.approx(-359.4647)
    assert rows[1].cam_height_m == pytest.approx(1.2) and rows[1].image == "panos/b.jpg"


def test_parse_zind_csv_rejects_bad_input() -> None:
    with pytest.raises(InputError, match="yaw_deg"):
        br.parse_zind_csv(CSV.replace("yaw_deg", "heading"))
    with pytest.raises(InputError, match="row 2"):
        br.parse_zind_csv(CSV.replace("30.0", "thirty"))
    with pytest.raises(InputError, match=r"^poses_metric\.csv:"):
        br.parse_zind_csv("")


def test_zind_pose_is_a_level_camera() -> None:
    pose = br.zind_world_from_cam(1.0, 2.0, 0.0, 1.5)
    np.testing.assert_allclose(np.linalg.det(pose[:3, :3]), 1.0, atol=1e-12)
    np.testing.assert_allclose(pose[:3, 3], [-1.0, 2.0, 1.5])  # floor plan un-mirrored by x -> -x
    np.testing.assert_allclose(pose[:3, :3] @ [0, 0, 1], [0, 1, 0], atol=1e-12)  # yaw 0 looks along +y
    np.testing.assert_allclose(pose[:3, :3] @ [0, 1, 0], [0, 0, -1], atol=1e-12)  # optical down = world down


@pytest.mark.parametrize("yaw_deg", [0.0, 37.0, -325.4957, 181.0])
def test_zind_pose_reproduces_zind_projection(yaw_deg: float) -> None:
    """A floor-plan point seen through our pose lands at ZInD's own azimuth / elevation (same pixel)."""
    rng = np.random.default_rng(1)
    t, cam_h = np.array([0.7, -1.3]), 1.435
    pts = np.column_stack([rng.uniform(-5, 5, (50, 2)) + t, rng.uniform(0.0, 2.5, 50)])
    theta, phi = zind_pixel_angles(pts, t, yaw_deg, cam_h)
    world = pts * np.array([-1.0, 1.0, 1.0])  # our world = floor plan with x -> -x
    cam = transform_points(invert_pose(br.zind_world_from_cam(t[0], t[1], yaw_deg, cam_h)), world)
    lon, lat = dir_to_lonlat(cam / np.linalg.norm(cam, axis=1, keepdims=True))
    np.testing.assert_allclose(np.angle(np.exp(1j * (lon - theta))), 0.0, atol=1e-9)
    np.testing.assert_allclose(lat, phi, atol=1e-9)


def test_pair_index_matches_rotation_error_order() -> None:
    n = 4
    pairs = [(i, j) for i in range(n) for j in range(i + 1, n)]
    assert [br.pair_index(n, i, j) for i, j in pairs] == list(range(len(pairs)))
    rng = np.random.default_rng(0)
    est = [make_pose(axis_angle_to_matrix(rng.normal(size=3)), np.zeros(3)) for _ in range(n)]
    gt = [e.copy() for e in est]
    gt[3] = make_pose(axis_angle_to_matrix(np.array([0.0, 0.0, 0.1])) @ est[3][:3, :3], np.zeros(3))
    err = rotation_error_deg(est, gt)
    assert err[br.pair_index(n, 2, 3)] == pytest.approx(np.degrees(0.1))
    assert err[br.pair_index(n, 0, 1)] == pytest.approx(0.0, abs=1e-6)
    with pytest.raises(InputError, match="^pair:"):
        br.pair_index(n, 2, 2)


def test_translation_direction_error_is_gauge_free() -> None:
    rng = np.random.default_rng(2)
    gi = make_pose(axis_angle_to_matrix(rng.normal(size=3)), rng.normal(size=3))
    gj = make_pose(axis_angle_to_matrix(rng.normal(size=3)), rng.normal(size=3))
    sim = make_pose(axis_angle_to_matrix(rng.normal(size=3)), rng.normal(size=3))

    def moved(p: np.ndarray) -> np.ndarray:  # world change of 3x scale then a rigid motion
        q = p.copy()
        q[:3, 3] *= 3.0
        return sim @ q

    assert br.translation_direction_error_deg(moved(gi), moved(gj), gi, gj) == pytest.approx(0.0, abs=1e-5)
    flipped = gi.copy()
    flipped[:3, 3] = 2 * gj[:3, 3] - gi[:3, 3]  # same rotation, centre mirrored through j
    assert br.translation_direction_error_deg(flipped, gj, gi, gj) == pytest.approx(180.0, abs=1e-5)
    assert br.translation_direction_error_deg(gi, gi, gi, gj) is None


def test_md_table_shape_and_cells() -> None:
    text = br.md_table(["a", "b", "c"], [[1.23456, None, "x|y"], [2, 3.0, "z"]])
    lines = text.splitlines()
    assert len(lines) == 4 and lines[1] == "|---|---|---|"
    assert lines[2] == "| 1.235 | - | x/y |"
    assert all(line.count("|") == 4 for line in lines)


def _result(conf: list[np.ndarray], depth: list[np.ndarray]) -> PriorResult:
    return PriorResult([], [np.eye(4)] * len(conf), ScaleKind.UP_TO_SCALE, PriorDiagnostics(), depth, conf)


def test_confident_fraction_and_nadir_height() -> None:
    h, cam_h = 32, 1.3
    dirs = erp_directions(h, 2 * h)
    down = dirs[..., 1]
    depth = np.where(down > 0.05, cam_h / np.maximum(down, 1e-6), 5.0).astype(np.float32)  # floor at 1.3 below
    conf = np.zeros((h, 2 * h), np.float32)
    conf[h // 2:] = 1.0
    res = _result([conf, np.ones_like(conf)], [depth, depth])
    assert br.confident_fraction(res) == pytest.approx(0.75)
    assert br.nadir_height(res) == pytest.approx(cam_h, rel=1e-5)
    assert br.nadir_height(_result([np.zeros_like(conf)], [depth])) is None
    assert br.confident_fraction(_result([], [])) is None


def test_load_erp_downsamples_to_2to1(tmp_path: Path) -> None:
    import cv2

    img = np.zeros((40, 80, 3), np.uint8)
    img[:, :40, 2] = 255  # left half red in BGR
    cv2.imwrite(str(tmp_path / "p.png"), img)
    small = br.load_erp(tmp_path / "p.png", 20)
    assert small.shape == (20, 40, 3) and small[10, 5, 0] == 255 and small[10, 35, 0] == 0  # RGB order
    assert br.load_erp(tmp_path / "p.png", 100).shape == (40, 80, 3)  # never upsampled
    with pytest.raises(InputError, match=r"missing\.png: expected a readable image file"):
        br.load_erp(tmp_path / "missing.png", 20)


def test_main_skips_absent_folders(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    br.main(["--data", str(tmp_path), "--which", "zind", "mesh", "chester"])
    out = capsys.readouterr().out
    assert out.count("skipped") == 3
