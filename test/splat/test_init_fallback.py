"""Tests of panoimager_ros/splat/init_fallback.py: every direction of every input starts covered."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch

from panoimager_ros.core.config import make_config
from panoimager_ros.core.errors import ConfigError
from panoimager_ros.geometry.charts import decompose
from panoimager_ros.pipeline.run import prepare_panoramas
from panoimager_ros.pipeline.stages import prior_stage, train_views
from panoimager_ros.prior.layout_walls import WallFacet, WallFacets, sector_axes
from panoimager_ros.splat.config import SplatConfig
from panoimager_ros.splat.densify import DensifyPolicy, DensifyState
from panoimager_ros.splat.erp_render import render_erp
from panoimager_ros.splat.init_fallback import FallbackKind, InitFallback, fallback_points
from panoimager_ros.splat.model import GaussianModel
from panoimager_ros.synthetic.scenes import make_capture
from panoimager_ros.synthetic.trajectories import TrajectoryKind

TINY = ["max_pano_height=32", "charts.size=24", "prior.consistency.enabled=false"]


def _views(capture, near_only: float):
    """Oracle views whose depth is confident only closer than ``near_only`` m (a weak-parallax prior)."""
    cfg = make_config("fast", overrides=TINY, prior="oracle")
    panos = prepare_panoramas(capture.panoramas, cfg.max_pano_height)
    charts = [c for p in panos for c in decompose(p.image, p.index, cfg.charts)]
    panos, charts, prior = prior_stage(panos, charts, cfg, lambda *a: None, {}, [])
    views = train_views(charts, prior, None)
    out = [dataclasses.replace(v, depth_conf=(v.depth_conf * (v.depth < near_only)).astype(np.float32)) for v in views]
    return out, prior.pano_world_from_cam


@pytest.fixture(scope="module")
def room():
    cap = make_capture(TrajectoryKind.ROTATION, num_panos=3, height=32, seed=0, jitter=0.05)
    return (cap, *_views(cap, near_only=1.8))


def _min_coverage(model: GaussianModel, poses, height: int = 16) -> float:
    worst = 1.0
    for pose in poses:
        with torch.no_grad():
            _, _, alpha = render_erp(model.means, model.quats_normalized, model.scales, model.opacities, model.colors,
                                     np.asarray(pose), height, 2 * height)
        worst = min(worst, float(np.mean(alpha >= 0.95)))
    return worst


def test_every_direction_is_covered_at_every_input_pose(room) -> None:
    _, views, poses = room
    with_fb = GaussianModel.init_from_views(views, 3000, seed=0, opacity=0.5, fallback=InitFallback())
    without = GaussianModel.init_from_views(views, 3000, seed=0, opacity=0.5, fallback=None)
    assert _min_coverage(with_fb, poses) == 1.0  # alpha >= 0.95 in every direction (no mask here)
    assert _min_coverage(without, poses) < 0.9  # the confident depth alone leaves the walls empty
    info = with_fb.init_info
    assert info["fallback"]["layout"] > 0 and info["fallback"]["propagated"] > 0
    assert sum(info["fallback"].values()) + info["n_confident"] == with_fb.num_gaussians


def test_views_keep_their_depth_and_confidence(room) -> None:
    """The fallback only seeds Gaussians: L_d / L_g / L_a still see the prior's confident depth alone."""
    _, views, _ = room
    before = [(v.depth.copy(), v.depth_conf.copy()) for v in views]
    GaussianModel.init_from_views(views, 1000, fallback=InitFallback())
    for v, (d, c) in zip(views, before):
        np.testing.assert_array_equal(v.depth, d)
        np.testing.assert_array_equal(v.depth_conf, c)


def test_layout_prior_is_closer_to_the_room_than_the_shell(room) -> None:
    cap, views, _ = room
    rng = np.random.default_rng(0)
    off_surface = {}
    for name, fb in (("layout", InitFallback(propagate_px=0)),
                     ("shell", InitFallback(propagate_px=0, layout=False, far_sphere=False))):
        pts, _, kinds = fallback_points(views, 0.5, fb, rng)
        off_surface[name] = float(np.median(np.abs(cap.scene.clearances(pts))))
        assert set(np.unique(kinds)) == {int(FallbackKind.LAYOUT if name == "layout" else FallbackKind.SHELL)}
    assert off_surface["layout"] < 0.7 * off_surface["shell"]


