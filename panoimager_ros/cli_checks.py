"""Argument checks of the ``panoimager`` verbs, run before any work starts.

Each check raises an :class:`InputError` naming the argument and what was expected, which the CLI
prints as one line (exit 2). Also: a one-line argparse parser and the SIGTERM handler, so that a
terminated run cleans its ``OUT.partial`` like an interrupted one and keeps the old output.
"""

from __future__ import annotations

import argparse
import math
import os
import signal
import sys
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, NoReturn

import numpy as np

from panoimager_ros.core.errors import InputError

MIN_RENDER_HEIGHT = 8  # px: smallest ERP render height (--size 16x8)
MIN_QUAT_NORM = 1e-6  # a quaternion shorter than this has no direction to normalise
RENDER_NAME_PREFIX = "render_"  # --poses writes render_NNN.png
EXIT_TERMINATED = 128 + signal.SIGTERM  # the shell's code for a SIGTERM-ended command


class OneLineParser(argparse.ArgumentParser):
    """An ArgumentParser whose usage errors are one line on stderr (exit 2), like every other error."""

    def error(self, message: str) -> NoReturn:
        """Print one ``prog: error: ...`` line and exit 2 (argparse prints the usage too)."""
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


class Terminated(BaseException):
    """Raised in the main thread on SIGTERM; a BaseException, so no ``except Exception`` swallows it."""


class Interrupted(KeyboardInterrupt):
    """Raised in the main thread on SIGINT instead of a plain KeyboardInterrupt.

    A subclass, so every ``except KeyboardInterrupt`` cleanup still runs. It exists because CPython
    marks a plain KeyboardInterrupt that escapes nested code (an import, an ``exec``) as unhandled,
    even when the CLI catches it later, and then ends the process by SIGINT (rc -2) instead of 130:
    a Ctrl-C that landed while torch imported ``torch._dynamo`` did exactly that.
    """


def _raise_terminated(signum: int, _frame: Any) -> None:
    raise Terminated(f"signal {signum}")


def _raise_interrupted(signum: int, _frame: Any) -> None:
    raise Interrupted(f"signal {signum}")


def install_signal_handlers(handlers: Mapping[int, Any]) -> Callable[[], None]:
    """Install ``{signal: handler}``; returns a function that restores the previous handlers."""
    previous = {sig: signal.signal(sig, handler) for sig, handler in handlers.items()}

    def restore() -> None:
        for sig, handler in previous.items():
            signal.signal(sig, handler)

    return restore


def install_termination_handler() -> Callable[[], None]:
    """SIGTERM -> :class:`Terminated`, SIGINT -> :class:`Interrupted`, so atomic_dir removes
    ``OUT.partial``, the old output stays, and the exit code is 143 or 130 every time.

    Returns a function that restores the previous handlers.
    """
    return install_signal_handlers({signal.SIGTERM: _raise_terminated, signal.SIGINT: _raise_interrupted})


def parse_pose(text: str) -> np.ndarray:
    """``"tx ty tz qx qy qz qw"`` (quat xyzw, normalised here) -> world_from_cam (4, 4)."""
    from panoimager_ros.geometry.se3 import make_pose, quat_wxyz_to_matrix, quat_xyzw_to_wxyz

    try:
        vals = [float(x) for x in text.replace(",", " ").split()]
    except ValueError:
        vals = []
    if len(vals) != 7:
        raise InputError("--pose", f'expected 7 numbers "tx ty tz qx qy qz qw", got {text!r}')
    if not all(math.isfinite(v) for v in vals):
        raise InputError("--pose", f"expected finite numbers (no nan or inf), got {text!r}")
    q_xyzw = np.array(vals[3:], dtype=np.float64)
    norm = float(np.linalg.norm(q_xyzw))
    if norm < MIN_QUAT_NORM:
        raise InputError("--pose", f"expected a non-zero quaternion qx qy qz qw (norm {norm:.3g}), got {text!r}")
    return make_pose(quat_wxyz_to_matrix(quat_xyzw_to_wxyz(q_xyzw / norm)), np.array(vals[:3]))


