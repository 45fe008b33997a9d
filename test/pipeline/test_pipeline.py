"""Tests of panoimager_ros/pipeline/run.py and outputs.py on a tiny ground-truth scene."""

from __future__ import annotations

import json

import numpy as np
import pytest

from panoimager_ros.core.config import make_config
from panoimager_ros.core.errors import CancelledError, InputError
from panoimager_ros.core.types import CancelToken, Panorama
from panoimager_ros.io.outputs import write_outputs
from panoimager_ros.pipeline.run import STAGES, prepare_panoramas, run_pipeline
from panoimager_ros.synthetic.scenes import make_capture
from panoimager_ros.synthetic.trajectories import TrajectoryKind

TINY = ["max_pano_height=32", "charts.size=24", "completion.num_targets=2", "completion.size=24",
        "completion.pano_height=16", "splat.iterations=6", "splat.init_budget=400", "splat.max_gaussians=800",
        "output.render_height=16"]


@pytest.fixture(scope="module")
def capture():
    return make_capture(TrajectoryKind.ORBIT, num_panos=3, height=32, seed=0)


@pytest.fixture(scope="module")
def result(capture):
    cfg = make_config("fast", overrides=TINY, prior="oracle")
    events: list[tuple[str, float]] = []
    res = run_pipeline(capture.panoramas, cfg, progress=lambda s, f, m: events.append((s, f)))
    return cfg, res, events


def test_runs_every_stage_in_order(result) -> None:
    cfg, res, events = result
    stages = [s for s, _ in events]
    assert [s for s in STAGES if s in stages] == list(STAGES)
    first = {s: stages.index(s) for s in STAGES}
    assert first["charts"] < first["prior"] < first["completion"] < first["splat"]
    assert len(res.charts) == 3 * cfg.charts.num_charts and len(res.prior.pano_world_from_cam) == 3
    assert res.completion is not None and len(res.completion.targets) == 2
    assert res.fit.model.all_finite() and set(res.timings) == set(STAGES)
    # the free-space check ran on the oracle's exact depth: nothing is contradicted
    stats = res.prior.diagnostics.extra["consistency"]
    assert stats["checked"] > 0 and stats["dropped"] == 0


def test_outputs_contract(result, tmp_path) -> None:
    from panoimager_ros.io.tum import read_tum
    from panoimager_ros.splat.export import read_cloud_ply, read_gaussians_ply

    cfg, res, _ = result
    paths = write_outputs(res, cfg, tmp_path / "out")
    stamps, poses = read_tum(paths.poses_tum)
    assert stamps == pytest.approx([p.stamp for p in res.panoramas]) and len(poses) == 3
    from panoimager_ros.pipeline.map_product import MapProduct

    product = MapProduct.from_result(res, cfg.output.cloud_min_opacity, 8, render_poses=[], frames=cfg.frames)
    # poses.tum holds the map frame's body poses; read_tum turns them back to the optical frame
    np.testing.assert_allclose(poses[1], product.map_from_optical[1], atol=1e-6)
    back = product.frame.map_from_world.inverse().apply_pose(poses[1])  # the map is one similarity of the world
    np.testing.assert_allclose(back, res.prior.pano_world_from_cam[1], atol=1e-6)
    g = read_gaussians_ply(paths.gaussians_ply)
    assert g.means.shape == (res.fit.model.num_gaussians, 3)
    xyz, rgb = read_cloud_ply(paths.cloud_ply)
    assert xyz.shape[0] == rgb.shape[0] <= g.means.shape[0]
    assert sorted(p.name for p in paths.renders.iterdir()) == [f"render_{i:03d}.png" for i in range(3)]
    report = json.loads(paths.report_json.read_text())
    assert report["counts"]["panoramas"] == 3 and report["config"]["splat"]["iterations"] == 6
    assert set(report["timings_s"]) == set(STAGES) and "torch" in report["versions"]
    assert not (tmp_path / "out.partial").exists()


def test_outputs_write_the_map_product(result, tmp_path) -> None:
    """cloud.ply, the render PNGs and the report's point count are the MapProduct's."""
    import cv2

    from panoimager_ros.pipeline.map_product import MapProduct
    from panoimager_ros.splat.export import read_cloud_ply

    cfg, res, _ = result
    product = MapProduct.from_result(res, cfg.output.cloud_min_opacity, cfg.output.render_height)
    paths = write_outputs(res, cfg, tmp_path / "out")
    xyz, rgb = read_cloud_ply(paths.cloud_ply)
    np.testing.assert_array_equal(xyz, product.xyz)
    np.testing.assert_array_equal(rgb, product.rgb)
    h = cfg.output.render_height
    for i in range(len(res.panoramas)):
        png = cv2.cvtColor(cv2.imread(str(paths.renders / f"render_{i:03d}.png")), cv2.COLOR_BGR2RGB)
        assert png.shape == (h, 4 * h, 3)  # the input, then the render
        np.testing.assert_array_equal(png[:, 2 * h:], product.renders[i])
    assert json.loads(paths.report_json.read_text())["counts"]["cloud_points"] == product.num_points


def test_deterministic_for_a_seed(capture, result) -> None:
    cfg, res, _ = result
    again = run_pipeline(capture.panoramas, make_config("fast", overrides=TINY, prior="oracle"))
    for name in ("means", "log_scales", "opacity_logits", "color_logits"):
        np.testing.assert_array_equal(getattr(res.fit.model, name).detach().numpy(),
                                      getattr(again.fit.model, name).detach().numpy())


