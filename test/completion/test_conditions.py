import dataclasses

import numpy as np
import pytest

from panoimager_ros.completion.conditions import (
    GateSample,
    TargetConditions,
    build_conditions,
    build_reference_clouds,
    pool_warps,
    sample_gate,
    see_through_mask,
)
from panoimager_ros.completion.config import CompletionConfig
from panoimager_ros.completion.targets import TargetCamera, sample_targets
from panoimager_ros.core.types import PriorResult
from panoimager_ros.geometry.se3 import invert_pose
from panoimager_ros.geometry.warp import WarpResult


def _target_like(cam_from_world, K, size):
    return TargetCamera(cam_from_world=cam_from_world, K=K, spline_index=0, height=size, width=size,
                        world_from_position=invert_pose(cam_from_world))


def _warp(depth, rgb, conf=1.0):
    h, w = depth.shape
    img = np.concatenate([np.broadcast_to(rgb, (h, w, 3)), np.full((h, w, 1), conf)], -1).astype(np.float32)
    mask = depth > 0
    return WarpResult(img * mask[..., None], depth.astype(np.float32), mask)


def test_target_at_an_input_chart_reproduces_it(small_capture):
    cap, charts, prior = small_capture
    chart, geo = charts[3], prior.charts[3]
    one = PriorResult(charts=[geo], pano_world_from_cam=prior.pano_world_from_cam[:1], scale=prior.scale,
                      diagnostics=prior.diagnostics)
    cfg = CompletionConfig(size=32)
    clouds = build_reference_clouds(cap.panoramas[:1], [chart], one, cfg)
    c = build_conditions(clouds, _target_like(geo.cam_from_world, geo.K, 32), 0, cfg)
    assert c.coverage > 0.4  # depth edges and see-through pixels of the 32 px chart are dropped
    np.testing.assert_allclose(c.warp_rgb[c.mask], chart.image[c.mask] / 255.0, atol=1e-6)
    np.testing.assert_allclose(c.warp_depth[c.mask], geo.depth[c.mask], rtol=1e-5)


def test_pooling_nearest_surface_wins_and_ties_blend():
    near = _warp(np.full((4, 4), 1.0), [1.0, 0.0, 0.0])
    far = _warp(np.full((4, 4), 2.0), [0.0, 0.0, 1.0])
    rgb, depth, _, _ = pool_warps([far, near], rel_tol=0.03)
    np.testing.assert_allclose(rgb[..., 0], 1.0)
    np.testing.assert_allclose(depth, 1.0)
    tie = _warp(np.full((4, 4), 1.01), [0.0, 1.0, 0.0])
    rgb, depth, _, _ = pool_warps([near, tie], rel_tol=0.03)
    np.testing.assert_allclose(rgb[..., :2], 0.5, atol=1e-3)
    np.testing.assert_allclose(depth, 1.005, atol=1e-4)


def test_see_through_pixels_are_dropped():
    d = np.full((5, 5), 1.0)
    d[2, 2] = 3.0  # far surface seen through a gap of the near one
    bad = see_through_mask(d, d > 0, 0.05)
    assert bad[2, 2] and bad.sum() == 1


def _noisy_prior(prior, sigma, seed=0):
    rng = np.random.default_rng(seed)
    depth = [d * np.exp(rng.normal(0.0, sigma, d.shape)).astype(np.float32) for d in prior.pano_depth]
    return dataclasses.replace(prior, pano_depth=depth)


def test_omega_decreases_with_depth_noise(small_capture):
    cap, charts, prior = small_capture
    cfg = CompletionConfig(size=32, num_targets=4, views_per_position=1)
    targets = sample_targets(prior.pano_world_from_cam, cfg)
    omegas = []
    for sigma in (0.0, 0.05, 0.2):
        clouds = build_reference_clouds(cap.panoramas, charts, _noisy_prior(prior, sigma), cfg)
        omegas.append(np.mean([build_conditions(clouds, t, i, cfg).omega_t for i, t in enumerate(targets)]))
    assert omegas[0] > omegas[1] > omegas[2]
    assert 0.0 <= omegas[2] and omegas[0] <= 1.0


