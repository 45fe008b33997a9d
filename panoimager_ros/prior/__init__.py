"""Geometry-prior stage: per-chart poses and depth with no SfM."""

from __future__ import annotations

import importlib
from typing import Any

# Public names, resolved lazily (PEP 562) so that importing this package imports neither
# torch nor cv2: name -> defining submodule.
_EXPORTS = {
    "PriorKind": "factory",
    "PriorConfig": "factory",
    "make_prior": "factory",
    "ClassicalConfig": "factory",
    "Da3Config": "da3",
    "Da3Prior": "da3",
    "Da3RefView": "da3",
    "VggtConfig": "vggt",
    "VggtPrior": "vggt",
    "OracleConfig": "oracle",
    "OraclePrior": "oracle",
    "snap_to_rig": "rig",
    "align_scale": "rig",
    "RigResiduals": "rig",
    "Sim3": "rig",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{module}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))
