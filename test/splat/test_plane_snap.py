"""splat/plane_snap.py: a shell's floor and ceiling Gaussians moved onto swept planes."""

from __future__ import annotations

import math

import numpy as np
import torch

from panoimager_ros.prior.layout_planes import LayoutPlane, LayoutPlanes, PlaneSide
from panoimager_ros.splat.model import GaussianModel
from panoimager_ros.splat.plane_snap import snap_to_planes


def _shell(n: int = 2000, radius: float = 3.0, centre=(0.5, -0.2, 1.0)) -> GaussianModel:
    rng = np.random.default_rng(0)
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    means = torch.as_tensor(np.asarray(centre) + radius * d, dtype=torch.float32)
    quats = torch.nn.functional.normalize(torch.randn(n, 4), dim=-1)
    return GaussianModel(means, quats, torch.full((n, 3), math.log(0.05)), torch.zeros(n), torch.randn(n, 3),
                         {"init": "pose_pass"})


def test_cap_gaussians_land_on_their_plane_and_keep_their_look_from_the_centre() -> None:
    centre, up = np.array([0.5, -0.2, 1.0]), np.array([0.0, -1.0, 0.0])
    model = _shell()
    before = model.means.detach().clone()
    planes = LayoutPlanes(up, centre, [LayoutPlane(PlaneSide.FLOOR, 1.2, 0.9, 0.5),
                                       LayoutPlane(PlaneSide.CEILING, None, 0.2, 0.0, "no texture")])
    snapped, moved = snap_to_planes(model, planes, 50.0)
    off = before.numpy().astype(np.float64) - centre
    elev = (off / np.linalg.norm(off, axis=1, keepdims=True)) @ up
    floor = elev < -math.sin(math.radians(50.0))
    assert moved == {"floor": int(floor.sum())} and 0 < moved["floor"] < len(elev)
    new = snapped.means.detach().numpy().astype(np.float64) - centre
    assert np.allclose(new[floor] @ up, -1.2, atol=1e-5)  # on the floor plane
    dirs_before = off / np.linalg.norm(off, axis=1, keepdims=True)
    dirs_after = new / np.linalg.norm(new, axis=1, keepdims=True)
    assert np.allclose(dirs_before, dirs_after, atol=1e-5)  # along their own ray from the centre
    ratio = np.linalg.norm(new, axis=1) / np.linalg.norm(off, axis=1)
    got = torch.exp(snapped.log_scales - model.log_scales).detach().numpy()[:, 0]
    assert np.allclose(got, ratio, rtol=1e-4)  # the same solid angle
    assert np.allclose(new[~floor], off[~floor], atol=1e-5)  # the rest and the ceiling (not accepted) stay
    assert torch.equal(snapped.color_logits, model.color_logits) and torch.equal(snapped.opacity_logits, model.opacity_logits)
    assert torch.equal(model.means, before)  # the input is not changed
    assert snapped.init_info == {"init": "pose_pass", "snapped_to_planes": {"floor": moved["floor"]}}


def test_no_accepted_plane_moves_nothing() -> None:
    model = _shell()
    planes = LayoutPlanes(np.array([0.0, -1.0, 0.0]), np.zeros(3), [LayoutPlane(PlaneSide.FLOOR, None, 0.1, 0.0, "x")])
    snapped, moved = snap_to_planes(model, planes, 50.0)
    assert moved == {} and torch.allclose(snapped.means, model.means) and torch.allclose(snapped.log_scales, model.log_scales)