def _room_facets(cap, views) -> WallFacets:
    """The room's four walls as exact facets, one per sector, around the views' mean centre."""
    up = np.asarray(views[0].world_up, np.float64)
    a1, a2 = sector_axes(up)
    centre = np.mean([np.linalg.inv(v.cam_from_world)[:3, 3] for v in views], axis=0)
    lo, hi = np.asarray(cap.scene.shell.lo), np.asarray(cap.scene.shell.hi)
    facets = []
    for k in range(4):
        n = math.cos(k * math.pi / 2) * a1 + math.sin(k * math.pi / 2) * a2  # +-x or +-y
        wall = float(np.where(n > 0.5, hi, 0.0).sum() - np.where(n < -0.5, lo, 0.0).sum())  # n . X on the wall
        facets.append(WallFacet(k, n, wall - float(n @ centre), 0.9, 0.3))
    return WallFacets(up, centre, a1, a2, 4, facets)


def test_swept_wall_facets_replace_the_cylinder(room) -> None:
    cap, views, _ = room
    assert np.allclose(views[0].world_up, [0.0, 0.0, 1.0])  # the oracle's world is the room's (z up)
    fb = InitFallback(propagate_px=0)
    base, _, kinds = fallback_points(views, 0.5, fb, np.random.default_rng(0))
    pts, _, fkinds = fallback_points(views, 0.5, fb, np.random.default_rng(0), _room_facets(cap, views))
    facet = fkinds == int(FallbackKind.FACET)
    assert 0.3 < facet.mean() < 0.9 and len(pts) == len(base)  # the same pixels, the walls' now on a facet
    assert np.array_equal(fkinds[~facet], kinds[~facet])  # the rest as before (floor, ceiling, grazing rays)
    moved = ~facet & ~np.all(np.isclose(pts, base), axis=1)  # the floor / ceiling rays the near cylinder had cut short
    assert moved.any() and np.median(np.abs(cap.scene.clearances(pts[moved]))) < 0.5 * np.median(
        np.abs(cap.scene.clearances(base[moved])))
    off_facet = float(np.median(np.abs(cap.scene.clearances(pts[facet]))))
    off_cylinder = float(np.median(np.abs(cap.scene.clearances(base[facet]))))
    assert off_facet < 0.02 and off_facet < 0.2 * off_cylinder, (off_facet, off_cylinder)


def test_open_sky_goes_on_the_background_sphere() -> None:
    cap = make_capture(TrajectoryKind.LINE, num_panos=2, height=32, seed=0, outdoor=True, radius=2.0)
    views, _ = _views(cap, near_only=1e9)  # the sky has no depth at all
    fb = InitFallback()
    pts, _, kinds = fallback_points(views, 0.5, fb, np.random.default_rng(0))
    far = kinds == int(FallbackKind.FAR)
    assert far.mean() > 0.3
    centre = np.mean([p.world_from_cam_gt[:3, 3] for p in cap.panoramas], axis=0)
    conf = np.concatenate([v.depth[v.depth_conf >= 0.5] for v in views])
    assert np.linalg.norm(pts[far] - centre, axis=1).min() > 0.5 * fb.far_factor * np.median(conf)


def test_indoors_nothing_goes_to_the_background_sphere(room) -> None:
    _, views, _ = room
    _, _, kinds = fallback_points(views, 0.5, InitFallback(), np.random.default_rng(0))
    assert not (kinds == int(FallbackKind.FAR)).any()  # the ceiling was seen: it bounds the room


def test_far_gaussians_are_not_pruned_for_their_world_size() -> None:
    means = torch.tensor([[0.0, 0.0, 2.0], [0.0, 0.0, 2.0], [0.0, 0.0, 60.0]])
    scales = torch.tensor([[0.01] * 3, [0.5] * 3, [2.0] * 3])
    model = GaussianModel.from_activated(means, scales, torch.full((3,), 0.5), torch.full((3, 3), 0.5))
    state = DensifyState(scene_extent=2.0, scene_centre=torch.zeros(3))
    pruned = DensifyPolicy().prune_mask(model, state)
    assert pruned.tolist() == [False, True, False]  # 0.5 m at 2 m is huge; 2 m at 60 m is ~2 deg
    assert DensifyPolicy().prune_mask(model, DensifyState(scene_extent=2.0)).tolist() == [False, True, True]


def test_fallback_config_is_validated() -> None:
    cfg = SplatConfig()
    cfg.fallback.far_factor = 0.5
    with pytest.raises(ConfigError, match="fallback.far_factor"):
        cfg.validate()
    with pytest.raises(ConfigError, match="fallback.share"):
        dataclasses.replace(SplatConfig(), fallback=InitFallback(share=1.0)).validate()
