"""Load a GaussianModel back from an INRIA-layout ``gaussians.ply`` (for ``panoimager render``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from panoimager_ros.core.errors import InputError
from panoimager_ros.splat.export import read_gaussians_ply
from panoimager_ros.splat.model import GaussianModel


def load_model(path: str | Path) -> GaussianModel:
    """Read ``gaussians.ply`` into a GaussianModel (colour from the SH DC term, clipped to (0, 1))."""
    p = Path(path)
    if not p.exists():
        raise InputError(str(p), "no gaussians.ply there; expected a `panoimager refine` output folder")
    g = read_gaussians_ply(p)
    colors = np.clip(g.colors, 0.01, 0.99)
    return GaussianModel(
        torch.from_numpy(g.means), torch.from_numpy(g.quats_wxyz), torch.from_numpy(g.log_scales),
        torch.from_numpy(g.opacity_logits), torch.logit(torch.from_numpy(colors.astype(np.float32))),
        init_info={"init": "ply", "path": str(p)},
    )
