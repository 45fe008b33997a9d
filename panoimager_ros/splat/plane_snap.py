"""Gaussians of a map moved onto swept floor and ceiling planes (prior/layout_planes.py).

A pure rotation's map starts as a shell around the panoramas; the pose pass fits its colours and
the poses, but a Gaussian moves little in depth in a few hundred steps. Where the floor or the
ceiling was swept (:func:`panoimager_ros.prior.layout_planes.sweep_layout_planes`), every Gaussian
seen from the panoramas' mean centre steeper than ``min_elevation_deg`` towards it slides along
its ray from that centre onto the plane, its scales multiplied by the ratio of the distances: it
keeps its colour, its opacity and the solid angle it covers from the centre, so the map looks the
same from there and now agrees with the panoramas around it. The fit then goes on from this map.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from panoimager_ros.prior.layout_planes import LayoutPlanes
from panoimager_ros.splat.model import GaussianModel


def snap_to_planes(model: GaussianModel, planes: LayoutPlanes,
                   min_elevation_deg: float) -> tuple[GaussianModel, dict[str, int]]:
    """(a new model with the cap Gaussians on their plane, Gaussians moved per side); the input is unchanged.

    ``model`` is in the planes' units (world units: the planes come from the same poses).
    """
    means = model.means.detach().to(torch.float64).cpu().numpy()  # (N, 3)
    offsets = means - planes.centre
    radius = np.linalg.norm(offsets, axis=1)  # (N,)
    elev = (offsets / np.maximum(radius, 1e-12)[:, None]) @ planes.up  # (N,) sin of the elevation from the centre
    new_means, log_scales = model.means.detach().clone(), model.log_scales.detach().clone()
    moved: dict[str, int] = {}
    for plane in planes.accepted():
        assert plane.distance is not None
        sel = np.flatnonzero((plane.side.sign * elev > math.sin(math.radians(min_elevation_deg))) & (radius > 1e-9))
        factor = plane.distance / np.abs(elev[sel]) / radius[sel]  # (K,) new distance / old, along the same ray
        idx = torch.as_tensor(sel, device=new_means.device)
        new_means[idx] = torch.as_tensor(planes.centre + offsets[sel] * factor[:, None], dtype=new_means.dtype,
                                         device=new_means.device)
        log_scales[idx] += torch.as_tensor(np.log(factor), dtype=log_scales.dtype, device=log_scales.device)[:, None]
        moved[plane.side.value] = len(sel)
    info = dict(model.init_info)
    info["snapped_to_planes"] = moved
    return GaussianModel(new_means, model.quats_wxyz.detach(), log_scales, model.opacity_logits.detach(),
                         model.color_logits.detach(), info), moved
