"""Tests of panoimager_ros/io/output_contract.py: which folders a refinement may replace."""

from __future__ import annotations

import json
import os
import re

import pytest

from panoimager_ros.core.errors import InputError
from panoimager_ros.io.output_contract import (
    MARKER,
    REPORT,
    check_partial,
    check_refine_output,
    check_replaceable,
    foreign_entries,
    is_previous_output,
    write_marker,
)


def _previous_output(folder):
    (folder / "renders").mkdir(parents=True)
    (folder / "renders" / "render_000.png").write_bytes(b"png")
    for name in ("poses.tum", "gaussians.ply", "cloud.ply", REPORT, MARKER):
        (folder / name).write_text("x")
    return folder


def test_previous_output_is_recognised_only_whole(tmp_path) -> None:
    out = _previous_output(tmp_path / "out")
    assert is_previous_output(out) and foreign_entries(out) == []
    check_replaceable(out)
    (out / "renders" / "notes.txt").write_text("mine")
    assert foreign_entries(out) == ["renders/notes.txt"] and not is_previous_output(out)
    with pytest.raises(InputError, match="renders/notes.txt"):
        check_replaceable(out)
    with pytest.raises(InputError, match="--force never"):
        check_replaceable(out, force=True)


@pytest.mark.parametrize("missing", [MARKER, REPORT])
def test_output_without_marker_or_report_needs_force(tmp_path, missing) -> None:
    out = _previous_output(tmp_path / "out")
    (out / missing).unlink()
    with pytest.raises(InputError, match="--force"):
        check_replaceable(out)
    check_replaceable(out, force=True)  # only contract names: --force may replace it


def test_absent_and_empty_folders_are_fine_files_and_links_are_not(tmp_path) -> None:
    check_replaceable(tmp_path / "new")
    (tmp_path / "empty").mkdir()
    check_replaceable(tmp_path / "empty")
    (tmp_path / "f.txt").write_text("data")
    with pytest.raises(InputError, match="existing file"):
        check_replaceable(tmp_path / "f.txt", force=True)
    os.symlink(tmp_path / "empty", tmp_path / "link")
    with pytest.raises(InputError, match="symbolic link"):
        check_replaceable(tmp_path / "link", force=True)


def test_partial_folder_must_be_ours(tmp_path) -> None:
    check_partial(tmp_path / "out.partial")
    (tmp_path / "out.partial").mkdir()
    (tmp_path / "out.partial" / "thesis.tex").write_text("mine")
    with pytest.raises(InputError, match="not a panoimager work folder"):
        check_partial(tmp_path / "out.partial")
    (tmp_path / "out.partial" / MARKER).write_text("{}")
    check_partial(tmp_path / "out.partial")


def test_a_folder_under_a_contract_file_name_is_a_users(tmp_path) -> None:
    # A folder named poses.tum (or report.json, or the marker) holding the user's files is not a
    # previous output, even with every other contract file present: refused, --force included.
    for name in ("poses.tum", REPORT, MARKER):
        out = _previous_output(tmp_path / f"out_{name}")
        (out / name).unlink()
        (out / name).mkdir()
        (out / name / "thesis.tex").write_text("mine")
        assert foreign_entries(out) == [f"{name}/"] and not is_previous_output(out)
        with pytest.raises(InputError, match=f"not a panoimager output \\({name}/\\)"):
            check_replaceable(out)
        with pytest.raises(InputError, match="--force never"):
            check_replaceable(out, force=True)


