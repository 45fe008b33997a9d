"""Tests of panoimager_ros/splat/config.py."""

from __future__ import annotations

import dataclasses

import pytest

from panoimager_ros.core.errors import ConfigError
from panoimager_ros.splat.config import LearningRates, LossSwitches, LossWeights, SplatConfig
from panoimager_ros.splat.densify import DensifyPolicy
from panoimager_ros.splat.rasterize import RasterBackend


def test_defaults_validate_and_match_paper_choices():
    cfg = SplatConfig().validate()
    assert cfg.loss.lambda_dssim == pytest.approx(0.2)
    assert isinstance(cfg.densify, DensifyPolicy)
    assert cfg.switches == LossSwitches(True, True, True, True)
    assert isinstance(cfg.backend, RasterBackend)


def test_configs_are_independent_instances():
    a, b = SplatConfig(), SplatConfig()
    a.loss.lambda_d = 7.0
    a.densify.interval = 3
    assert b.loss.lambda_d != 7.0 and b.densify.interval != 3


@pytest.mark.parametrize("field,value", [
    ("iterations", 0), ("init_budget", 0), ("max_gaussians", 0), ("image_downscale", 0),
    ("max_bad_steps", 0), ("lg_neighbors", -1), ("init_opacity", 1.0), ("iterations", 2.5),
    ("init_normal_ratio", 0.0), ("init_normal_ratio", 1.5),
    ("background", (0.0, 2.0, 0.0)), ("backend", "auto"),
])
def test_top_level_bad_values_name_their_key(field, value):
    with pytest.raises(ConfigError, match=f"config '{field}'") as e:  # on construction
        dataclasses.replace(SplatConfig(), **{field: value})
    assert e.value.key == field
    cfg = SplatConfig()
    setattr(cfg, field, value)  # set after construction: validate() catches it
    with pytest.raises(ConfigError, match=f"config '{field}'") as e:
        cfg.validate()
    assert e.value.key == field


@pytest.mark.parametrize("field,value", [("lambda_d", -1.0), ("lambda_dssim", 1.5), ("tau", 0.0),
                                         ("huber_delta", 0.0), ("a0", 2.0), ("lambda_g", float("nan"))])
def test_loss_bad_values(field, value):
    with pytest.raises(ConfigError, match=rf"config 'loss\.{field}'") as e:
        SplatConfig(loss=dataclasses.replace(LossWeights(), **{field: value}))
    assert e.value.key == f"loss.{field}"


@pytest.mark.parametrize("field,value", [("log_scales", -1.0), ("means_init", float("inf"))])
def test_lr_bad_values(field, value):
    with pytest.raises(ConfigError, match=rf"config 'lr\.{field}'") as e:
        SplatConfig(lr=dataclasses.replace(LearningRates(), **{field: value}))
    assert e.value.key == f"lr.{field}"


def test_frozen_means_are_allowed():
    SplatConfig(lr=LearningRates(means_init=0.0, means_final=0.0)).validate()
    with pytest.raises(ConfigError, match=r"config 'lr\.means_final'"):
        SplatConfig(lr=LearningRates(means_init=1e-4, means_final=0.0)).validate()


@pytest.mark.parametrize("field,value", [("interval", 0), ("grad_threshold", 0.0), ("split_factor", 1.0),
                                         ("prune_opacity", 1.0), ("max_gaussians", 0), ("start_iter", -1)])
def test_densify_bad_values(field, value):
    with pytest.raises(ConfigError, match=rf"config 'densify\.{field}'") as e:
        SplatConfig(densify=dataclasses.replace(DensifyPolicy(), **{field: value}))
    assert e.value.key == f"densify.{field}"
