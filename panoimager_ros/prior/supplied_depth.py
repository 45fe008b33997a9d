"""Use a supplied depth source (depth panoramas from a depth camera, LiDAR, a simulator).

When every panorama carries ``Panorama.depth`` (ERP ray depth in metres, 0 = unknown), the
classical prior uses it instead of its own plane sweep, at full confidence where it is
valid. The supplied depth is metric, so it also fixes the scale of the poses:

* with a plane-swept depth available (enough parallax), the pose scale is the median ratio
  supplied / swept over pixels confident in both;
* under pure rotation the translations are zero, so the depth alone gives the geometry.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

from panoimager_ros.core.errors import InputError
from panoimager_ros.core.types import Panorama


def supplied_depths(panoramas: Sequence[Panorama], height: int) -> list[np.ndarray] | None:
    """Every panorama's supplied depth resampled (nearest) to (height, 2 height), or None if any lacks one."""
    if not panoramas or any(p.depth is None for p in panoramas):
        return None
    out = []
    for i, p in enumerate(panoramas):
        d = np.asarray(p.depth, dtype=np.float32)
        if d.ndim != 2 or d.shape[1] != 2 * d.shape[0]:
            raise InputError(f"depth of panorama {i}", f"expected an (H, 2H) ERP ray-depth map, got shape {d.shape}")
        d = np.where(np.isfinite(d) & (d > 0), d, 0.0).astype(np.float32)
        out.append(cv2.resize(d, (2 * height, height), interpolation=cv2.INTER_NEAREST))
    return out


def scale_from_overlap(supplied: list[np.ndarray], swept: list[np.ndarray], conf: list[np.ndarray],
                       min_conf: float = 0.5, min_pixels: int = 50) -> float | None:
    """Median supplied / swept depth over pixels valid in both; None if too few such pixels."""
    ratios = [s[(c >= min_conf) & (w > 0) & (s > 0)] / w[(c >= min_conf) & (w > 0) & (s > 0)]
              for s, w, c in zip(supplied, swept, conf)]
    r = np.concatenate(ratios) if ratios else np.zeros(0)
    return float(np.median(r)) if r.size >= min_pixels else None
