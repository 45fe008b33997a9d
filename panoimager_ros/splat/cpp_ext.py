"""Loading the built C++/OpenMP kernel (rasterizer compositing, fused losses, Adam step).

The one loader every user of the kernel shares (:mod:`.rasterize_cpp`, :mod:`.losses_cpp`,
:mod:`.optim`); it depends on :mod:`.build_ext` only, so none of them import each other for it.
"""

from __future__ import annotations

import functools
import importlib.util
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
