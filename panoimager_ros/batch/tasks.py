"""The tasks of ``panoimager batch``: which inputs, under which names, and which ones still need a run.

Every argument that is a bag (``.mcap`` / ``.db3`` file, folder with ``metadata.yaml``) or an image
folder (ERP ``jpg``/``png`` files directly inside) is one task. Any other folder is searched (its
paths matching ``--glob``, ``**/*`` by default) for bags and image folders; a match inside another
match (the ``.mcap`` of a bag folder) is part of that one. Each task writes ``ROOT/<name>/`` under
the output contract of ``refine`` (io/output_contract.py). Names come from the input's name; two
inputs with the same name get their parent folder's name in front (``robot1_shift``,
``robot2_shift``), then ``_2``, ``_3``... in the order given, so a rerun with the same arguments
gives every input the same folder (what ``--resume`` needs).
"""

from __future__ import annotations

import json
import re
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from panoimager_ros.core.errors import InputError
from panoimager_ros.io.inputs import IMAGE_SUFFIXES, is_bag
from panoimager_ros.io.output_contract import PARTIAL_SUFFIX, REPORT, is_previous_output

BAG_SUFFIXES = (".mcap", ".db3")  # a bag file's name loses its suffix in its task's name
DEFAULT_GLOB = "**/*"  # what a folder argument is searched with when --glob is not given
WORK_DIR = ".batch"  # ROOT/.batch/: the batch's own files (marker, per-task logs); never a task name
BATCH_MARKER = ".panoimager-batch"  # ROOT/.batch/<this>: "a panoimager batch root"
_UNSAFE = re.compile(r"[^A-Za-z0-9._-]+")  # characters a folder name gets "_" for


@dataclass(frozen=True)
class TaskSpec:
    """One input and where its output goes (picklable: it travels to a Ray worker)."""

    name: str  # folder name under ROOT, unique in the batch
    input: str  # absolute path of the bag or image folder, as the workers see it
    output: str  # absolute path ROOT/<name>
    force: bool = False  # replace a half-written or older output of ours (a crashed run, --resume)


def is_input(path: Path) -> bool:
    """True for a bag, or a folder holding ERP images directly."""
    if is_bag(path):
        return True
    return path.is_dir() and any(p.suffix.lower() in IMAGE_SUFFIXES and p.is_file() for p in path.iterdir())


def _inside(inner: Path, outer: Path) -> bool:
    return inner == outer or outer in inner.parents


def _search(folder: Path, pattern: str, root: Path) -> list[Path]:
    """Inputs found under ``folder`` (sorted), none inside ``root`` nor inside another match."""
    try:
        found = sorted({p.resolve() for p in folder.glob(pattern) if not _inside(p.resolve(), root) and is_input(p)})
    except (OSError, ValueError) as exc:
        raise InputError(f"folder {folder}", f"could not be searched with --glob {pattern!r} ({exc})") from exc
    return [p for p in found if not any(q != p and _inside(p, q) for q in found)]


def discover_inputs(args: list[str], root: Path, pattern: str | None = None) -> list[Path]:
    """The inputs of a batch (absolute, in the order given, each once); InputError names a bad argument."""
    out: list[Path] = []
    for arg in args:
        path = Path(arg)
        if not path.exists():
            raise InputError(arg, "path does not exist; expected a bag, an image folder or a folder of them")
        real = path.resolve()
        if is_bag(path) or (pattern is None and is_input(path)):
            found = [real]
        elif path.is_dir():
            found = _search(path, pattern or DEFAULT_GLOB, root)
            if not found:
                raise InputError(f"folder {arg}", f"holds no bag or image folder matching --glob "
                                                  f"{pattern or DEFAULT_GLOB!r}")
        else:
            raise InputError(arg, "is neither a bag (.mcap, .db3) nor a folder; expected a bag or an image folder")
        out += [p for p in found if p not in out]
    return out


def _base_name(path: Path) -> str:
    stem = path.stem if path.suffix in BAG_SUFFIXES else path.name
    name = _UNSAFE.sub("_", stem).lstrip("._") or "input"
    return name + "_" if name.endswith(PARTIAL_SUFFIX) else name  # OUT.partial is the contract's work folder


def task_names(inputs: list[Path]) -> list[str]:
    """A distinct folder name per input (see module doc)."""
    names = [_base_name(p) for p in inputs]
    groups: dict[str, list[int]] = defaultdict(list)
    for i, n in enumerate(names):
        groups[n].append(i)
    for members in groups.values():
        if len(members) > 1:
            for i in members:
                names[i] = f"{_base_name(inputs[i].parent)}_{names[i]}"
    seen: dict[str, int] = {}
    for i, n in enumerate(names):
        seen[n] = seen.get(n, 0) + 1
        if seen[n] > 1:
            names[i] = f"{n}_{seen[n]}"
    return names


def read_report(out: Path) -> dict[str, Any] | None:
    """``out/report.json`` as a dictionary, or None when absent or unreadable."""
    try:
        data = json.loads((out / REPORT).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def is_finished(out: Path) -> bool:
    """True for a complete previous output whose run succeeded (``--resume`` skips it)."""
    if not is_previous_output(out):
        return False
    report = read_report(out)
    return report is not None and report.get("status", "ok") == "ok"


def plan_tasks(inputs: list[Path], root: Path, resume: bool, force: bool) -> tuple[list[TaskSpec], list[TaskSpec]]:
    """(tasks to run, tasks skipped as finished by ``--resume``) in input order."""
    run: list[TaskSpec] = []
    skipped: list[TaskSpec] = []
    for path, name in zip(inputs, task_names(inputs), strict=True):
        out = root / name
        if resume and is_finished(out):
            skipped.append(TaskSpec(name, str(path), str(out)))
            continue
        # --resume reruns a failed or half-written output of ours; force never replaces a user's files
        run.append(TaskSpec(name, str(path), str(out), force=force or resume))
    return run, skipped
