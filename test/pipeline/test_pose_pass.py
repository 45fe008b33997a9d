"""pipeline/pose_pass.py: the poses refined on a coarse map before the fit, and the depth swept again."""

from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import numpy as np
import pytest

from panoimager_ros.core.config import make_config
from panoimager_ros.core.types import PriorDiagnostics
from panoimager_ros.geometry.charts import decompose
from panoimager_ros.pipeline.pose_pass import pass_config, pass_steps, run_pose_pass, wanted, warm_start_wanted
from panoimager_ros.pipeline.run import run_pipeline
from panoimager_ros.pipeline.stages import prior_stage
from panoimager_ros.splat.pose_refine import PassWarmStart, PosePassMode, PoseRefineMode, pose_change
from panoimager_ros.synthetic.scenes import make_capture
from panoimager_ros.synthetic.trajectories import TrajectoryKind

TINY = ["max_pano_height=64", "charts.size=32", "completion.num_targets=2", "completion.size=24",
        "completion.pano_height=16", "splat.iterations=60", "splat.init_budget=1500", "splat.max_gaussians=3000",
        "output.render_height=16", "prior.classical.depth_height=64", "prior.classical.num_depth_planes=32",
        "splat.pose_refine.pre_pass.layout_walls.height=64"]


def _on(cfg, pass_mode: PosePassMode = PosePassMode.ON):
    pr = cfg.splat.pose_refine
    pr = dataclasses.replace(pr, mode=PoseRefineMode.ON, start_fraction=0.0,
                             pre_pass=dataclasses.replace(pr.pre_pass, mode=pass_mode))
    return dataclasses.replace(cfg, splat=dataclasses.replace(cfg.splat, pose_refine=pr))


def _prior_with(models: list[str], degenerate: str | None = None):
    return SimpleNamespace(diagnostics=PriorDiagnostics(model_selection=models, degenerate=degenerate))


def test_pass_config_is_a_small_coarse_fit_of_the_captured_views() -> None:
    cfg = make_config("default")
    pcfg = pass_config(cfg)
    assert pass_steps(cfg) == 600 and pcfg.splat.iterations == 600  # 0.4 of 1500
    assert pcfg.splat.image_downscale == 2 and not pcfg.splat.switches.use_synthetic
    assert pcfg.splat.init_budget == 12000 and pcfg.splat.max_gaussians == 25000
    assert pcfg.splat.densify.start_iter == 200 and pcfg.splat.coarse_fraction == 0.0
    small = make_config("fast", overrides=["splat.init_budget=500", "splat.max_gaussians=900"])
    assert pass_config(small).splat.max_gaussians == 900 and pass_config(small).splat.init_budget == 500  # never larger
    assert not wanted(cfg)  # refinement auto: resolved by the pipeline, not on by itself
    assert wanted(_on(cfg))
    assert not wanted(_on(make_config("default", overrides=["splat.pose_refine.pre_pass.fraction=0"])))
    assert not wanted(_on(cfg, PosePassMode.OFF), _prior_with(["rotation"]))


def test_auto_runs_the_pass_where_the_prior_pinned_or_dropped_translations() -> None:
    auto = _on(make_config("default"), PosePassMode.AUTO)
    assert wanted(auto, _prior_with(["essential", "rotation", "essential"]))  # centres pinned by a rotation pair
    assert wanted(auto, _prior_with(["rotation"] * 3, "pure rotation: every pair is explained by a rotation"))
    assert wanted(auto, _prior_with(["essential"] * 3, "pure rotation: largest baseline is 0.026 of the median"))
    assert not wanted(auto, _prior_with(["essential"] * 6))  # every translation measured (ZInD): the prior's poses
    assert not wanted(auto, _prior_with([]))  # a prior without pair models (oracle, learned priors)
    assert not wanted(auto)


