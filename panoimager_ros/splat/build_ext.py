"""Build the optional C++/OpenMP kernels (projection, binning, compositing, L_c, L_g, Adam) of the CPU fit.

    python -m panoimager_ros.splat.build_ext [--verbose]

Compiles the ``csrc/`` SOURCES with ``torch.utils.cpp_extension.load`` (ninja, ``-O3 -fopenmp``) into the
git-ignored ``panoimager_ros/splat/_cpp_build/`` and prints where the library went.

An installed package (``colcon build``, an apt install) has no in-tree build: :func:`ensure_built` (called once
when ``panoimager_node`` starts) compiles it on first use into the user's cache,
``$XDG_CACHE_HOME/panoimager/cpp`` (``~/.cache/panoimager/cpp``), and says in one line which rasterizer runs.
``PANOIMAGER_BUILD_CPP=0`` turns that off, ``=1`` turns it on in a source checkout too (where ``make`` builds in
the tree and a missing build means the fallback). A library is looked for in the tree first, then in the cache.
The module name carries a hash of the sources, flags and torch version, so a stale build is
never loaded (see :func:`panoimager_ros.splat.cpp_ext.load_extension`). A failed build
prints why and still exits 0: the rasterizer then falls back to the PyTorch reference.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import sys
import time
from pathlib import Path
from types import ModuleType

CSRC_DIR = Path(__file__).resolve().parent / "csrc"  # C++ sources
BUILD_DIR = Path(__file__).resolve().parent / "_cpp_build"  # build output (git-ignored)
# compiled translation units, relative to CSRC_DIR
SOURCES = ("composite.cpp", "composite_simd.cpp", "binning.cpp", "projection.cpp", "frustum.cpp", "photometric.cpp",
           "warp_loss.cpp", "adam.cpp", "freespace.cpp",
           "depth_terms.cpp")
HEADERS = ("kernels.h", "composite_common.h")  # included headers (part of the hash)
CFLAGS = ("-O3", "-fopenmp", "-fno-math-errno")  # compiler flags (no errno: sqrt vectorises; results unchanged)
LDFLAGS = ("-fopenmp",)  # linker flags
NAME_PREFIX = "panoimager_splat_cpp"  # Python module name prefix; the hash follows
BUILD_ENV = "PANOIMAGER_BUILD_CPP"  # "0": never compile on first use (the PyTorch reference runs)
STALE_LOCK_S = 900.0  # a build lock older than this is a killed build's (a build takes about a minute)


def extension_name() -> str:
    """Module name of the current sources: prefix + 12 hex digits of (sources, flags, torch version)."""
    import torch

    h = hashlib.sha256()
    for src in SOURCES + HEADERS:
        h.update((CSRC_DIR / src).read_bytes())
    h.update(" ".join(CFLAGS + LDFLAGS).encode())
    h.update(torch.__version__.encode())
    return f"{NAME_PREFIX}_{h.hexdigest()[:12]}"


def library_path() -> Path:
    """Where ``make``/this module build the extension of the current sources in the tree (it may not exist)."""
    return BUILD_DIR / f"{extension_name()}.so"


def cache_dir() -> Path:
    """The first-use build folder of an installed package: ``$XDG_CACHE_HOME/panoimager/cpp``."""
    return Path(os.environ.get("XDG_CACHE_HOME") or "~/.cache").expanduser() / "panoimager" / "cpp"


def source_checkout() -> bool:
    """Whether the package runs from its source tree (the Makefile beside it builds the kernels in the tree)."""
    return (CSRC_DIR.parents[2] / "Makefile").is_file()


def find_library() -> Path | None:
    """The built extension of the current sources: in the tree, else in the cache; None when neither has it."""
    name = f"{extension_name()}.so"
    return next((d / name for d in (BUILD_DIR, cache_dir()) if (d / name).is_file()), None)


def _ninja_on_path() -> None:
    """Let torch find the venv's ninja (pip's ``ninja`` package) when the venv is not activated."""
    bin_dir = str(Path(sys.executable).parent)
    path = os.environ.get("PATH", "")
    if bin_dir not in path.split(os.pathsep):
        os.environ["PATH"] = bin_dir + os.pathsep + path


def build(verbose: bool = False, build_dir: Path = BUILD_DIR) -> ModuleType:
    """Compile (or reuse an up-to-date build of) the extension into ``build_dir`` and return the loaded module."""
    from torch.utils import cpp_extension

    _ninja_on_path()
    os.environ.setdefault("MAX_JOBS", "2")
    build_dir.mkdir(parents=True, exist_ok=True)
    return cpp_extension.load(
        name=extension_name(),
        sources=[str(CSRC_DIR / s) for s in SOURCES],
        extra_cflags=list(CFLAGS),
        extra_ldflags=list(LDFLAGS),
        build_directory=str(build_dir),
        verbose=verbose,
    )


def held_lock(build_dir: Path) -> Path | None:
    """The torch build lock in ``build_dir`` when another build holds it; a stale one (a killed build) is removed.

    cpp_extension waits for as long as its ``lock`` file exists, so a build killed mid-way would make every
    later start wait forever.
    """
    lock = build_dir / "lock"
    try:
        age = time.time() - lock.stat().st_mtime
    except FileNotFoundError:
        return None
    if age > STALE_LOCK_S:
        lock.unlink(missing_ok=True)
        return None
    return lock


def torch_version() -> str:
    """The installed torch's version (the build is per torch version)."""
    import torch

    return str(torch.__version__)


def _remove_stale_builds() -> None:
    """Delete libraries of older sources (their hash no longer matches; they would never be loaded)."""
    current = library_path()
    for old in BUILD_DIR.glob(f"{NAME_PREFIX}_*.so"):
        if old != current:
            old.unlink(missing_ok=True)


def main(argv: list[str] | None = None) -> int:
    """Build the C++ kernel; returns 0, or 1 if it failed (the reference rasterizer is then used)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--verbose", action="store_true", help="show the compiler's output")
    args = ap.parse_args(argv)
    try:
        build(verbose=args.verbose)
    except Exception as exc:  # noqa: BLE001 - any build failure means: use the reference
        print(f"build_ext: the C++ rasterizer was NOT built ({type(exc).__name__}: {exc}); "
              "the PyTorch reference rasterizer will be used instead.")
        return 1
    _remove_stale_builds()
    print(f"build_ext: built the C++ rasterizer kernel: {library_path()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
