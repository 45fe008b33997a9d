"""Tests of the COLMAP baseline: conventions, pose recovery, and end-to-end runs on tiny scenes."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

pycolmap = pytest.importorskip("pycolmap")

from panoimager_ros.core.errors import ConfigError, InputError  # noqa: E402
from panoimager_ros.core.types import Panorama  # noqa: E402
from panoimager_ros.eval.colmap_baseline import (  # noqa: E402
    ColmapConfig,
    ColmapMode,
    ColmapResult,
    RegisteredImage,
    _chart_rig_config,
    _pose_from_rigid,
    pano_poses_from_images,
    result_ate,
    run_colmap_baseline,
)
from panoimager_ros.eval.metrics import rotation_error_deg  # noqa: E402
from panoimager_ros.geometry.charts import ChartConfig, chart_rotations  # noqa: E402
from panoimager_ros.geometry.se3 import (  # noqa: E402
    axis_angle_to_matrix,
    invert_pose,
    make_pose,
    matrix_to_quat_wxyz,
    quat_wxyz_to_xyzw,
)
from panoimager_ros.synthetic.scenes import make_capture  # noqa: E402
from panoimager_ros.synthetic.trajectories import TrajectoryKind  # noqa: E402


@pytest.fixture(scope="module")
def orbit256() -> list[Panorama]:
    return make_capture(TrajectoryKind.ORBIT, num_panos=3, height=256).panoramas


@pytest.fixture(scope="module")
def orbit128() -> list[Panorama]:
    return make_capture(TrajectoryKind.ORBIT, num_panos=3, height=128).panoramas


def _check_well_formed(res: ColmapResult, n: int, mode: ColmapMode) -> None:
    assert isinstance(res, ColmapResult) and res.mode is mode
    assert len(res.world_from_cam) == n and len(res.registered) == n
    assert res.registered_fraction == pytest.approx(sum(res.registered) / n)
    assert res.time_s > 0 and res.num_points3d >= 0 and res.num_images > 0
    for pose in res.world_from_cam:
        if pose is not None:
            assert pose.shape == (4, 4) and np.all(np.isfinite(pose))
            np.testing.assert_allclose(pose[:3, :3] @ pose[:3, :3].T, np.eye(3), atol=1e-9)
            np.testing.assert_allclose(pose[3], [0, 0, 0, 1])
    if res.registered_fraction == 0:
        assert res.error is not None and res.num_points3d == 0


def _check_accurate(res: ColmapResult, panos: list[Panorama]) -> None:
    """All registered, centres within 1% of the ~1 m orbit after Sim(3), rotations within 1 deg."""
    assert res.error is None and res.registered_fraction == 1.0 and res.num_points3d > 0
    a = result_ate(res, panos)
    assert a is not None and a.degenerate is None
    assert a.rmse < 0.01
    rel = rotation_error_deg(res.world_from_cam, [p.world_from_cam_gt for p in panos])
    assert rel.max() < 1.0


# ------------------------------------------------------------- conventions

def test_pose_from_rigid_reads_matrix_not_quaternion_order() -> None:
    r = axis_angle_to_matrix(np.array([0.3, -0.2, 0.9]))
    t = np.array([1.0, -2.0, 0.5])
    rigid = pycolmap.Rigid3d(pycolmap.Rotation3d(r), t.reshape(3, 1))
    np.testing.assert_allclose(_pose_from_rigid(rigid), make_pose(r, t), atol=1e-12)
    # pycolmap's quaternion is scalar-last (x, y, z, w): documented in the module, checked here.
    q = np.asarray(rigid.rotation.quat)
    expected = quat_wxyz_to_xyzw(matrix_to_quat_wxyz(r))
    assert np.allclose(q, expected, atol=1e-9) or np.allclose(q, -expected, atol=1e-9)
    # Rigid3d.inverse() is our invert_pose.
    np.testing.assert_allclose(_pose_from_rigid(rigid.inverse()), invert_pose(make_pose(r, t)), atol=1e-12)


def test_chart_rig_config_rotations() -> None:
    cfg = ChartConfig(size=32)
    rig = _chart_rig_config(cfg)
    rots = chart_rotations(cfg)
    assert len(rig.cameras) == cfg.num_charts
    assert rig.cameras[0].ref_sensor and not any(c.ref_sensor for c in rig.cameras[1:])
    for j in range(1, cfg.num_charts):
        cam_from_rig = _pose_from_rigid(rig.cameras[j].cam_from_rig)
        np.testing.assert_allclose(cam_from_rig[:3, :3], rots[j].T @ rots[0], atol=1e-9)
        np.testing.assert_allclose(cam_from_rig[:3, 3], 0.0, atol=1e-12)


def test_pano_poses_from_images_round_trip() -> None:
    rng = np.random.default_rng(0)
    rots = chart_rotations(ChartConfig(size=32))
    truth = [make_pose(axis_angle_to_matrix(rng.normal(size=3)), rng.normal(size=3)) for _ in range(3)]
    regs = []
    for p, world_from_pano in enumerate(truth[:2]):  # panorama 2 has no registered image
        for j in range(0, 18, 1 + p):  # panorama 0: 18 charts, panorama 1: 9 charts
            world_from_chart = world_from_pano @ make_pose(rots[j], np.zeros(3))
            regs.append(RegisteredImage(p, invert_pose(world_from_chart), rots[j].T))
    poses = pano_poses_from_images(regs, 3)
    for est, gt in zip(poses[:2], truth[:2]):
        np.testing.assert_allclose(est, gt, atol=1e-9)
    assert poses[2] is None
    assert pano_poses_from_images(regs, 3, min_images=10)[1] is None  # 9 charts < 10
    assert pano_poses_from_images([], 2) == [None, None]


def test_bad_inputs(orbit128: list[Panorama]) -> None:
    with pytest.raises(InputError, match="^panoramas: expected at least 2"):
        run_colmap_baseline(orbit128[:1])
    with pytest.raises(InputError, match="^mode:"):
        run_colmap_baseline(orbit128, mode="charts")  # type: ignore[arg-type]
    odd = Panorama(image=np.zeros((64, 128, 3), np.uint8))
    with pytest.raises(InputError, match="^panoramas: expected panoramas of one size"):
        run_colmap_baseline([orbit128[0], odd])
    with pytest.raises(ConfigError, match=r"config 'colmap\.num_threads'"):
        ColmapConfig(num_threads=0)
    with pytest.raises(ConfigError, match=r"config 'colmap\.chart_size'"):
        ColmapConfig(chart_size=4)


def test_result_ate_needs_three_registered(orbit128: list[Panorama]) -> None:
    poses = [p.world_from_cam_gt for p in orbit128]
    res = ColmapResult(mode=ColmapMode.CHARTS, registered_fraction=2 / 3, world_from_cam=[poses[0], None, poses[2]],
                       num_points3d=0, time_s=1.0)
    assert res.registered == [True, False, True]
    assert result_ate(res, orbit128) is None
    full = ColmapResult(mode=ColmapMode.CHARTS, registered_fraction=1.0, world_from_cam=poses, num_points3d=0,
                        time_s=1.0)
    assert result_ate(full, orbit128).rmse == pytest.approx(0.0, abs=1e-9)
    with pytest.raises(InputError, match="^panoramas: expected 3 panoramas"):
        result_ate(full, orbit128[:2])


# -------------------------------------------------------------- end to end

def test_charts_orbit_oversampled_small(orbit128: list[Panorama], tmp_path: Path) -> None:
    # 128-row panoramas give 64 px native charts (too few SIFT features): oversample to 128 px.
    res = run_colmap_baseline(orbit128, ColmapMode.CHARTS, workdir=tmp_path, cfg=ColmapConfig(chart_size=128))
    _check_well_formed(res, 3, ColmapMode.CHARTS)
    assert res.num_images == 3 * 18
    _check_accurate(res, orbit128)
    assert (tmp_path / "database.db").exists()  # workdir is kept


def test_charts_orbit_native(orbit256: list[Panorama]) -> None:
    res = run_colmap_baseline(orbit256, ColmapMode.CHARTS)
    _check_well_formed(res, 3, ColmapMode.CHARTS)
    _check_accurate(res, orbit256)


def test_spherical_orbit(orbit256: list[Panorama]) -> None:
    res = run_colmap_baseline(orbit256, ColmapMode.SPHERICAL)
    _check_well_formed(res, 3, ColmapMode.SPHERICAL)
    assert res.num_images == 3
    _check_accurate(res, orbit256)  # also checks pycolmap's panorama frame == our ERP frame


def test_panorama_rig_runs(orbit256: list[Panorama]) -> None:
    # pycolmap's masked 12-camera rig may split this tiny capture into several models: well-formed only.
    res = run_colmap_baseline(orbit256, ColmapMode.PANORAMA)
    _check_well_formed(res, 3, ColmapMode.PANORAMA)
    assert res.num_images == 3 * 12


def test_rotation_only_capture_fails_to_initialise() -> None:
    # Verified repeatable (3 runs, and at 256 rows in all modes): ~1 cm baselines give no initial pair.
    panos = make_capture(TrajectoryKind.ROTATION, num_panos=3, height=128).panoramas
    res = run_colmap_baseline(panos, ColmapMode.CHARTS, cfg=ColmapConfig(chart_size=128))
    _check_well_formed(res, 3, ColmapMode.CHARTS)
    assert res.registered_fraction == 0.0 and res.num_models == 0
    assert "no reconstruction" in res.error
