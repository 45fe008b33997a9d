"""Tests of panoimager_ros/io/atomic.py: atomic files and folders."""

from __future__ import annotations

import json
import os
from pathlib import Path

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


def test_png_of_floats_and_grey_round_trips_exactly(tmp_path) -> None:
    import cv2

    floats = np.array([[[0.0, 0.5, 1.0], [np.nan, -1.0, 2.0]]])  # NaN -> 0, out of range clipped
    back = cv2.imread(str(atomic_write_png(tmp_path / "f.png", floats)), cv2.IMREAD_UNCHANGED)[..., ::-1]
    assert back.tolist() == [[[0, 128, 255], [0, 0, 255]]]
    grey = np.arange(12, dtype=np.uint8).reshape(3, 4) * 20
    assert np.array_equal(cv2.imread(str(atomic_write_png(tmp_path / "g.png", grey)), cv2.IMREAD_UNCHANGED), grey)


def test_png_that_cannot_be_encoded_is_named_and_not_written(tmp_path, monkeypatch) -> None:
    import cv2

    monkeypatch.setattr(cv2, "imencode", lambda ext, img: (False, None))
    with pytest.raises(InputError, match=r"x\.png: could not encode the image as PNG"):
        atomic_write_png(tmp_path / "x.png", np.zeros((2, 2, 3), np.uint8))
    assert list(tmp_path.iterdir()) == []


def test_a_partial_folder_left_by_an_earlier_run_is_replaced(tmp_path) -> None:
    from panoimager_ros.io.output_contract import MARKER

    stale = tmp_path / "out.partial"
    stale.mkdir()
    (stale / MARKER).write_text("{}")
    (stale / "half.ply").write_text("crash")
    with atomic_dir(tmp_path / "out") as tmp:
        assert tmp == stale and sorted(p.name for p in tmp.iterdir()) == [MARKER]  # nothing of the old run
        (tmp / "report.json").write_text("{}")
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == [MARKER, "report.json"] and not stale.exists()


def test_move_into_place_refuses_a_file_onto_a_folder_and_back(tmp_path) -> None:
    from panoimager_ros.io.atomic import move_into_place

    (tmp_path / "built_dir").mkdir()
    (tmp_path / "a_file").write_text("mine")
    with pytest.raises(InputError, match="^output .*a_file: exists and is not a folder; expected a new path or a prev"):
        move_into_place(tmp_path / "built_dir", tmp_path / "a_file")
    (tmp_path / "built_file").write_text("new")
    (tmp_path / "a_dir").mkdir()
    with pytest.raises(InputError, match="^output .*a_dir: exists and is not a file; expected a new path or a prev"):
        move_into_place(tmp_path / "built_file", tmp_path / "a_dir")
    assert (tmp_path / "a_file").read_text() == "mine" and (tmp_path / "built_dir").is_dir()


def test_move_into_place_puts_the_old_folder_back_when_the_rename_fails(tmp_path, monkeypatch) -> None:
    from panoimager_ros.io import atomic

    (tmp_path / "new").mkdir()
    (tmp_path / "new" / "a").write_text("new")
    (tmp_path / "dst").mkdir()
    (tmp_path / "dst" / "a").write_text("old")
    real = os.replace

    def replace(src, dst):
        if str(src).endswith("new"):
            raise OSError(28, "No space left on device")
        real(src, dst)

    monkeypatch.setattr(atomic.os, "replace", replace)
    with pytest.raises(OSError, match="No space left"):
        atomic.move_into_place(tmp_path / "new", tmp_path / "dst")
    assert (tmp_path / "dst" / "a").read_text() == "old" and (tmp_path / "new" / "a").read_text() == "new"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["dst", "new"]  # no .dst.old-* left


def test_json_writes_numpy_enums_and_paths(tmp_path) -> None:
    import enum

    class Kind(enum.Enum):
        A = "a"

    obj = {"arr": np.arange(3), "f": np.float32(0.5), "i": np.int64(7), "b": np.bool_(True), "k": Kind.A,
           "p": Path("/x/y"), "other": complex(1, 2)}
    assert json.loads(atomic_write_json(tmp_path / "r.json", obj).read_text()) == {
        "arr": [0, 1, 2], "f": 0.5, "i": 7, "b": True, "k": "a", "p": "/x/y", "other": "(1+2j)"}


def test_ensure_writable_dir_makes_the_folders_and_leaves_no_probe(tmp_path) -> None:
    deep = tmp_path / "a" / "b"
    assert ensure_writable_dir(deep) == deep and deep.is_dir() and list(deep.iterdir()) == []
    assert ensure_writable_dir(str(deep)) == deep and list(deep.iterdir()) == []  # an existing folder is fine
    (tmp_path / "file").write_text("not a dir")
    with pytest.raises(InputError, match=r"^job folder .*sub: expected a writable directory") as info:
        ensure_writable_dir(tmp_path / "file" / "sub", "job folder")
    assert str(info.value) == f"job folder {tmp_path / 'file' / 'sub'}: expected a writable directory (Not a directory)"
    with pytest.raises(InputError, match=r"^output directory .*sub: expected a writable directory"):
        ensure_writable_dir(tmp_path / "file" / "sub")


def test_json_is_indented_key_sorted_and_ends_with_a_newline(tmp_path) -> None:
    text = atomic_write_json(tmp_path / "r.json", {"b": 1, "a": [1, 2]}).read_text(encoding="utf-8")
    assert text == '{\n  "a": [\n    1,\n    2\n  ],\n  "b": 1\n}\n'


def test_the_old_folder_is_renamed_beside_its_place(tmp_path, monkeypatch) -> None:
    from panoimager_ros.io import atomic

    (tmp_path / "new").mkdir()
    (tmp_path / "dst").mkdir()
    moves = []
    real = os.replace
    monkeypatch.setattr(atomic.os, "replace", lambda s, d: (moves.append((Path(s), Path(d))), real(s, d))[1])
    atomic.move_into_place(tmp_path / "new", tmp_path / "dst")
    (src, old), (built, dst) = moves
    assert src == tmp_path / "dst" and old.parent == tmp_path and old.name.startswith(".dst.old-")
    assert (built, dst) == (tmp_path / "new", tmp_path / "dst") and not old.exists()
