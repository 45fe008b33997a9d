"""Tests of panoimager_ros/io/atomic.py: atomic files and folders."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from panoimager_ros.core.errors import InputError
from panoimager_ros.io.atomic import atomic_dir, atomic_path, atomic_write_json, atomic_write_png, ensure_writable_dir


def test_atomic_path_leaves_nothing_on_failure(tmp_path) -> None:
    target = tmp_path / "a.ply"
    with pytest.raises(RuntimeError, match="^crash$"):
        with atomic_path(target) as tmp:
            tmp.write_text("half")
            raise RuntimeError("crash")
    assert not target.exists() and list(tmp_path.iterdir()) == []


def test_atomic_json_and_png_round_trip(tmp_path) -> None:
    atomic_write_json(tmp_path / "r.json", {"a": np.float32(1.5), "b": np.arange(3)})
    assert json.loads((tmp_path / "r.json").read_text()) == {"a": 1.5, "b": [0, 1, 2]}
    import cv2

    img = np.zeros((4, 6, 3), np.uint8)
    img[..., 0] = 200  # red
    atomic_write_png(tmp_path / "x.png", img)
    back = cv2.imread(str(tmp_path / "x.png"))[..., ::-1]
    np.testing.assert_array_equal(back, img)


def test_atomic_dir_commit_and_rollback(tmp_path) -> None:
    from panoimager_ros.io.output_contract import MARKER

    out = tmp_path / "job_1"
    with pytest.raises(KeyboardInterrupt):
        with atomic_dir(out) as d:
            (d / "poses.tum").write_text("x")
            raise KeyboardInterrupt
    assert not out.exists() and not (tmp_path / "job_1.partial").exists()
    with atomic_dir(out) as d:
        (d / "poses.tum").write_text("y")
        (d / "report.json").write_text("{}")
    assert (out / "poses.tum").read_text() == "y" and (out / MARKER).is_file()
    with atomic_dir(out) as d:  # replaces a previous output whole
        (d / "cloud.ply").write_text("z")
        (d / "report.json").write_text("{}")
    assert sorted(os.listdir(out)) == sorted([MARKER, "cloud.ply", "report.json"])
    assert sorted(os.listdir(tmp_path)) == ["job_1"]  # no .old or .partial left beside it


def test_atomic_dir_refuses_a_users_folder_before_work(tmp_path) -> None:
    out = tmp_path / "notes"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    entered = []
    with pytest.raises(InputError, match="notes.txt"):
        with atomic_dir(out, force=True) as d:
            entered.append(d)
    assert entered == [] and (out / "notes.txt").read_text() == "mine"
    assert sorted(os.listdir(tmp_path)) == ["notes"]


def test_atomic_dir_keeps_new_output_when_dst_changes_meanwhile(tmp_path) -> None:
    out = tmp_path / "out"
    with pytest.raises(InputError, match="kept in"):
        with atomic_dir(out) as d:
            (d / "report.json").write_text("{}")
            out.mkdir()
            (out / "late.txt").write_text("written by someone else during the run")
    assert (out / "late.txt").exists() and (tmp_path / "out.partial" / "report.json").exists()


def test_move_into_place_never_uses_a_fixed_old_name(tmp_path) -> None:
    from panoimager_ros.io.atomic import move_into_place

    (tmp_path / ".dst.old").write_text("a user's file with the old fixed name")
    dst, built = tmp_path / "dst", tmp_path / "built"
    dst.mkdir()
    built.mkdir()
    (built / "new").write_text("n")
    move_into_place(built, dst)
    assert os.listdir(dst) == ["new"] and (tmp_path / ".dst.old").read_text().startswith("a user's")
    assert sorted(os.listdir(tmp_path)) == [".dst.old", "dst"]
    afile = tmp_path / "afile"
    afile.write_text("keep")
    built.mkdir()
    with pytest.raises(InputError, match="not a folder"):
        move_into_place(built, afile)
    assert afile.read_text() == "keep"


def test_unwritable_dir_is_named(tmp_path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("not a dir")
    with pytest.raises(InputError, match="file"):
        ensure_writable_dir(blocker / "sub")


def test_atomic_files_get_normal_permissions(tmp_path) -> None:
    from panoimager_ros.io.atomic import FILE_MODE, atomic_write_text

    atomic_write_text(tmp_path / "t.txt", "x")
    assert (tmp_path / "t.txt").stat().st_mode & 0o777 == FILE_MODE
