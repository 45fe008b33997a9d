"""Tests of panoimager_ros/io_utils.py: atomic files and folders."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from panoimager_ros.errors import InputError
from panoimager_ros.io_utils import atomic_dir, atomic_path, atomic_write_json, atomic_write_png, ensure_writable_dir


def test_atomic_path_leaves_nothing_on_failure(tmp_path) -> None:
    target = tmp_path / "a.ply"
    with pytest.raises(RuntimeError):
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
    out = tmp_path / "job_1"
    with pytest.raises(KeyboardInterrupt):
        with atomic_dir(out) as d:
            (d / "f").write_text("x")
            raise KeyboardInterrupt
    assert not out.exists() and not (tmp_path / "job_1.partial").exists()
    with atomic_dir(out) as d:
        (d / "f").write_text("y")
    assert (out / "f").read_text() == "y"
    with atomic_dir(out) as d:  # replaces an existing folder whole
        (d / "g").write_text("z")
    assert sorted(os.listdir(out)) == ["g"]


def test_unwritable_dir_is_named(tmp_path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("not a dir")
    with pytest.raises(InputError, match="file"):
        ensure_writable_dir(blocker / "sub")


def test_atomic_files_get_normal_permissions(tmp_path) -> None:
    from panoimager_ros.io_utils import FILE_MODE, atomic_write_text

    atomic_write_text(tmp_path / "t.txt", "x")
    assert (tmp_path / "t.txt").stat().st_mode & 0o777 == FILE_MODE
