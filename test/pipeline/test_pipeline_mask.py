"""Tests of the capture-rig mask in panoimager_ros/pipeline/run.py (prior.mask reaches the fit views)."""

from __future__ import annotations

import numpy as np
import pytest

from panoimager_ros.core.config import make_config
from panoimager_ros.geometry.charts import decompose
from panoimager_ros.pipeline.run import prepare_panoramas
from panoimager_ros.pipeline.stages import prior_stage, train_views
from panoimager_ros.prior.mask import MaskConfig
from panoimager_ros.synthetic.scenes import make_capture
from panoimager_ros.synthetic.trajectories import TrajectoryKind

TINY = ["max_pano_height=32", "charts.size=24", "prior.consistency.enabled=false"]
NADIR_DEG = 40.0  # a tripod cap: the chart looking straight down lies inside it


@pytest.fixture(scope="module")
def stage():
    cap = make_capture(TrajectoryKind.ORBIT, num_panos=2, height=32, seed=0)
    cfg = make_config("fast", overrides=TINY, prior="oracle")
    panos = prepare_panoramas(cap.panoramas, cfg.max_pano_height)
    charts = [c for p in panos for c in decompose(p.image, p.index, cfg.charts)]
    return prior_stage(panos, charts, cfg, lambda *a: None, {}, [])


def _down_cosine(chart) -> float:
    """cos of the angle between the chart's optical axis and the panorama's nadir (optical +y)."""
    return float(np.asarray(chart.pano_from_chart)[:, 2] @ np.array([0.0, 1.0, 0.0]))


def test_masked_directions_leave_colour_loss_and_init(stage):
    _, charts, prior = stage
    plain = train_views(charts, prior, None)
    masked = train_views(charts, prior, None, MaskConfig(nadir_deg=NADIR_DEG))
    nadir = max(range(len(charts)), key=lambda k: _down_cosine(charts[k]))
    horizon = min(range(len(charts)), key=lambda k: abs(_down_cosine(charts[k])))
    h, w = charts[nadir].image.shape[:2]
    assert masked[nadir].pixel_weight[h // 2, w // 2] == 0.0 and masked[nadir].depth_conf[h // 2, w // 2] == 0.0
    assert plain[nadir].depth_conf[h // 2, w // 2] > 0.0  # the mask, not the prior, removed it
    ref = np.ones((h, w), np.float32) if plain[horizon].pixel_weight is None else plain[horizon].pixel_weight
    np.testing.assert_array_equal(masked[horizon].pixel_weight, ref)  # the horizon is untouched
    np.testing.assert_array_equal(masked[horizon].depth_conf, plain[horizon].depth_conf)
    assert (masked[nadir].pixel_weight == 0).mean() > 0.5


def test_no_mask_keeps_the_views(stage):
    _, charts, prior = stage
    for a, b in zip(train_views(charts, prior, None), train_views(charts, prior, None, MaskConfig(nadir_deg=0.0))):
        assert (a.pixel_weight is None) == (b.pixel_weight is None)
        if a.pixel_weight is not None:
            np.testing.assert_array_equal(a.pixel_weight, b.pixel_weight)
        np.testing.assert_array_equal(a.depth_conf, b.depth_conf)


def test_prior_mask_reaches_the_fit(monkeypatch):
    from panoimager_ros.pipeline import run as pipeline
    from panoimager_ros.splat import train

    seen: list = []

    class Stop(Exception):
        pass

    def fake_fit(views, cfg, progress=None, cancel=None, init=None, walls=None):
        seen.extend(views)
        raise Stop

    monkeypatch.setattr(train, "fit_gaussians", fake_fit)
    cap = make_capture(TrajectoryKind.ORBIT, num_panos=2, height=32, seed=0)
    cfg = make_config("fast", overrides=TINY + [f"prior.mask.nadir_deg={NADIR_DEG}"], completion="none",
                      prior="oracle")
    with pytest.raises(Stop):
        pipeline.run_pipeline(cap.panoramas, cfg)
    captured = [v for v in seen if not v.synthetic]
    assert captured and any(v.pixel_weight is not None and (v.pixel_weight == 0).mean() > 0.5 for v in captured)
