"""Tests of panoimager_ros/config.py: presets, precedence, YAML files, seed propagation."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from panoimager_ros.completion.config import CompletionKind
from panoimager_ros.config import Preset, make_config, preset_values
from panoimager_ros.config_tree import flatten
from panoimager_ros.errors import ConfigError
from panoimager_ros.prior.factory import PriorKind


@pytest.mark.parametrize("preset", list(Preset))
def test_each_preset_applies_its_values(preset) -> None:
    flat = flatten(make_config(preset))
    for key, value in preset_values(preset).items():
        assert flat[key] == value


def test_presets_grow_in_cost() -> None:
    fast, default, quality = (make_config(p) for p in Preset)
    assert fast.splat.iterations < default.splat.iterations < quality.splat.iterations
    assert fast.charts.size <= default.charts.size <= quality.charts.size


def test_precedence_file_then_flags_then_set(tmp_path) -> None:
    f = tmp_path / "c.yaml"
    f.write_text("splat:\n  iterations: 77\nseed: 5\ncompletion.num_targets: 4\n")
    cfg = make_config("fast", f, ["splat.iterations=88"], prior="oracle", completion="none")
    assert cfg.splat.iterations == 88 and cfg.completion.num_targets == 4
    assert cfg.prior.kind is PriorKind.ORACLE and cfg.completion.backend is CompletionKind.NONE
    assert cfg.splat.seed == 5 and cfg.completion.dropout_seed == 5


def test_config_errors_are_named(tmp_path) -> None:
    with pytest.raises(ConfigError, match="preset"):
        make_config("turbo")
    with pytest.raises(ConfigError, match="num_panoramas"):
        make_config("fast", overrides=["num_panoramas=9"])
    with pytest.raises(ConfigError):
        make_config("fast", tmp_path / "missing.yaml")
    with pytest.raises(ConfigError, match="sigma|blend_sigma"):
        make_config("fast", overrides=["completion.blend_sigma=0"])


PRESETS_FIXTURE = Path(__file__).parent / "data" / "config_presets.json"


@pytest.mark.parametrize("preset", list(Preset))
def test_each_preset_resolves_as_before_the_defaults_moved(preset) -> None:
    """Every leaf of each preset's resolved config equals the snapshot taken before the dataclass
    defaults became the ``default`` preset (issue 15): the CLI and the node behave exactly as before."""
    expected = json.loads(PRESETS_FIXTURE.read_text())[preset.value]
    got = flatten(make_config(preset))
    assert sorted(got) == sorted(expected)
    assert {k: v for k, v in got.items() if expected[k] != v} == {}