@pytest.fixture(scope="module")
def wobble():
    """A 4-panorama orbit whose prior pose of panorama 2 is planted 8 cm off (classical prior)."""
    cap = make_capture(TrajectoryKind.ORBIT, num_panos=4, height=64, seed=0)
    cfg = _on(make_config("fast", overrides=TINY))
    panos = cap.panoramas
    charts = [c for p in panos for c in decompose(p.image, p.index, cfg.charts)]
    panos, charts, prior = prior_stage(panos, charts, cfg, lambda *a: None, {}, [])
    return panos, charts, prior, cfg


def test_the_pass_moves_the_poses_and_sweeps_the_depth_again(wobble) -> None:
    panos, charts, prior, cfg = wobble
    timings: dict[str, float] = {}
    events: list[str] = []
    res = run_pose_pass(panos, charts, prior, cfg, lambda s, f, m: events.append(s), None, timings)
    out, info = res.prior, res.info
    assert res.start is None and info["warm_start"] is False  # depth was measured: the fit seeds from it
    assert info["ran"] and info["steps"] == pass_steps(cfg) and timings["pose_pass"] > 0 and "pose_pass" in events
    assert "splat" not in events  # the pass's fit reports as the pose pass, not as the fit
    moved = [pose_change(a, b) for a, b in zip(prior.pano_world_from_cam, out.pano_world_from_cam)]
    assert sorted(info["corrections"]) == [0, 1, 2, 3] and any(d > 0 for _, d in moved)
    assert info["remeasured"] is True  # the classical prior triangulated this depth
    walls = info["layout_walls"]  # then the walls were swept for the fit's fallback
    assert walls["sectors"] == 8 and len(walls["facets"]) in (0, 8) and walls["time_s"] >= 0
    assert (res.walls is None) == (walls["accepted"] == 0)
    assert "remeasured_depth" in out.diagnostics.extra and "consistency" in out.diagnostics.extra
    assert not any(np.array_equal(a, b) for a, b in zip(prior.pano_depth, out.pano_depth))
    for c, geo in zip(charts, out.charts):  # every chart sits on its panorama's new pose
        assert np.allclose(np.linalg.inv(geo.cam_from_world)[:3, 3], out.pano_world_from_cam[c.pano_index][:3, 3],
                           atol=1e-6)
    off = dataclasses.replace(cfg, splat=dataclasses.replace(
        cfg.splat, pose_refine=dataclasses.replace(cfg.splat.pose_refine, mode=PoseRefineMode.OFF)))
    same = run_pose_pass(panos, charts, prior, off, lambda *a: None, None, {})
    assert same.prior is prior and same.info == {"ran": False} and same.start is None
    nodepth = dataclasses.replace(cfg, splat=dataclasses.replace(cfg.splat, pose_refine=dataclasses.replace(
        cfg.splat.pose_refine, pre_pass=dataclasses.replace(cfg.splat.pose_refine.pre_pass, remeasure_depth=False))))
    poses_only = run_pose_pass(panos, charts, prior, nodepth, lambda *a: None, None, {})
    assert poses_only.info["remeasured"] is False and all(
        np.array_equal(a, b) for a, b in zip(prior.pano_depth, poses_only.prior.pano_depth))


def _warm(cfg, mode: PassWarmStart):
    pr = cfg.splat.pose_refine
    pr = dataclasses.replace(pr, pre_pass=dataclasses.replace(pr.pre_pass, warm_start=mode))
    return dataclasses.replace(cfg, splat=dataclasses.replace(cfg.splat, pose_refine=pr))


def test_warm_start_where_the_prior_measured_no_depth() -> None:
    cfg = make_config("default")
    assert cfg.splat.pose_refine.pre_pass.warm_start is PassWarmStart.AUTO
    pure = _prior_with(["rotation"] * 3, "pure rotation: largest baseline is 0.021 of the median scene depth")
    measured = _prior_with(["essential", "rotation", "essential"])
    assert warm_start_wanted(cfg, pure) and not warm_start_wanted(cfg, measured)
    assert warm_start_wanted(_warm(cfg, PassWarmStart.ON), measured)
    assert not warm_start_wanted(_warm(cfg, PassWarmStart.OFF), pure)


