"""Atomic output writing: a crash never leaves a half-written file or job folder.

Files are written to a temporary name in the destination folder and moved into
place with :func:`os.replace` (atomic on POSIX). A job's folder is built as
``<name>.partial`` and renamed when complete.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from panoimager_ros.core.errors import InputError
from panoimager_ros.io.output_contract import PARTIAL_SUFFIX, check_partial, check_replaceable, write_marker

_UMASK = os.umask(0)
os.umask(_UMASK)
FILE_MODE = 0o666 & ~_UMASK  # what open() would give; mkstemp's 0600 is too strict for outputs


def ensure_writable_dir(path: str | os.PathLike[str], name: str = "output directory") -> Path:
    """Create ``path`` if needed and check that files can be written there."""
    p = Path(path)
    try:
        p.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=p, prefix=".probe-", delete=True):
            pass
    except OSError as exc:
        raise InputError(f"{name} {p}", f"expected a writable directory ({exc.strerror or exc})") from exc
    return p


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; move it onto ``path`` only if the block succeeds."""
    dst = Path(path)
    dst.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=dst.parent, prefix=f".{dst.name}.", suffix=".tmp")
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        os.chmod(tmp_path, FILE_MODE)
        os.replace(tmp_path, dst)
    finally:
        if tmp_path.exists():
            tmp_path.unlink()


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically; returns the path."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def atomic_write_text(path: str | os.PathLike[str], text: str) -> Path:
    """Write UTF-8 ``text`` to ``path`` atomically; returns the path."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path: str | os.PathLike[str], obj: Any) -> Path:
    """Write ``obj`` as indented, key-sorted JSON to ``path`` atomically; returns the path."""
    return atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=True, default=_json_default) + "\n")


def atomic_write_png(path: str | os.PathLike[str], rgb: np.ndarray) -> Path:
    """Write an (H, W, 3) RGB (uint8, or float in [0, 1]) or (H, W) image as PNG."""
    import cv2

    img = np.asarray(rgb)
    if img.dtype != np.uint8:
        img = (np.clip(np.nan_to_num(img.astype(np.float64)), 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
    ok, buf = cv2.imencode(".png", img)
    if not ok:
        raise InputError(str(path), "could not encode the image as PNG")
    return atomic_write_bytes(path, buf.tobytes())


@contextlib.contextmanager
def atomic_dir(path: str | os.PathLike[str], force: bool = False) -> Iterator[Path]:
    """Build an output folder as ``<path>.partial`` and rename it to ``path`` on success.

    ``path`` must be absent, empty or a previous panoimager output (output_contract; ``force``
    also accepts a contract-only folder lacking the marker); anything else is refused with an
    InputError before any work. The marker file is written first. On any exception
    (cancellation, SIGINT, SIGTERM included) the partial folder is removed, so that no
    half-written output folder is left behind; an existing ``path`` is replaced only once the
    new folder is complete.
    """
    from panoimager_ros import __version__

    dst = Path(os.path.abspath(path))
    partial = dst.with_name(dst.name + PARTIAL_SUFFIX)
    check_replaceable(dst, force)
    check_partial(partial)
    if partial.exists():
        shutil.rmtree(partial)
    partial.mkdir(parents=True)
    try:
        write_marker(partial, __version__)
        yield partial
    except BaseException:
        shutil.rmtree(partial, ignore_errors=True)
        raise
    try:
        check_replaceable(dst, force)  # again: something may have been written there meanwhile
    except InputError as exc:
        raise InputError(exc.input_name, f"{exc.expected}; the new output was kept in {partial}") from exc
    move_into_place(partial, dst)


def move_into_place(built: Path, dst: Path) -> None:
    """os.replace ``built`` onto ``dst``: a file onto a file, or a complete folder onto a folder.

    An existing folder is first renamed to a fresh hidden name beside it (never a fixed name
    that a user's file could hold), then removed once ``built`` is in place.
    """
    built, dst = Path(built), Path(dst)
    if dst.exists() and built.is_dir() != dst.is_dir():
        kind = "a folder" if built.is_dir() else "a file"
        raise InputError(f"output {dst}", f"exists and is not {kind}; expected a new path or a previous {kind}")
    if not (built.is_dir() and dst.exists()):
        os.replace(built, dst)
        return
    old = Path(tempfile.mkdtemp(dir=dst.parent, prefix=f".{dst.name}.old-"))
    os.replace(dst, old)  # onto the new empty folder: atomic on POSIX
    try:
        os.replace(built, dst)
    except BaseException:
        os.replace(old, dst)
        raise
    shutil.rmtree(old, ignore_errors=True)


def _json_default(o: Any) -> Any:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.bool_):
        return bool(o)
    if hasattr(o, "value") and hasattr(o, "name"):  # enums
        return o.value
    if isinstance(o, Path):
        return str(o)
    return str(o)
