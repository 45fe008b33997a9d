"""Loading the built C++/OpenMP kernel (rasterizer compositing, fused losses, Adam step).

The one loader every user of the kernel shares (:mod:`.rasterize_cpp`, :mod:`.losses_cpp`,
:mod:`.optim`), and :func:`ensure_built`, the node's first-use build into the user's cache; it
depends on :mod:`.build_ext` only, so none of them import each other for it.
"""

from __future__ import annotations

import functools
import importlib.util
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from types import ModuleType

from panoimager_ros.splat import build_ext


@functools.lru_cache(maxsize=1)
def load_extension() -> ModuleType | None:
    """The built kernel of the current sources (in the tree or the cache), or None (never compiles: see build_ext)."""
    path = build_ext.find_library()
    if path is None:
        return None
    try:
        spec = importlib.util.spec_from_file_location(build_ext.extension_name(), path)
        if spec is None or spec.loader is None:
            return None
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
    except (ImportError, OSError):
        return None
    return module


@dataclass(frozen=True)
class Rasterizer:
    """Which CPU rasterizer the fit runs, and why, as the node's start line says it."""

    cpp: bool
    detail: str

    def line(self) -> str:
        """``rasterizer: C++ kernels (CPU) (<library>)`` or ``rasterizer: PyTorch reference fallback ... (<why>)``."""
        name = "C++ kernels (CPU)" if self.cpp else "PyTorch reference fallback (CPU, slower)"
        return f"rasterizer: {name} ({self.detail})"


def ensure_built(log: Callable[[str], None] = print, build_missing: bool | None = None) -> Rasterizer:
    """Find the C++ extension, or build it into :func:`.build_ext.cache_dir` (first use); say which rasterizer runs.

    Args:
        log: where the one progress line goes while compiling (about a minute, once per torch version).
        build_missing: compile when no build exists; default: ``PANOIMAGER_BUILD_CPP`` (``1``: yes, ``0``: no),
            else yes for an installed package and no in a source checkout, whose Makefile builds in the tree.
    """
    found = build_ext.find_library()
    if found is not None and load_extension() is not None:
        return Rasterizer(True, str(found))
    if found is not None:
        return Rasterizer(False, f"{found} does not load with torch {build_ext.torch_version()}")
    if build_missing is None:
        build_missing = os.environ.get(build_ext.BUILD_ENV, "0" if build_ext.source_checkout() else "1") != "0"
    if not build_missing:
        how = "`make venv`" if build_ext.source_checkout() else f"unset {build_ext.BUILD_ENV}"
        return Rasterizer(False, f"no C++ build for torch {build_ext.torch_version()} in {build_ext.BUILD_DIR} or "
                                 f"{build_ext.cache_dir()}; build it with {how} or {build_ext.BUILD_ENV}=1")
    target = build_ext.cache_dir()
    busy = build_ext.held_lock(target)
    if busy is not None:
        return Rasterizer(False, f"another process is building the C++ rasterizer ({busy} exists)")
    log(f"building the C++ rasterizer into {target} "
        f"(first start with torch {build_ext.torch_version()}: a minute or more)")
    start = time.monotonic()
    try:
        build_ext.build(build_dir=target)
    except Exception as exc:  # noqa: BLE001 - any build failure (no compiler, no ninja, ...) means the reference
        return Rasterizer(False, f"the C++ build failed: {' '.join(str(exc).split())[:300]}")
    load_extension.cache_clear()
    if load_extension() is None:
        return Rasterizer(False, f"the C++ build in {target} does not load")
    return Rasterizer(True, f"{build_ext.find_library()}, built in {time.monotonic() - start:.0f} s")