def _spy_on_the_fit(monkeypatch) -> list:
    """The (init, walls) of every fit_gaussians call from now on, the fit itself run as usual."""
    from panoimager_ros.splat import train

    seen: list = []
    real = train.fit_gaussians

    def spy(views, scfg, progress=None, cancel=None, init=None, walls=None):
        seen.append((init, walls))
        return real(views, scfg, progress, cancel, init, walls)

    monkeypatch.setattr(train, "fit_gaussians", spy)
    return seen


def test_the_pass_hands_its_map_to_a_warm_started_fit(wobble, monkeypatch) -> None:
    from panoimager_ros.pipeline import run as pipeline

    panos, charts, prior, cfg = wobble
    res = run_pose_pass(panos, charts, prior, _warm(cfg, PassWarmStart.ON), lambda *a: None, None, {})
    assert res.info["warm_start"] is True and res.start is not None
    assert res.start.init_info["init"] == "pose_pass" and 0 < res.start.num_gaussians <= cfg.splat.pose_refine.pre_pass.max_gaussians
    seen = _spy_on_the_fit(monkeypatch)
    fit = pipeline._run_splat(charts, res.prior, None, cfg, lambda *a: None, None, {}, res.start)
    assert seen == [(res.start, None)] and fit.diagnostics["init"] == "pose_pass"
    assert fit.diagnostics["init_info"]["n_gaussians"] == res.start.num_gaussians


def test_the_pass_hands_its_wall_facets_to_the_fit_seeding(wobble, monkeypatch) -> None:
    from panoimager_ros.pipeline import run as pipeline

    panos, charts, prior, cfg = wobble
    res = run_pose_pass(panos, charts, prior, cfg, lambda *a: None, None, {})
    walls = res.walls  # the orbit's room walls, swept with the pass's poses
    assert walls is not None and len(walls.accepted()) == res.info["layout_walls"]["accepted"] > 0
    seen = _spy_on_the_fit(monkeypatch)
    cfg = dataclasses.replace(cfg, splat=dataclasses.replace(  # at 32 px every gap is near confident depth
        cfg.splat, fallback=dataclasses.replace(cfg.splat.fallback, propagate_px=0)))
    fit = pipeline._run_splat(charts, res.prior, None, cfg, lambda *a: None, None, {}, None, walls)
    plain = pipeline._run_splat(charts, res.prior, None, cfg, lambda *a: None, None, {})
    assert seen == [(None, walls), (None, None)]
    assert fit.diagnostics["init_info"]["fallback_candidates"]["facet"] > 0  # the walls' pixels went on the facets
    assert plain.diagnostics["init_info"]["fallback_candidates"]["facet"] == 0


def test_no_wall_sweep_without_a_fallback_layout() -> None:
    from panoimager_ros.pipeline.pose_pass import walls_wanted

    assert walls_wanted(make_config("default")) and walls_wanted(make_config("fast"))
    assert not walls_wanted(make_config("default", overrides=["splat.fallback.layout=false"]))
    assert not walls_wanted(make_config("default", overrides=["splat.pose_refine.pre_pass.layout_walls.enabled=false"]))


def test_the_pipeline_reports_the_pass() -> None:
    cap = make_capture(TrajectoryKind.ORBIT, num_panos=3, height=32, seed=0)
    tiny = ["max_pano_height=32", "charts.size=24", "completion.num_targets=2", "completion.size=24",
            "completion.pano_height=16", "splat.iterations=20", "splat.init_budget=400", "splat.max_gaussians=800",
            "output.render_height=16"]
    on = run_pipeline(cap.panoramas, make_config("fast", overrides=[*tiny, "splat.pose_refine.mode=on",
                                                                       "splat.pose_refine.pre_pass.mode=on"],
                                        prior="oracle"))
    info = on.fit.diagnostics["pose_pass"]
    assert info["ran"] and info["remeasured"] is False and "pose_pass" in on.timings  # the oracle's depth is exact
    off = run_pipeline(cap.panoramas, make_config("fast", overrides=[*tiny, "splat.pose_refine.mode=off"], prior="oracle"))
    assert off.fit.diagnostics["pose_pass"] == {"ran": False} and "pose_pass" not in off.timings


