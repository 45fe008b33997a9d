"""prior/layout_walls.py: the walls swept as one vertical facet per azimuth sector."""

from __future__ import annotations

import math

import numpy as np
import pytest

from panoimager_ros.core.errors import ConfigError, InputError
from panoimager_ros.geometry.erp import dir_to_pixel, erp_directions
from panoimager_ros.prior.layout_walls import (
    LayoutWallsConfig,
    WallFacet,
    WallFacets,
    _erp_pixel,
    _wrapped_span,
    sector_axes,
    sweep_layout_walls,
)
from panoimager_ros.synthetic.scenes import make_capture
from panoimager_ros.synthetic.trajectories import TrajectoryKind

CFG = LayoutWallsConfig()  # swept at 256 rows, as in the product


@pytest.fixture(scope="module")
def scan():
    """A procedural room turned in place with 10 cm of wobble (at 256 rows, 5 cm leaves some sectors below min_contrast) (GT poses), and its walls swept."""
    cap = make_capture(TrajectoryKind.ROTATION, num_panos=4, height=256, seed=0, jitter=0.10)
    poses = [np.asarray(p.world_from_cam_gt, np.float64) for p in cap.panoramas]
    return cap, poses, sweep_layout_walls([p.image for p in cap.panoramas], poses, 2.0, CFG)