def test_nan_and_zero_depth_are_masked(small_capture):
    cap, charts, prior = small_capture
    bad = [d.copy() for d in prior.pano_depth]
    for d in bad:
        d[:, : d.shape[1] // 2] = np.nan
        d[: d.shape[0] // 3] = 0.0
    cfg = CompletionConfig(size=32, num_targets=4)
    clouds = build_reference_clouds(cap.panoramas, charts, dataclasses.replace(prior, pano_depth=bad), cfg)
    for i, t in enumerate(sample_targets(prior.pano_world_from_cam, cfg)):
        c = build_conditions(clouds, t, i, cfg)
        for arr in (c.warp_rgb, c.warp_depth, c.pixel_reliability):
            assert np.all(np.isfinite(arr))
        assert np.all((c.warp_depth > 0) == c.mask)
        assert np.isfinite(c.omega_t)


def test_empty_target_has_defined_output_and_a_diagnostic(small_capture):
    cap, charts, prior = small_capture
    zero = dataclasses.replace(prior, pano_depth=[np.zeros_like(d) for d in prior.pano_depth])
    cfg = CompletionConfig(size=32, num_targets=2)
    clouds = build_reference_clouds(cap.panoramas, charts, zero, cfg)
    c = build_conditions(clouds, sample_targets(prior.pano_world_from_cam, cfg)[0], 0, cfg)
    assert c.coverage == 0.0 and c.omega_t == 0.0 and c.omega_i == 0.0
    assert not c.mask.any() and c.diagnostics and "no valid warped pixel" in c.diagnostics[0]
    np.testing.assert_allclose(c.fallback_rgb, 0.5)


def test_chart_route_matches_erp_route_coverage(small_capture):
    cap, charts, prior = small_capture
    cfg = CompletionConfig(size=32, num_targets=2)
    t = sample_targets(prior.pano_world_from_cam, cfg)[0]
    no_erp = dataclasses.replace(prior, pano_depth=None, pano_confidence=None)
    c_chart = build_conditions(build_reference_clouds(cap.panoramas, charts, no_erp, cfg), t, 0, cfg)
    c_erp = build_conditions(build_reference_clouds(cap.panoramas, charts, prior, cfg), t, 0, cfg)
    both = c_chart.mask & c_erp.mask
    assert both.mean() > 0.5
    rel = np.abs(c_chart.warp_depth[both] - c_erp.warp_depth[both]) / c_erp.warp_depth[both]
    assert np.median(rel) < 0.02


def test_gating_is_seeded_and_uses_fallbacks():
    cfg = CompletionConfig(dropout_seed=7)
    assert sample_gate(0.5, 3, cfg) == sample_gate(0.5, 3, cfg)
    gates = [sample_gate(0.5, i, cfg) for i in range(64)]
    kept = np.mean([g.rgb for g in gates])
    assert 0.25 < kept < 0.75
    assert sample_gate(1.0, 0, cfg) == GateSample(True, True, True)
    assert sample_gate(0.0, 0, cfg) == GateSample(False, False, False)
    assert sample_gate(0.0, 0, CompletionConfig(dropout_enabled=False)) == GateSample(True, True, True)
    h = w = 4
    mask = np.ones((h, w), bool)
    c = TargetConditions(
        target=None, index=0, warp_rgb=np.full((h, w, 3), 0.2, np.float32), warp_depth=np.ones((h, w), np.float32),
        mask=mask, pixel_reliability=np.ones((h, w), np.float32), coverage=1.0, omega_t=1.0, omega_i=0.0,
        residual_px=0.0, disagreement=0.0, gate=GateSample(False, False, False),
        fallback_rgb=np.array([0.1, 0.2, 0.3], np.float32))
    np.testing.assert_allclose(c.gated_rgb()[0, 0], [0.1, 0.2, 0.3])
    np.testing.assert_allclose(c.gated_depth(), 0.0)
    c.gate = GateSample()
    np.testing.assert_allclose(c.gated_rgb(), 0.2)
    np.testing.assert_allclose(c.gated_depth(), 1.0)


def test_reference_count_mismatch_raises(small_capture):
    cap, charts, prior = small_capture
    with pytest.raises(Exception, match="pano_world_from_cam"):
        build_reference_clouds(cap.panoramas[:2], charts, prior, CompletionConfig())


def test_pure_rotation_targets_are_filled_by_rotation_without_depth():
    """No depth at all (pure rotation prior): a target at the common centre is an exact rotation."""
    import dataclasses

    from panoimager_ros.completion.conditions import (
        build_conditions,
        build_reference_clouds,
        fill_from_coincident_reference,
    )
    from panoimager_ros.completion.config import CompletionConfig
    from panoimager_ros.completion.targets import sample_targets
    from panoimager_ros.eval.metrics import psnr
    from panoimager_ros.geometry.charts import ChartConfig, decompose
    from panoimager_ros.prior.oracle import OraclePrior
    from panoimager_ros.synthetic.scenes import TrajectoryKind, make_capture, render_pinhole

    cap = make_capture(TrajectoryKind.ROTATION, num_panos=2, height=64)
    centre = cap.panoramas[0].world_from_cam_gt[:3, 3]
    panos = []
    for p in cap.panoramas:  # put every panorama exactly at one centre, as the classical prior does
        pose = p.world_from_cam_gt.copy()
        pose[:3, 3] = centre
        panos.append(dataclasses.replace(p, world_from_cam_gt=pose))
    charts = [c for p in panos for c in decompose(p.image, p.index, ChartConfig(size=32))]
    prior = OraclePrior().estimate(panos, charts)
    prior = dataclasses.replace(prior, pano_depth=[np.zeros_like(d) for d in prior.pano_depth],
                                charts=[dataclasses.replace(g, depth=np.zeros_like(g.depth)) for g in prior.charts])
    cfg = CompletionConfig(num_targets=2, size=32)
    target = sample_targets(prior.pano_world_from_cam, cfg)[1]
    cond = build_conditions(build_reference_clouds(panos, charts, prior, cfg), target, 1, cfg)
    assert cond.coverage == 0.0 and cond.omega_t == 0.0
    filled = fill_from_coincident_reference(cond, panos, prior, cfg)
    assert filled == 32 * 32 and cond.coverage == 1.0 and cond.omega_t == 1.0
    assert not cond.warp_depth.any()  # depth stays unknown
    gt = render_pinhole(cap.scene, target.cam_from_world, target.K, 32, 32)[0]
    assert psnr((cond.warp_rgb * 255).astype(np.float64), gt.astype(np.float64), data_range=255) > 20.0
    moved = dataclasses.replace(target, cam_from_world=target.cam_from_world @ np.diag([1.0, 1.0, 1.0, 1.0]))
    moved.cam_from_world[:3, 3] += 0.5  # 0.5 m away from every centre: no rotation fill
    cond2 = build_conditions(build_reference_clouds(panos, charts, prior, cfg), moved, 1, cfg)
    assert fill_from_coincident_reference(cond2, panos, prior, cfg) == 0