def test_cancel_between_steps(capture) -> None:
    token = CancelToken()

    def progress(stage: str, fraction: float, message: str) -> None:
        if stage == "prior" and fraction >= 1.0:
            token.cancel()

    with pytest.raises(CancelledError, match="^cancelled at prior$"):
        run_pipeline(capture.panoramas, make_config("fast", overrides=TINY, prior="oracle"), progress, token)


def test_without_completion_skips_the_stage(capture) -> None:
    cfg = make_config("fast", overrides=TINY, prior="oracle", completion="none")
    res = run_pipeline(capture.panoramas, cfg)
    assert res.completion is None and "completion" not in res.timings


def test_prepare_rejects_bad_panoramas(capture) -> None:
    img = capture.panoramas[0].image
    with pytest.raises(InputError, match="at least 2"):
        prepare_panoramas([Panorama(img)], 32)
    with pytest.raises(InputError, match="panorama 1"):
        prepare_panoramas([Panorama(img), Panorama(np.zeros((10, 30, 3), np.uint8))], 32)
    small = prepare_panoramas([Panorama(img), Panorama(img)], 16)
    assert small[0].image.shape == (16, 32, 3) and small[1].index == 1


def test_unregistered_panoramas_are_dropped(capture, result) -> None:
    import dataclasses

    from panoimager_ros.pipeline.stages import drop_unregistered

    cfg, res, _ = result
    prior = dataclasses.replace(res.prior, diagnostics=dataclasses.replace(
        res.prior.diagnostics, extra={"unregistered": [1]}, degenerate="no matches: panorama(s) [1]"))
    warnings: list[str] = []
    panos, charts, new = drop_unregistered(res.panoramas, res.charts, prior, warnings)
    assert [p.index for p in panos] == [0, 1] and panos[1].stamp == res.panoramas[2].stamp
    assert len(charts) == len(new.charts) == 2 * cfg.charts.num_charts and {c.pano_index for c in charts} == {0, 1}
    np.testing.assert_array_equal(new.pano_world_from_cam[1], res.prior.pano_world_from_cam[2])
    assert "dropped" in warnings[0]
    both = dataclasses.replace(prior, diagnostics=dataclasses.replace(prior.diagnostics, extra={"unregistered": [1, 2]}))
    with pytest.raises(InputError, match="only 1 of 3"):
        drop_unregistered(res.panoramas, res.charts, both, [])


def test_pose_refinement_moves_panoramas_and_their_charts_together(capture) -> None:
    """With splat.pose_refine on, the output poses are the fit's (panorama 0 the anchor), every chart
    moves with its panorama, the size of each correction is reported, and exact poses stay near exact."""
    from panoimager_ros.splat.pose_refine import pose_change

    overrides = [*TINY, "splat.iterations=40", "splat.pose_refine.mode=on", "splat.pose_refine.start_fraction=0",
                 "splat.pose_refine.pre_pass.fraction=0"]
    res = run_pipeline(capture.panoramas, make_config("fast", overrides=overrides, prior="oracle"))
    sizes = res.fit.diagnostics["pose_refine"]
    assert sorted(sizes) == [0, 1, 2] and sizes[0] == {"rotation_deg": 0.0, "centre_shift": 0.0}
    assert any(s["centre_shift"] > 0 for s in sizes.values())  # the corrections were learnt and applied
    for chart, geo in zip(res.charts, res.prior.charts):  # chart_from_pano is fixed by the decomposition
        chart_from_pano = np.asarray(geo.cam_from_world) @ res.prior.pano_world_from_cam[chart.pano_index]
        assert np.allclose(chart_from_pano[:3, :3], chart.pano_from_chart[:3, :3].T, atol=1e-6)
        assert np.allclose(chart_from_pano[:3, 3], 0.0, atol=1e-6)
    for pano, pose in zip(capture.panoramas, res.prior.pano_world_from_cam):
        deg, dist = pose_change(pano.world_from_cam_gt, pose)  # oracle poses: refinement must not wreck them
        assert deg < 1.0 and dist < 0.05


def test_pose_refinement_auto_follows_the_motion_regime() -> None:
    from types import SimpleNamespace

    from panoimager_ros.pipeline.stages import with_pose_refine_resolved
    from panoimager_ros.prior.regime import MotionRegime
    from panoimager_ros.splat.pose_refine import PoseRefineMode

    cfg = make_config("fast")
    assert cfg.splat.pose_refine.mode is PoseRefineMode.AUTO
    for label, want in ((MotionRegime.PURE_ROTATION, PoseRefineMode.ON), (MotionRegime.WEAK_PARALLAX, PoseRefineMode.ON),
                        (MotionRegime.WELL_CONDITIONED, PoseRefineMode.OFF), (None, PoseRefineMode.OFF)):
        assert with_pose_refine_resolved(cfg, SimpleNamespace(label=label)).splat.pose_refine.mode is want
    forced = make_config("fast", overrides=["splat.pose_refine.mode=off"])
    assert with_pose_refine_resolved(forced, SimpleNamespace(label=MotionRegime.WEAK_PARALLAX)) is forced
    well = SimpleNamespace(label=MotionRegime.WELL_CONDITIONED)
    for models, want in ((["essential", "rotation", "essential"], PoseRefineMode.ON),  # partly rotation: a wobble
                         (["essential", "essential"], PoseRefineMode.OFF), (["rotation"], PoseRefineMode.OFF)):
        prior = SimpleNamespace(diagnostics=SimpleNamespace(model_selection=models))
        assert with_pose_refine_resolved(cfg, well, prior).splat.pose_refine.mode is want  # type: ignore[arg-type]