def test_a_pure_rotation_starts_from_the_pass_map_on_its_swept_floor_and_ceiling() -> None:
    from panoimager_ros.pipeline.pose_pass import layout_start
    from panoimager_ros.splat.model import GaussianModel

    cap = make_capture(TrajectoryKind.ROTATION, num_panos=4, height=128, seed=0, jitter=0.05)
    poses = [np.asarray(p.world_from_cam_gt) for p in cap.panoramas]
    centre = np.mean([p[:3, 3] for p in poses], axis=0)
    rng = np.random.default_rng(0)
    d = rng.normal(size=(3000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    import torch

    shell = GaussianModel(torch.as_tensor(centre + 2.5 * d, dtype=torch.float32), torch.tensor([[1.0, 0, 0, 0]]).repeat(3000, 1),
                          torch.full((3000, 3), -3.0), torch.zeros(3000), torch.zeros(3000, 3), {"init": "pose_pass"})
    cfg = make_config("default", overrides=["splat.pose_refine.pre_pass.layout_planes.height=128"])
    prior = SimpleNamespace(pano_world_from_cam=poses)
    events: list[str] = []
    start, info, planes = layout_start(cap.panoramas, prior, shell, cfg, lambda s, f, m: events.append(m))
    assert planes.as_dict()["floor"] == info["floor"]
    assert info["floor"]["distance"] is not None and info["ceiling"]["distance"] is not None
    assert info["moved"]["floor"] > 0 and info["moved"]["ceiling"] > 0 and info["time_s"] > 0
    assert any("floor at" in m for m in events)
    radii = np.linalg.norm(start.means.detach().numpy() - centre, axis=1)
    assert radii.min() < 2.0 < 2.5 - 1e-3 < radii.max() + 1e-3  # the caps came in from the 2.5 shell; the rest stayed
    from panoimager_ros.pipeline.pose_pass import PosePassResult, regime_after_pass
    from panoimager_ros.prior.regime import MotionRegime, motion_regime

    pure = motion_regime(poses, [np.zeros((16, 32)) for _ in poses], None, cfg.regime)  # the prior measured nothing
    after = regime_after_pass(pure, PosePassResult(prior, planes=planes), cfg)
    assert pure.label is MotionRegime.PURE_ROTATION and after.label is MotionRegime.WEAK_PARALLAX  # GT: weak parallax
    assert "floor / ceiling sweep" in after.note and after.mean_observable > cfg.regime.rotation_fraction
    assert regime_after_pass(pure, PosePassResult(prior), cfg) is pure  # no planes: the prior's regime stands


def test_the_pipeline_warm_starts_a_pure_rotation() -> None:
    cap = make_capture(TrajectoryKind.ROTATION, num_panos=4, height=64, seed=0, jitter=0.0)
    cfg = make_config("fast", overrides=[*TINY, "splat.pose_refine.pre_pass.layout_planes.height=64"])
    out = run_pipeline(cap.panoramas, cfg)
    assert out.prior.diagnostics.pure_rotation
    info = out.fit.diagnostics["pose_pass"]
    assert info["ran"] and info["warm_start"] is True and info["remeasured"] is False
    assert set(info["layout_planes"]) == {"floor", "ceiling", "moved", "time_s"}
    assert out.fit.diagnostics["init"] == "pose_pass"  # the fit started from the pass's map
    assert sorted(info["layout_planes"]["moved"]) == sorted(
        k for k in ("floor", "ceiling") if info["layout_planes"][k]["distance"] is not None)
    off = run_pipeline(cap.panoramas, make_config("fast", overrides=[*TINY, "splat.pose_refine.pre_pass.warm_start=off"]))
    assert off.fit.diagnostics["pose_pass"]["warm_start"] is False and off.fit.diagnostics["init"] != "pose_pass"