def _wall_band_ratio(cap, poses, walls: WallFacets, height: int = 64) -> list[float]:
    """Per panorama, the median over the walls' band of facet depth / GT depth (rays that meet a facet)."""
    out = []
    for p, pose in zip(cap.panoramas, poses):
        gt = p.depth_gt[:: p.depth_gt.shape[0] // height, :: p.depth_gt.shape[1] // (2 * height)].ravel()
        dirs = (erp_directions(height, 2 * height).astype(np.float64) @ pose[:3, :3].T).reshape(-1, 3)
        t, met = walls.ray_depth(pose[:3, 3], dirs)
        band = met & (np.abs(dirs @ walls.up) < math.sin(math.radians(30))) & (gt > 0)
        out.append(float(np.median(t[band] / gt[band])))
    return out


def test_a_wobbling_scan_finds_its_walls(scan) -> None:
    cap, poses, walls = scan
    assert walls.why is None and [f.sector for f in walls.facets] == list(range(CFG.sectors))
    assert len(walls.accepted()) >= CFG.sectors - 1, [f.as_dict() for f in walls.facets]
    ratios = _wall_band_ratio(cap, poses, walls)
    assert all(0.85 < r < 1.15 for r in ratios), ratios  # furniture stands in front of some walls
    for f in walls.accepted():
        assert f.score >= CFG.min_zncc and f.contrast >= CFG.min_contrast and abs(float(f.normal @ walls.up)) < 1e-9
    d = walls.as_dict()
    assert d["sectors"] == CFG.sectors and d["accepted"] == len(walls.accepted()) and len(d["facets"]) == CFG.sectors


def test_without_a_baseline_no_facet_is_accepted(scan) -> None:
    cap, poses, _ = scan
    centre = np.mean([p[:3, 3] for p in poses], axis=0)
    pinned = [p.copy() for p in poses]
    for p in pinned:
        p[:3, 3] = centre  # every candidate warps alike
    images = [p.image for p in cap.panoramas]
    skipped = sweep_layout_walls(images, pinned, 2.0, CFG)
    assert skipped.facets == [] and "min_parallax_px" in (skipped.why or "") and skipped.accepted() == []
    swept = sweep_layout_walls(images, pinned, 2.0, LayoutWallsConfig(min_parallax_px=0.0))
    assert len(swept.facets) == CFG.sectors and swept.accepted() == []
    assert all(f.why and "min_parallax_px" not in f.why for f in swept.facets)


def _facets(distances: list[float | None]) -> WallFacets:
    up = np.array([0.0, 0.0, 1.0])
    a1, a2 = sector_axes(up)
    k = len(distances)
    facets = [WallFacet(i, math.cos(2 * math.pi * i / k) * a1 + math.sin(2 * math.pi * i / k) * a2, d, 0.9, 0.3)
              for i, d in enumerate(distances)]
    return WallFacets(up, np.zeros(3), a1, a2, k, facets)


def test_ray_depth_meets_the_sector_facet_and_nothing_else() -> None:
    walls = _facets([2.0, 3.0, None, 1.0])
    a1, a2 = walls.a1, walls.a2
    origin = np.array([0.1, -0.2, 0.3])  # off the centre: the hit is measured from the ray's own origin
    tilt = math.radians(20)
    dirs = np.stack([a1, a2, -a1, -a2, math.cos(tilt) * a1 + math.sin(tilt) * walls.up, walls.up])
    t, met = walls.ray_depth(origin, dirs)
    assert met.tolist() == [True, True, False, True, True, False]  # sector 2 unaccepted; straight up never meets
    assert t[0] == pytest.approx(2.0 - origin @ a1)
    assert t[1] == pytest.approx(3.0 - origin @ a2)
    assert t[3] == pytest.approx(1.0 + origin @ a2)
    assert t[4] == pytest.approx((2.0 - origin @ a1) / math.cos(tilt))
    t2, met2 = walls.scaled(2.0).ray_depth(2 * origin, dirs)
    assert np.array_equal(met2, met) and np.allclose(t2[met], 2 * t[met])


def test_sector_of_centres_the_sectors_on_their_middles() -> None:
    walls = _facets([1.0] * 8)
    for k in range(8):
        for off in (-0.99, 0.0, 0.99):  # within half a sector of the middle
            phi = 2 * math.pi * (k + 0.5 * off) / 8
            d = math.cos(phi) * walls.a1 + math.sin(phi) * walls.a2 + 0.3 * walls.up
            assert int(walls.sector_of(d[None])[0]) == k


def test_erp_pixel_matches_the_reference_projection() -> None:
    """The sweep's float32 projection against ``geometry.erp.dir_to_pixel`` (any length, u modulo W)."""
    rng = np.random.default_rng(0)
    local = rng.normal(size=(40, 50, 3)) * rng.uniform(0.1, 30.0, size=(40, 50, 1))
    u, v = _erp_pixel(local.astype(np.float32), 128)
    u_ref, v_ref = dir_to_pixel(local, 256, 128)
    du = np.mod(u - u_ref + 128, 256) - 128
    assert u.dtype == np.float32 and np.abs(du).max() < 1e-3 and np.abs(v - v_ref).max() < 1e-3


def test_wrapped_span_is_the_shortest_run_modulo_the_width() -> None:
    used = np.zeros(20, bool)
    used[[18, 19, 0, 1]] = True
    assert _wrapped_span(used, 1).tolist() == [17, 18, 19, 0, 1, 2]
    used = np.zeros(20, bool)
    used[5:9] = True
    assert _wrapped_span(used, 0).tolist() == [5, 6, 7, 8]


def test_bad_input_names_what_was_expected(scan) -> None:
    cap, poses, _ = scan
    with pytest.raises(InputError, match="two or more panoramas"):
        sweep_layout_walls([cap.panoramas[0].image], poses[:1], 2.0, CFG)
    with pytest.raises(InputError, match="reference distance"):
        sweep_layout_walls([p.image for p in cap.panoramas], poses, float("nan"), CFG)


@pytest.mark.parametrize("key, bad", [("sectors", 2), ("yaw_steps", 2), ("zncc_window", 6), ("height", 8),
                                      ("max_elevation_deg", 90.0), ("max_yaw_deg", 75.0), ("near", 1.5),
                                      ("enabled", 1), ("min_zncc", float("nan")), ("min_parallax_px", -1.0)])
def test_config_is_validated(key, bad) -> None:
    with pytest.raises(ConfigError, match=f"layout_walls.{key}"):
        LayoutWallsConfig(**{key: bad})
