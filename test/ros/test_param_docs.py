"""docs/ros.md's parameter table is what ros/param_docs.py generates from NodeConfig."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from panoimager_ros.core.errors import InputError
from panoimager_ros.ros import param_docs
from panoimager_ros.ros.config import NodeConfig

ROS_MD = Path(__file__).resolve().parents[2] / "docs" / "ros.md"


def test_ros_md_holds_the_generated_table() -> None:
    text = ROS_MD.read_text()
    assert text == param_docs.replace_table(text), (
        "docs/ros.md's parameter table is stale: python -m panoimager_ros.ros.param_docs --write docs/ros.md")


def test_table_has_a_row_per_parameter_with_its_default_and_meaning() -> None:
    rows = [line for line in param_docs.table().splitlines() if line.startswith("| `")]
    names = [f.name for f in dataclasses.fields(NodeConfig)]
    assert [row.split("`")[1] for row in rows] == names
    assert all(row.rstrip("| ").split("|")[-1].strip() for row in rows)  # every parameter has its meaning
    trigger = next(row for row in rows if row.startswith("| `trigger_policy`"))
    assert '`"on_failure"`' in trigger and "on_failure, manual" in trigger  # enum choices listed, not \|


def test_replace_table_rewrites_only_the_block(tmp_path: Path) -> None:
    page = f"# Title\n\nbefore\n\n{param_docs.BEGIN}\n| stale |\n{param_docs.END}\n\nafter\n"
    out = param_docs.replace_table(page)
    assert out.startswith("# Title\n\nbefore\n\n") and out.endswith("\n\nafter\n")
    assert "| stale |" not in out and param_docs.table() in out
    assert param_docs.replace_table(out) == out


def test_a_page_without_markers_is_refused() -> None:
    with pytest.raises(InputError, match="expected the markers"):
        param_docs.replace_table("# no table here\n")


def test_main_rewrites_a_page_and_refuses_a_missing_one(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    page = tmp_path / "ros.md"
    page.write_text(f"x\n{param_docs.BEGIN}\n{param_docs.END}\ny\n")
    assert param_docs.main(["--write", str(page)]) == 0
    assert page.read_text() == f"x\n{param_docs.table()}\ny\n"
    assert param_docs.main(["--write", str(tmp_path / "missing.md")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "missing.md" in err[0] and "expected an existing page" in err[0]
