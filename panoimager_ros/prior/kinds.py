"""The geometry-prior backends by name (no imports: the CLI and the node's config use it).

:mod:`panoimager_ros.prior.factory` builds them; it re-exports :class:`PriorKind`.
"""

from __future__ import annotations

import enum


class PriorKind(enum.Enum):
    """Geometry-prior backend."""

    CLASSICAL = "classical"  # embedded feature matching + pose averaging + plane sweep (no SfM, no weights)
    DA3 = "da3"  # Depth Anything 3 multi-view model (local checkpoint)
    VGGT = "vggt"  # VGGT multi-view model (optional package + local checkpoint)
    ORACLE = "oracle"  # ground-truth poses and depth (benchmarks only)