@pytest.mark.parametrize("where", ["poses.tum", "renders", "renders/render_000.png"])
def test_a_symlinked_entry_is_a_users(tmp_path, where) -> None:
    # A contract name that is a symbolic link (to a user's file or folder) is not ours: replacing
    # the output would delete or follow it. Refused, --force included.
    user = tmp_path / "user"
    (user / "photos").mkdir(parents=True)
    (user / "photos" / "render_000.png").write_bytes(b"holiday")
    (user / "poses.tum").write_text("my poses")
    (user / "render_000.png").write_bytes(b"holiday")
    out = _previous_output(tmp_path / "out")
    target = {"poses.tum": user / "poses.tum", "renders": user / "photos",
              "renders/render_000.png": user / "render_000.png"}[where]
    if where == "renders":
        for f in (out / "renders").iterdir():
            f.unlink()
        (out / "renders").rmdir()
    else:
        (out / where).unlink()
    os.symlink(target, out / where)
    assert foreign_entries(out) == [where] and not is_previous_output(out)
    with pytest.raises(InputError, match=f"not a panoimager output \\({where}\\)"):
        check_replaceable(out)
    with pytest.raises(InputError, match="--force never"):
        check_replaceable(out, force=True)


def test_a_link_to_a_previous_output_is_not_one(tmp_path) -> None:
    out = _previous_output(tmp_path / "out")
    os.symlink(out, tmp_path / "link")
    assert is_previous_output(out) and not is_previous_output(tmp_path / "link")


def test_a_symlinked_partial_folder_is_refused_even_to_one_of_ours(tmp_path) -> None:
    # <OUT>.partial as a link to a folder that holds the marker: removing it would follow the link.
    ours = tmp_path / "elsewhere"
    ours.mkdir()
    (ours / MARKER).write_text("{}")
    check_partial(ours)  # the folder itself would be removable
    os.symlink(ours, tmp_path / "out.partial")
    with pytest.raises(InputError, match="out.partial.*not a panoimager work folder"):
        check_partial(tmp_path / "out.partial")
    with pytest.raises(InputError, match="out.partial.*not a panoimager work folder"):
        check_refine_output(tmp_path / "out", [tmp_path / "in.mcap"], cwd=tmp_path / "elsewhere")


def test_output_may_not_overlap_the_input_or_the_current_folder(tmp_path) -> None:
    inp = tmp_path / "in"
    inp.mkdir()
    bag = tmp_path / "run.mcap"
    bag.write_bytes(b"")
    elsewhere = tmp_path.parent
    for out, inputs, cwd, why in [(inp, [inp], elsewhere, "is or contains the input"),
                                  (tmp_path, [inp], elsewhere, "is or contains the input"),
                                  (inp / "out", [inp], elsewhere, "lies inside the input"),
                                  (tmp_path, [bag], elsewhere, "is or contains the input"),
                                  (tmp_path / "a" / "..", [tmp_path.parent / "x"], tmp_path, "current folder"),
                                  (tmp_path, [tmp_path.parent / "x"], tmp_path / "in", "current folder")]:
        with pytest.raises(InputError, match=why):
            check_refine_output(out, inputs, force=True, cwd=cwd)
    assert check_refine_output(tmp_path / "out", [inp], cwd=inp) == tmp_path / "out"
    with pytest.raises(InputError, match="root folder"):
        check_refine_output("/", [inp])


# ------------------------------------------------------------------ each refusal's whole line
def _refusal(fn, *args, **kw) -> str:
    """The refusal's line, for the caller to compare whole; it names the folder refused (``args[0]``)."""
    with pytest.raises(InputError, match=re.escape(str(args[0]))) as info:
        fn(*args, **kw)
    return str(info.value)


def test_each_refusal_is_one_line_naming_the_folder_and_what_was_expected(tmp_path) -> None:
    (tmp_path / "f.txt").write_text("data")
    os.symlink(tmp_path, tmp_path / "link")
    assert _refusal(check_replaceable, tmp_path / "f.txt") == (
        f"output folder {tmp_path / 'f.txt'}: is an existing file; expected a new or empty folder, "
        "or a previous panoimager output")
    assert _refusal(check_replaceable, tmp_path / "link", what="job folder") == (
        f"job folder {tmp_path / 'link'}: is a symbolic link; expected a new folder path")
    out = _previous_output(tmp_path / "out")
    (out / MARKER).unlink()
    (out / REPORT).unlink()
    assert _refusal(check_replaceable, out) == (
        f"output folder {out}: looks like an incomplete or older panoimager output (no {MARKER} or {REPORT}); "
        "pass --force to replace it")
    (tmp_path / "p.partial").write_text("")
    assert _refusal(check_partial, tmp_path / "p.partial") == (
        f"folder {tmp_path / 'p.partial'}: exists and is not a panoimager work folder; move it away first")


