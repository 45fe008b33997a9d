"""Tests of panoimager_ros/core/config.py: presets, precedence, YAML files, seed propagation."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from panoimager_ros.completion.config import CompletionKind
from panoimager_ros.core.config import PipelineConfig, Preset, make_config, preset_values
from panoimager_ros.core.config_tree import flatten
from panoimager_ros.core.errors import ConfigError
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
    with pytest.raises(ConfigError, match=r"missing\.yaml': config file does not exist"):
        make_config("fast", tmp_path / "missing.yaml")
    with pytest.raises(ConfigError, match="sigma|blend_sigma"):
        make_config("fast", overrides=["completion.blend_sigma=0"])


PRESETS_FIXTURE = Path(__file__).resolve().parents[1] / "data" / "config_presets.json"


@pytest.mark.parametrize("preset", list(Preset))
def test_each_preset_resolves_as_before_the_defaults_moved(preset) -> None:
    """Every leaf of each preset's resolved config equals the snapshot taken before the dataclass
    defaults became the ``default`` preset (issue 15): the CLI and the node behave exactly as before."""
    expected = json.loads(PRESETS_FIXTURE.read_text())[preset.value]
    got = flatten(make_config(preset))
    assert sorted(got) == sorted(expected)
    assert {k: v for k, v in got.items() if expected[k] != v} == {}


def test_dataclass_defaults_are_the_default_preset() -> None:
    assert flatten(PipelineConfig()) == flatten(make_config(Preset.DEFAULT))
    assert preset_values(Preset.DEFAULT) == {}
    assert preset_values("fast") and preset_values(Preset.QUALITY)  # named overrides on top of the defaults


@pytest.mark.parametrize("preset", [Preset.FAST, Preset.QUALITY])
def test_named_overrides_are_all_a_preset_changes(preset) -> None:
    base, cfg = flatten(PipelineConfig()), flatten(make_config(preset))
    changed = {k for k in cfg if cfg[k] != base[k]}
    assert changed == {k for k, v in preset_values(preset).items() if base[k] != v}


@pytest.mark.parametrize("override, key", [
    ("splat.iterations=0", "splat.iterations"),
    ("splat.lr.colors=-1", "splat.lr.colors"),
    ("splat.fallback.share=1", "splat.fallback.share"),
    ("prior.classical.ratio_test=2", "prior.classical.ratio_test"),
    ("charts.size=4", "charts.size"),
    ("regime.grid_height=1", "regime.grid_height"),
])
def test_every_override_is_validated_with_its_full_key(override, key, tmp_path) -> None:
    with pytest.raises(ConfigError, match=f"config '{re.escape(key)}'") as info:
        make_config("fast", overrides=[override])
    assert info.value.key == key
    name, value = override.split("=")
    f = tmp_path / "c.yaml"
    f.write_text(f"{name}: {value}\n")
    with pytest.raises(ConfigError, match=f"config '{re.escape(key)}'") as info:  # the --config path
        make_config("default", f)
    assert info.value.key == key


def test_construction_validates_the_tree() -> None:
    from panoimager_ros.splat.config import SplatConfig

    cfg = PipelineConfig()
    cfg.splat.iterations = 0
    with pytest.raises(ConfigError, match=r"config 'splat\.iterations'") as info:
        PipelineConfig(splat=cfg.splat)  # a node built earlier and changed since is checked again
    assert info.value.key == "splat.iterations"
    with pytest.raises(ConfigError, match="config 'iterations'") as info:
        SplatConfig(iterations=0)
    assert info.value.key == "iterations"
