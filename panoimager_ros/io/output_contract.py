"""Which folders a refinement may write into, so that no run ever loses a user's files.

A refinement output folder (the CLI's ``OUT``, the node's ``job_N/``) may be written only when it
does not exist, is empty, or is a previous panoimager output. A previous output is recognised by
its ``report.json`` *and* the marker file :data:`MARKER` (written first into every new output),
and by holding nothing but the names the output contract defines (:func:`foreign_entries`).
``force`` also accepts a folder holding only contract names but lacking the marker or the report
(an output of an older version, or one a crash left half-written); it never accepts a folder
holding anything else. The folder then is replaced whole and atomically (io_utils.atomic_dir).

Every refusal is an :class:`InputError` naming the folder and why, raised before any work.
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

from panoimager_ros.core.errors import InputError

MARKER = ".panoimager-output"  # marker file written first into every output folder
REPORT = "report.json"  # written last; with MARKER, says "a complete previous output"
TOP_FILES = frozenset({"poses.tum", "gaussians.ply", "cloud.ply", REPORT, "results.mcap", MARKER})  # contract files
SUB_FOLDERS = {"renders": re.compile(r"render_\d{3,}\.png"),
               "completed": re.compile(r"completed_\d{3,}\.png"),
               "inputs": re.compile(r"input_\d{3,}\.png")}  # contract folder -> its file names
PARTIAL_SUFFIX = ".partial"  # the folder is built as <OUT>.partial and renamed when complete
SHOW_AT_MOST = 3  # foreign names quoted in a refusal


def foreign_entries(folder: Path) -> list[str]:
    """Entries of ``folder`` (relative paths) that the output contract does not name, sorted."""
    foreign: list[str] = []
    for entry in sorted(os.scandir(folder), key=lambda e: e.name):
        if entry.name in TOP_FILES and entry.is_file(follow_symlinks=False):
            continue
        pattern = SUB_FOLDERS.get(entry.name)
        if pattern is not None and entry.is_dir(follow_symlinks=False):
            foreign += [f"{entry.name}/{sub.name}" for sub in sorted(os.scandir(entry.path), key=lambda e: e.name)
                        if not (pattern.fullmatch(sub.name) and sub.is_file(follow_symlinks=False))]
            continue
        foreign.append(entry.name + ("/" if entry.is_dir(follow_symlinks=False) else ""))
    return foreign


def is_previous_output(folder: Path) -> bool:
    """True for a complete panoimager output: marker, report.json and only contract names."""
    return (folder.is_dir() and not folder.is_symlink() and (folder / MARKER).is_file()
            and (folder / REPORT).is_file() and not foreign_entries(folder))


def write_marker(folder: Path, version: str = "") -> Path:
    """Write the marker file into a new output folder (first thing, so a half-built one is ours too)."""
    path = folder / MARKER
    path.write_text(json.dumps({"tool": "panoimager_ros", "version": version}) + "\n", encoding="utf-8")
    return path


def check_replaceable(out: Path, force: bool = False, what: str = "output folder") -> None:
    """Raise InputError unless ``out`` is absent, empty, or a previous output (see module doc)."""
    if out.is_symlink():
        raise InputError(f"{what} {out}", "is a symbolic link; expected a new folder path")
    if not out.exists():
        return
    if not out.is_dir():
        raise InputError(f"{what} {out}", "is an existing file; expected a new or empty folder, "
                                          "or a previous panoimager output")
    try:
        foreign = foreign_entries(out)
    except OSError as exc:
        raise InputError(f"{what} {out}", f"could not be listed ({exc.strerror or exc})") from exc
    if foreign:
        shown = ", ".join(foreign[:SHOW_AT_MOST]) + (", ..." if len(foreign) > SHOW_AT_MOST else "")
        extra = " (--force never replaces such a folder)" if force else ""
        raise InputError(f"{what} {out}", f"holds files that are not a panoimager output ({shown}); "
                                          f"expected a new or empty folder, or a previous output{extra}")
    if not any(out.iterdir()) or force:
        return
    missing = [n for n in (MARKER, REPORT) if not (out / n).is_file()]
    if missing:
        raise InputError(f"{what} {out}", f"looks like an incomplete or older panoimager output (no "
                                          f"{' or '.join(missing)}); pass --force to replace it")


def check_partial(partial: Path) -> None:
    """``<OUT>.partial`` may be removed only when absent or left by an earlier run of ours."""
    if partial.is_symlink() or (partial.exists() and not (partial.is_dir() and (partial / MARKER).is_file())):
        raise InputError(f"folder {partial}", "exists and is not a panoimager work folder; move it away first")


def _within(inner: Path, outer: Path) -> bool:
    return inner == outer or outer in inner.parents


def check_refine_output(out: str | os.PathLike[str], inputs: list[str | os.PathLike[str]],
                        force: bool = False, cwd: Path | None = None) -> Path:
    """Validate ``refine -o OUT`` before any work; returns OUT as an absolute path.

    Refuses OUT when it is, contains or lies inside an input, is the current folder or one above
    it, is a file or a symbolic link, or is a folder the contract does not allow replacing.
    """
    real = Path(out).resolve() if not Path(out).is_symlink() else Path(os.path.abspath(out))
    name = f"output folder {out}"
    if real.parent == real:
        raise InputError(name, "is the root folder; expected a new folder path")
    here = (cwd or Path.cwd()).resolve()
    for src in inputs:
        src_real = Path(src).resolve()
        if _within(src_real, real):
            raise InputError(name, f"is or contains the input {src}; expected a folder apart from the input")
        if _within(real, src_real):
            raise InputError(name, f"lies inside the input {src}; expected a folder apart from the input")
    if _within(here, real):
        raise InputError(name, f"is or contains the current folder {here}; expected a new folder path")
    check_replaceable(Path(out), force)
    check_partial(real.with_name(real.name + PARTIAL_SUFFIX))
    return real
