"""Tests of panoimager_ros/batch/tasks.py: inputs found, names distinct and stable, what --resume skips."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from panoimager_ros.batch.tasks import discover_inputs, is_finished, plan_tasks, task_names
from panoimager_ros.core.errors import InputError
from panoimager_ros.io.output_contract import MARKER, REPORT


def _bag_dir(path: Path) -> Path:
    path.mkdir(parents=True)
    (path / "metadata.yaml").write_text("rosbag2_bagfile_information: {}\n")
    (path / f"{path.name}.mcap").write_bytes(b"x")
    return path


def _image_dir(path: Path) -> Path:
    path.mkdir(parents=True)
    (path / "a.png").write_bytes(b"x")
    return path


def _output(path: Path, report: dict | None) -> Path:
    path.mkdir(parents=True)
    (path / MARKER).write_text("{}\n")
    if report is not None:
        (path / REPORT).write_text(json.dumps(report))
    return path


def test_arguments_that_are_inputs_are_taken_as_given(tmp_path) -> None:
    bag = _bag_dir(tmp_path / "b1")
    loose = tmp_path / "loose.mcap"
    loose.write_bytes(b"x")
    images = _image_dir(tmp_path / "imgs")
    found = discover_inputs([str(images), str(bag), str(loose), str(bag)], tmp_path / "root")
    assert found == [images.resolve(), bag.resolve(), loose.resolve()]  # the order given, each once


def test_folder_is_searched_and_a_bag_counts_once(tmp_path) -> None:
    fleet = tmp_path / "fleet"
    b1 = _bag_dir(fleet / "robot1" / "shift")
    b2 = _bag_dir(fleet / "robot2" / "shift")
    db3 = fleet / "robot3.db3"
    db3.write_bytes(b"x")
    (fleet / "notes.txt").write_text("not an input")
    found = discover_inputs([str(fleet)], tmp_path / "root")
    assert found == sorted([b1.resolve(), b2.resolve(), db3.resolve()])  # not the .mcap inside each bag folder


def test_glob_narrows_the_search_and_the_root_is_never_an_input(tmp_path) -> None:
    fleet = tmp_path / "fleet"
    _bag_dir(fleet / "robot1")
    (fleet / "a.mcap").write_bytes(b"x")
    root = fleet / "out"
    _image_dir(root / "a" / "renders")  # a previous batch's renders look like an image folder
    assert discover_inputs([str(fleet)], root.resolve(), "*.mcap") == [(fleet / "a.mcap").resolve()]
    assert (root / "a" / "renders").resolve() not in discover_inputs([str(fleet)], root.resolve())


@pytest.mark.parametrize("case", ["missing", "empty_folder", "plain_file"])
def test_bad_arguments_name_the_input(tmp_path, case) -> None:
    arg = tmp_path / case
    if case == "empty_folder":
        arg.mkdir()
    elif case == "plain_file":
        arg.write_text("x")
    match = {"missing": "does not exist", "empty_folder": "holds no bag", "plain_file": "neither a bag"}[case]
    with pytest.raises(InputError, match=f"{case}.*{match}"):
        discover_inputs([str(arg)], tmp_path / "root")


def test_names_are_distinct_safe_and_stable() -> None:
    inputs = [Path("/d/robot1/shift"), Path("/d/robot2/shift"), Path("/d/x/run 1.mcap"), Path("/d/.hidden"),
              Path("/d/a/b.partial"), Path("/e/robot1/shift"), Path("/f/solo")]
    names = task_names(inputs)
    assert len(set(names)) == len(names)
    assert names[0] == "robot1_shift" and names[1] == "robot2_shift" and names[5] == "robot1_shift_2"
    assert names[2] == "run_1" and names[3] == "hidden" and names[6] == "solo"
    assert not names[4].endswith(".partial")
    assert task_names(inputs) == names  # the same arguments, the same folders (what --resume needs)


def test_is_finished_only_for_a_complete_successful_output(tmp_path) -> None:
    assert is_finished(_output(tmp_path / "ok", {"counts": {"panoramas": 3}}))
    assert not is_finished(_output(tmp_path / "failed", {"status": "failed", "error": "x"}))
    assert not is_finished(_output(tmp_path / "partial", None))
    foreign = _output(tmp_path / "foreign", {})
    (foreign / "notes.txt").write_text("mine")
    assert not is_finished(foreign)
    assert not is_finished(tmp_path / "absent")


def test_plan_with_resume_skips_finished_and_forces_the_rest(tmp_path) -> None:
    root = tmp_path / "root"
    inputs = [Path("/in/a"), Path("/in/b"), Path("/in/c")]
    _output(root / "a", {})
    _output(root / "b", {"status": "failed"})
    run, skipped = plan_tasks(inputs, root, resume=True, force=False)
    assert [s.name for s in skipped] == ["a"] and [s.name for s in run] == ["b", "c"]
    assert all(s.force for s in run) and run[0].output == str(root / "b") and run[0].input == "/in/b"
    run, skipped = plan_tasks(inputs, root, resume=False, force=False)
    assert skipped == [] and [s.name for s in run] == ["a", "b", "c"] and not any(s.force for s in run)
