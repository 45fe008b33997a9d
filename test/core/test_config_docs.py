"""docs/configuration.md is generated from the dataclasses; config/panoimager.yaml, the dataclasses,
README.md and docs/ agree: names, defaults, choices."""

from __future__ import annotations

import dataclasses
import enum
import json
import re
import typing
from pathlib import Path

import pytest

from panoimager_ros.completion.config import CompletionKind
from panoimager_ros.core import config_docs
from panoimager_ros.core.config import PipelineConfig
from panoimager_ros.core.config_tree import flatten
from panoimager_ros.core.presets import PRESET_OVERRIDES, Preset
from panoimager_ros.prior.kinds import PriorKind
from panoimager_ros.ros.config import NodeConfig, from_node_params, load_node_yaml

REPO = Path(__file__).resolve().parents[2]
DOCS = REPO / "docs"
CONFIGURATION = (DOCS / "configuration.md").read_text()
ROS = (DOCS / "ros.md").read_text()
CLI = (DOCS / "cli.md").read_text()
YAML = REPO / "config" / "panoimager.yaml"


def table_after(text: str, heading: str) -> list[list[str]]:
    """The cells of the first markdown table after ``heading`` in ``text`` (header and rule rows dropped)."""
    lines = text[text.index(heading):].splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("|"))
    rows = []
    for line in lines[start + 2:]:
        if not line.startswith("|"):
            break
        cells = re.split(r"(?<!\\)\|", line.strip().strip("|"))
        rows.append([c.strip().strip("`") for c in cells])
    return rows


def test_configuration_md_is_what_the_generator_writes() -> None:
    # after changing a config field: python -m panoimager_ros.core.config_docs > docs/configuration.md
    assert CONFIGURATION == config_docs.render()


def test_configuration_md_has_every_key_with_its_default_and_meaning() -> None:
    rows = [r for r in (line.strip().strip("|") for line in CONFIGURATION.splitlines() if line.startswith("| `"))
            if len(re.split(r"(?<!\\)\|", r)) == 6]
    cells = {c[0].strip().strip("`"): c for c in (re.split(r"(?<!\\)\|", r) for r in rows)}
    defaults = flatten(PipelineConfig())
    assert sorted(cells) == sorted(defaults)
    for key, row in cells.items():
        assert json.loads(row[2].strip().strip("`")) == defaults[key], key
        assert row[5].strip(), f"{key} has no meaning (a field without its # comment)"
        for col, preset in ((3, Preset.FAST), (4, Preset.QUALITY)):
            shown = row[col].strip().strip("`")
            assert (json.loads(shown) if shown else None) == PRESET_OVERRIDES[preset].get(key), (key, preset)


def test_field_comments_reads_trailing_and_continued_comments() -> None:
    @dataclasses.dataclass
    class Demo:
        a: int = 1  # first
        b: list[int] = dataclasses.field(
            default_factory=list)  # spans lines
        c: float = 2.0  # starts here
        #   and goes on
        # a block comment of its own
        d: bool = False

    assert config_docs.field_comments(Demo) == {"a": "first", "b": "spans lines", "c": "starts here and goes on", "d": ""}


def test_type_names_list_enum_values_and_optionals() -> None:
    assert config_docs.type_name(Preset) == "fast | default | quality"
    assert config_docs.type_name(float | None) == "float or null"
    assert config_docs.type_name(tuple[float, float]) == "tuple[float, float]"
    assert config_docs.type_name(tuple[float, ...]) == "tuple[float, ...]"


def test_configuration_preset_table_is_the_presets() -> None:
    base = flatten(PipelineConfig())
    rows = table_after(CONFIGURATION, "## Presets")
    keys = {k for p in Preset for k in PRESET_OVERRIDES[p]}
    assert sorted(r[0] for r in rows) == sorted(keys)
    for key, *values in rows:
        expected = [PRESET_OVERRIDES[p].get(key, base[key]) for p in Preset]
        assert [json.loads(v) for v in values] == expected, key
        assert json.loads(values[[p for p in Preset].index(Preset.DEFAULT)]) == base[key]  # defaults = default


def test_ros_parameter_table_is_the_node_config() -> None:
    rows = table_after(ROS, "## Parameters")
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


@pytest.mark.parametrize("doc", ["README.md", "docs/cli.md"])
@pytest.mark.parametrize("flag, kind", [("--preset", Preset), ("--prior", PriorKind), ("--completion", CompletionKind)])
def test_cli_choices_in_the_docs_are_the_enums(doc, flag, kind) -> None:
    found = re.search(rf"\[{flag} ([a-z0-9_|]+)\]", (REPO / doc).read_text())
    assert found is not None and found.group(1).split("|") == [m.value for m in kind]


USER_DOCS = ["README.md", *(f"docs/{name}" for name in ("cli.md", "ros.md", "outputs.md", "troubleshooting.md"))]


def test_every_pipeline_key_the_docs_name_exists() -> None:
    text = "\n".join((REPO / doc).read_text() for doc in USER_DOCS)
    leaves = set(flatten(PipelineConfig()))
    roots = {f.name for f in dataclasses.fields(PipelineConfig)}
    named = {m.group(1) for m in re.finditer(r"`([a-z_]+(?:\.[a-z_0-9*]+)+)(?:=[^`]*)?`", text)
             if m.group(1).split(".")[0] in roots and not m.group(1).endswith(".py")}
    assert len(named) > 5  # the docs name keys (the regex finds them)
    missing = [k for k in named if k not in leaves and not (k.endswith(".*") and any(
        leaf.startswith(k[:-1]) for leaf in leaves))]
    assert missing == []
