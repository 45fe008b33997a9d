"""config/panoimager.yaml, the config dataclasses and README.md agree: names, defaults, choices."""

from __future__ import annotations

import dataclasses
import enum
import json
import re
import typing
from pathlib import Path

import pytest

from panoimager_ros.completion.config import CompletionKind
from panoimager_ros.core.config import PipelineConfig
from panoimager_ros.core.config_tree import flatten
from panoimager_ros.core.presets import PRESET_OVERRIDES, Preset
from panoimager_ros.prior.kinds import PriorKind
from panoimager_ros.ros.config import NodeConfig, from_node_params, load_node_yaml

REPO = Path(__file__).resolve().parents[2]
README = (REPO / "README.md").read_text()
YAML = REPO / "config" / "panoimager.yaml"


def table_after(heading: str) -> list[list[str]]:
    """The cells of the first markdown table after ``heading`` (header and rule rows dropped)."""
    lines = README[README.index(heading):].splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("|"))
    rows = []
    for line in lines[start + 2:]:
        if not line.startswith("|"):
            break
        rows.append([c.strip().strip("`") for c in line.strip().strip("|").split("|")])
    return rows


def test_readme_preset_table_is_the_presets() -> None:
    base = flatten(PipelineConfig())
    rows = table_after("**Configuration.**")
    keys = {k for p in Preset for k in PRESET_OVERRIDES[p]}
    assert sorted(r[0] for r in rows) == sorted(keys)
    for key, *values in rows:
        expected = [PRESET_OVERRIDES[p].get(key, base[key]) for p in Preset]
        assert [json.loads(v) for v in values] == expected, key
        assert json.loads(values[[p for p in Preset].index(Preset.DEFAULT)]) == base[key]  # defaults = default


def test_readme_parameter_table_is_the_node_config() -> None:
    rows = table_after("### Parameters")
    defaults = flatten(NodeConfig())
    assert [r[0] for r in rows] == list(defaults)
    assert {r[0]: json.loads(r[1]) for r in rows} == defaults


def test_yaml_names_and_values_are_the_dataclass_defaults() -> None:
    values = load_node_yaml(YAML)
    assert list(values) == [f.name for f in dataclasses.fields(NodeConfig)]
    assert flatten(from_node_params(values)) == flatten(NodeConfig())


def _choices(comment: str) -> list[str]:
    """"a | b (note) | c" -> [a, b, c]."""
    return [re.sub(r"\(.*?\)", "", part).strip() for part in comment.split("|")]


ENUM_FIELDS = {k: h for k, h in typing.get_type_hints(NodeConfig).items()
               if isinstance(h, type) and issubclass(h, enum.Enum)}


def test_the_node_config_holds_enums() -> None:
    assert {"preset", "prior", "completion", "slam_status_type", "trigger_policy", "qos_image",
            "compressed"} <= set(ENUM_FIELDS)


@pytest.mark.parametrize("key", sorted(ENUM_FIELDS))
def test_yaml_choice_comments_list_the_enum_values(key) -> None:
    hint = ENUM_FIELDS[key]
    line = next(x for x in YAML.read_text().splitlines() if x.strip().startswith(f"{key}:"))
    assert sorted(_choices(line.split("#", 1)[1])) == sorted(m.value for m in hint)


@pytest.mark.parametrize("flag, kind", [("--preset", Preset), ("--prior", PriorKind), ("--completion", CompletionKind)])
def test_readme_cli_choices_are_the_enums(flag, kind) -> None:
    found = re.search(rf"\[{flag} ([a-z0-9_|]+)\]", README)
    assert found is not None and found.group(1).split("|") == [m.value for m in kind]


def test_every_pipeline_key_the_readme_names_exists() -> None:
    leaves = set(flatten(PipelineConfig()))
    roots = {f.name for f in dataclasses.fields(PipelineConfig)}
    named = {m.group(1) for m in re.finditer(r"`([a-z_]+(?:\.[a-z_0-9*]+)+)(?:=[^`]*)?`", README)
             if m.group(1).split(".")[0] in roots and not m.group(1).endswith(".py")}
    assert len(named) > 10  # the preset table and the text
    missing = [k for k in named if k not in leaves and not (k.endswith(".*") and any(
        leaf.startswith(k[:-1]) for leaf in leaves))]
    assert missing == []
