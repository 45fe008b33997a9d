"""prior/layout_planes.py: the floor and ceiling swept as whole planes."""

from __future__ import annotations

import numpy as np
import pytest

from panoimager_ros.core.errors import ConfigError, InputError
from panoimager_ros.prior.layout_planes import (
    LayoutPlanesConfig,
    PlaneSide,
    scan_up,
    sweep_layout_planes,
    zncc_masked,
)
from panoimager_ros.synthetic.scenes import make_capture
from panoimager_ros.synthetic.trajectories import TrajectoryKind

CFG = LayoutPlanesConfig(height=128)


def _scan(jitter: float):
    cap = make_capture(TrajectoryKind.ROTATION, num_panos=4, height=128, seed=0, jitter=jitter)
    return [p.image for p in cap.panoramas], [np.asarray(p.world_from_cam_gt) for p in cap.panoramas], cap


def _gt_distance(cap, rows: slice) -> float:
    """Mean over panoramas of the median ray depth straight down (or up): the plane's distance from the centre."""
    return float(np.mean([np.median(p.depth_gt[rows]) for p in cap.panoramas]))


def test_a_wobbling_scan_finds_its_floor_and_ceiling() -> None:
    images, poses, cap = _scan(0.05)
    planes = sweep_layout_planes(images, poses, 2.0, CFG)
    got = {p.side: p for p in planes.planes}
    assert set(got) == {PlaneSide.FLOOR, PlaneSide.CEILING}
    floor, ceiling = _gt_distance(cap, slice(-2, None)), _gt_distance(cap, slice(0, 2))
    assert got[PlaneSide.FLOOR].distance == pytest.approx(floor, rel=0.06), got[PlaneSide.FLOOR]
    assert got[PlaneSide.CEILING].distance == pytest.approx(ceiling, rel=0.06), got[PlaneSide.CEILING]
    assert all(p.score >= CFG.min_zncc and p.contrast >= CFG.min_contrast and p.why is None for p in planes.planes)
    assert np.allclose(planes.up, scan_up(poses)) and planes.as_dict()["floor"]["distance"] > 0


def test_without_a_baseline_no_plane_is_accepted() -> None:
    images, poses, _ = _scan(0.05)
    centre = np.mean([p[:3, 3] for p in poses], axis=0)
    pinned = [p.copy() for p in poses]
    for p in pinned:
        p[:3, 3] = centre  # the pure rotation the prior declared: every candidate warps alike
    planes = sweep_layout_planes(images, pinned, 2.0, CFG)  # skipped: no baseline
    assert planes.accepted() == [] and all("min_parallax_px" in (p.why or "") for p in planes.planes)
    swept = sweep_layout_planes(images, pinned, 2.0, LayoutPlanesConfig(height=128, min_parallax_px=0.0))
    assert swept.accepted() == [] and all(p.why and "min_parallax_px" not in p.why for p in swept.planes)


def test_depth_maps_hold_the_accepted_planes_in_their_caps() -> None:
    from panoimager_ros.prior.layout_planes import LayoutPlane, LayoutPlanes

    up = np.array([0.0, -1.0, 0.0])  # the optical frame's -y
    planes = LayoutPlanes(up, np.zeros(3), [LayoutPlane(PlaneSide.FLOOR, 1.5, 0.9, 0.5),
                                             LayoutPlane(PlaneSide.CEILING, None, 0.3, 0.0, "no texture")])
    pose = np.eye(4)
    pose[:3, 3] = [0.1, -0.2, 0.0]  # 0.2 above the centre: the floor 1.7 below this panorama
    (depth,) = planes.depth_maps([pose], 32, 50.0)
    assert depth.shape == (32, 64)
    assert depth[-1].min() == pytest.approx(1.7, rel=0.01)  # straight down (the last row, ~3 deg off)
    assert np.all(depth[:16] == 0.0)  # no ceiling accepted; the horizon and above hold nothing
    low = np.degrees(np.arcsin(np.abs(_erp_rows_sin(32))))
    assert np.all(depth[(low < 49.0)] == 0.0) and np.all(depth[-4:] > 0.0)


def _erp_rows_sin(h: int) -> np.ndarray:  # (h, 1) sin(latitude) of each ERP row's centre
    return np.sin(np.pi / 2 - (np.arange(h) + 0.5) / h * np.pi)[:, None] * np.ones((1, 2 * h))


def test_scan_up_is_the_optical_minus_y() -> None:
    yaw = np.eye(4)
    yaw[:3, :3] = [[0, 0, 1], [0, 1, 0], [-1, 0, 0]]  # a turn about the optical y axis keeps "up"
    assert np.allclose(scan_up([np.eye(4), yaw]), [0.0, -1.0, 0.0])


def test_zncc_masked_is_one_for_a_copy_and_minus_one_for_a_negative() -> None:
    rng = np.random.default_rng(0)
    a = rng.random((20, 30)).astype(np.float32)
    valid = np.ones_like(a, dtype=bool)
    valid[:, :10] = False
    z, ok = zncc_masked(a, a * 0.5 + 0.2, valid, 5)  # ZNCC ignores gain and offset
    assert ok[2:-2, 12:-2].all() and not ok[:, :8].any()  # inside the valid part, away from the borders
    assert np.allclose(z[ok], 1.0, atol=1e-3)
    z2, ok2 = zncc_masked(a, 1.0 - a, valid, 5)
    assert np.allclose(z2[ok2], -1.0, atol=1e-3)


@pytest.mark.parametrize("key, bad", [("height", 2), ("zncc_window", 6), ("min_elevation_deg", 95.0),
                                      ("near", 1.5), ("enabled", 1), ("min_zncc", float("nan")),
                                      ("min_parallax_px", -1.0)])
def test_config_is_validated(key, bad) -> None:
    with pytest.raises(ConfigError, match=f"layout_planes.{key}"):
        LayoutPlanesConfig(**{key: bad})


def test_bad_input_is_named() -> None:
    images, poses, _ = _scan(0.05)
    with pytest.raises(InputError, match="layout planes"):
        sweep_layout_planes(images[:1], poses[:1], 2.0, CFG)
    with pytest.raises(InputError, match="reference distance"):
        sweep_layout_planes(images, poses, 0.0, CFG)