def parse_render_size(text: str) -> int:
    """``"WxH"`` with W = 2H and H >= MIN_RENDER_HEIGHT -> H."""
    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise InputError("--size", f"expected WxH, got {text!r}") from None
    if w != 2 * h or h < MIN_RENDER_HEIGHT:
        raise InputError("--size", f"expected a 2:1 size of at least {2 * MIN_RENDER_HEIGHT}x{MIN_RENDER_HEIGHT} "
                                   f"such as 1024x512, got {text}")
    return h


def check_output_file(path: str | os.PathLike[str], arg: str, force: bool) -> Path:
    """A file the verb will write: not a folder, not an existing file (unless ``force``), in a writable folder."""
    from panoimager_ros.io.atomic import ensure_writable_dir

    p = Path(path)
    if p.is_dir():
        raise InputError(f"{arg} {p}", "is a folder; expected a file path")
    if p.exists() or p.is_symlink():
        if not force:
            raise InputError(f"{arg} {p}", "exists; expected a new file path (pass --force to replace it)")
        if not p.is_file() or p.is_symlink():
            raise InputError(f"{arg} {p}", "is not a regular file; expected a new file path")
    ensure_writable_dir(p.parent if str(p.parent) else Path("."), f"folder of {arg}")
    return p


def check_render_folder(path: str | os.PathLike[str], force: bool) -> Path:
    """``render --poses -o DIR``: new or empty, or (with ``force``) holding only earlier render_NNN.png."""
    from panoimager_ros.io.atomic import ensure_writable_dir

    p = Path(path)
    if p.exists() and not p.is_dir():
        raise InputError(f"-o {p}", "is a file; expected a folder for the renders of --poses")
    if p.is_dir():
        names = sorted(e.name for e in os.scandir(p))
        foreign = [n for n in names if not (n.startswith(RENDER_NAME_PREFIX) and n.endswith(".png"))]
        if foreign:
            raise InputError(f"-o {p}", f"holds other files ({', '.join(foreign[:3])}); expected a new or empty folder")
        if names and not force:
            raise InputError(f"-o {p}",
                             "holds earlier renders; expected a new or empty folder (pass --force to replace them)")
    return ensure_writable_dir(p, "-o folder")


def load_model_checked(result: str | os.PathLike[str]) -> Any:
    """The GaussianModel of a refine output folder; any unreadable or malformed PLY is an InputError."""
    from panoimager_ros.splat.model_io import load_model

    folder = Path(result)
    if not folder.is_dir():
        raise InputError(f"result {folder}", "expected a `panoimager refine` output folder (holding gaussians.ply)")
    ply = folder / "gaussians.ply"
    try:
        model = load_model(ply)
    except InputError:
        raise
    except Exception as exc:  # plyfile and numpy raise many unrelated types for a broken file
        raise InputError(str(ply), f"expected a readable INRIA Gaussian PLY ({type(exc).__name__}: {exc})") from exc
    n = int(model.num_gaussians)
    finite = all(bool(np.isfinite(t.detach().cpu().numpy()).all()) for t in
                 (model.means, model.log_scales, model.opacity_logits, model.colors))
    if n == 0 or not finite:
        raise InputError(str(ply), f"expected a non-empty Gaussian PLY of finite values (got {n} Gaussians"
                                   f"{'' if finite else ', some non-finite'})")
    return model


def check_bench_output(path: str | os.PathLike[str]) -> Path:
    """``bench -o DIR``: new, empty, or a previous bench folder (holding metrics.json)."""
    from panoimager_ros.io.atomic import ensure_writable_dir

    p = Path(path)
    if p.exists() and not p.is_dir():
        raise InputError(f"bench output {p}", "is a file; expected a folder")
    if p.is_dir() and any(p.iterdir()) and not (p / "metrics.json").is_file():
        raise InputError(f"bench output {p}", "holds files that are not a bench output (no metrics.json); "
                                              "expected a new or empty folder, or a previous bench folder")
    return ensure_writable_dir(p, "bench output directory")


def print_error(prog: str, exc: BaseException, stream: Any | None = None) -> None:
    """The one error line: ``prog: error: <message on one line>``."""
    text = " ".join(str(exc).split())
    print(f"{prog}: error: {text}", file=stream or sys.stderr)
