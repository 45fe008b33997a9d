"""Scale normalisation of the fit: every length-valued setting means the same in any world.

Priors that are up to scale (the classical prior fixes its first baseline to 1) give worlds
whose units can be 0.1 m or 10 m. The loss thresholds (``tau_d``, ``huber_delta``), the
depth terms' magnitudes and the densification sizes all assume a room-sized world, so the fit
runs in a world scaled by ``s = reference_depth / median confident prior depth`` and the
model is scaled back by ``1 / s`` at the end. For a metric indoor prior ``s`` is close to 1.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace
from typing import Any

import numpy as np
import torch

from panoimager_ros.splat.model import GaussianModel


def median_confident_depth(views: Sequence[Any], conf_threshold: float) -> float | None:
    """Median z-depth over the captured views' pixels with depth > 0 and confidence >= threshold."""
    parts = []
    for v in views:
        if getattr(v, "synthetic", False) or v.depth is None:
            continue
        d = np.asarray(v.depth, dtype=np.float64)
        c = np.ones_like(d) if v.depth_conf is None else np.asarray(v.depth_conf, dtype=np.float64)
        parts.append(d[np.isfinite(d) & (d > 0) & (c >= conf_threshold)])
    d = np.concatenate(parts) if parts else np.zeros(0)
    return float(np.median(d)) if d.size else None


def scale_view(view: Any, s: float) -> Any:
    """A TrainView in the world x' = s x: translation and depth scale by s, rotation and K do not."""
    cam = np.asarray(view.cam_from_world, dtype=np.float64).copy()
    cam[:3, 3] *= s
    depth = None if view.depth is None else np.asarray(view.depth, dtype=np.float32) * np.float32(s)
    return replace(view, cam_from_world=cam, depth=depth)


def normalise_views(views: Sequence[Any], reference_depth: float, conf_threshold: float) -> tuple[list[Any], float]:
    """(views in the normalised world, s); s = 1 when reference_depth <= 0 or no confident depth."""
    med = median_confident_depth(views, conf_threshold) if reference_depth > 0 else None
    if med is None or not math.isfinite(med) or med <= 0:
        return list(views), 1.0
    s = reference_depth / med
    return [scale_view(v, s) for v in views], s


def rescale_model(model: GaussianModel, s: float) -> GaussianModel:
    """The same Gaussians in the world x' = s x (means and scales multiply by s)."""
    if s == 1.0:
        return model
    with torch.no_grad():
        return GaussianModel(model.means * s, model.quats_wxyz, model.log_scales + math.log(s), model.opacity_logits,
                             model.color_logits, dict(model.init_info))