@pytest.mark.parametrize("count, shown", [(3, "a.txt, b.txt, c.txt"), (4, "a.txt, b.txt, c.txt, ...")])
def test_a_refusal_quotes_three_foreign_names_at_most(tmp_path, count, shown) -> None:
    out = _previous_output(tmp_path / "out")
    for name in "abcd"[:count]:
        (out / f"{name}.txt").write_text("mine")
    expected = f"output folder {out}: holds files that are not a panoimager output ({shown}); " \
               "expected a new or empty folder, or a previous output"
    assert _refusal(check_replaceable, out) == expected
    assert _refusal(check_replaceable, out, force=True) == expected + " (--force never replaces such a folder)"


def test_a_folder_that_cannot_be_listed_is_refused_with_the_reason(tmp_path, monkeypatch) -> None:
    out = tmp_path / "out"
    out.mkdir()

    def denied(path):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(os, "scandir", denied)
    assert _refusal(check_replaceable, out) == f"output folder {out}: could not be listed (Permission denied)"


def test_refine_output_refusals_name_the_output_as_given(tmp_path) -> None:
    inp = tmp_path / "in"
    inp.mkdir()
    assert _refusal(check_refine_output, inp / "o", [inp], cwd=tmp_path.parent) == (
        f"output folder {inp / 'o'}: lies inside the input {inp}; expected a folder apart from the input")
    assert _refusal(check_refine_output, tmp_path, [inp], cwd=tmp_path.parent) == (
        f"output folder {tmp_path}: is or contains the input {inp}; expected a folder apart from the input")
    assert _refusal(check_refine_output, tmp_path, [tmp_path.parent / "x"], cwd=inp) == (
        f"output folder {tmp_path}: is or contains the current folder {inp}; expected a new folder path")
    assert _refusal(check_refine_output, "/", [inp]) == "output folder /: is the root folder; expected a new folder path"


def test_refine_output_needs_force_for_an_output_without_marker(tmp_path) -> None:
    out = _previous_output(tmp_path / "out")
    (out / MARKER).unlink()
    with pytest.raises(InputError, match=f"no {MARKER}\\); pass --force"):
        check_refine_output(out, [tmp_path / "in.mcap"], cwd=tmp_path.parent)  # force is off by default
    assert check_refine_output(out, [tmp_path / "in.mcap"], force=True, cwd=tmp_path.parent) == out


def test_a_symlinked_output_is_judged_as_the_link_not_its_target(tmp_path) -> None:
    # OUT -> the input folder: the link itself is refused (replacing it must not touch the input)
    inp = tmp_path / "in"
    inp.mkdir()
    os.symlink(inp, tmp_path / "out")
    assert _refusal(check_refine_output, tmp_path / "out", [inp], cwd=tmp_path.parent) == (
        f"output folder {tmp_path / 'out'}: is a symbolic link; expected a new folder path")
    # a path through a symlinked folder is resolved: <link to input>/o lies inside the input
    os.symlink(inp, tmp_path / "via")
    assert "lies inside the input" in _refusal(check_refine_output, tmp_path / "via" / "o", [inp], cwd=tmp_path.parent)


def test_write_marker_makes_a_folder_ours(tmp_path) -> None:
    out = tmp_path / "out"
    out.mkdir()
    path = write_marker(out, "1.2.3")
    assert path == out / MARKER
    assert json.loads(path.read_text(encoding="utf-8")) == {"tool": "panoimager_ros", "version": "1.2.3"}
    assert json.loads(write_marker(out).read_text(encoding="utf-8"))["version"] == ""
    check_partial(out)  # a work folder holding the marker may be removed
    assert not is_previous_output(out)  # the marker alone is not a complete output
    (out / REPORT).write_text("{}")
    assert is_previous_output(out)
