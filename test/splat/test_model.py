"""Tests of panoimager_ros/splat/model.py."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest
import torch

from panoimager_ros.core.errors import InputError
from panoimager_ros.geometry.pinhole import intrinsics_from_fov
from panoimager_ros.geometry.se3 import axis_angle_to_matrix, camera_center, make_pose
from panoimager_ros.splat.model import (
    PARAM_NAMES,
    GaussianModel,
    all_finite,
    make_optimizer,
    quat_wxyz_to_rotmat,
    rotmat_to_quat_wxyz,
    surface_frames,
)


@dataclass
class View:
    image: Any
    cam_from_world: Any
    K: Any
    depth: Any = None
    depth_conf: Any = None
    synthetic: bool = False


def _plane_view(depth_value=2.0, h=12, w=16, rot=(0.0, 0.3, 0.0), t=(0.5, -0.2, 1.0)):
    rng = np.random.default_rng(1)
    img = rng.uniform(0.1, 0.9, (h, w, 3)).astype(np.float32)
    cam = make_pose(axis_angle_to_matrix(np.array(rot)), np.array(t))
    return View(img, cam, intrinsics_from_fov(60.0, w, h), np.full((h, w), depth_value, np.float32))


def test_activations_round_trip():
    n = 5
    means = torch.randn(n, 3)
    scales = torch.rand(n, 3) + 0.1
    opac = torch.rand(n) * 0.8 + 0.1
    cols = torch.rand(n, 3) * 0.9 + 0.05
    m = GaussianModel.from_activated(means, scales, opac, cols)
    assert torch.allclose(m.means, means)
    assert torch.allclose(m.scales, scales, rtol=1e-5)
    assert torch.allclose(m.opacities, opac, atol=1e-5)
    assert torch.allclose(m.colors, cols, atol=1e-5)
    assert torch.allclose(m.quats_normalized.norm(dim=1), torch.ones(n))
    assert all(p.requires_grad and p.is_leaf for p in m.named_params().values())


def test_accessors_are_differentiable():
    m = GaussianModel.from_activated(torch.zeros(3, 3), torch.ones(3, 3), torch.full((3,), 0.5), torch.rand(3, 3))
    (m.scales.sum() + m.opacities.sum() + m.colors.sum()).backward()
    assert torch.allclose(m.log_scales.grad, torch.ones(3, 3))  # d exp(x)/dx at 0
    assert torch.allclose(m.opacity_logits.grad, torch.full((3,), 0.25))  # sigmoid' at 0


def test_shape_errors_name_the_parameter():
    with pytest.raises(InputError, match="quats_wxyz"):
        GaussianModel(torch.zeros(2, 3), torch.zeros(3, 4), torch.zeros(2, 3), torch.zeros(2), torch.zeros(2, 3))


def test_rotmat_known_value_and_orthonormal():
    q = torch.tensor([[math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4)]])  # 90 deg about z
    r = quat_wxyz_to_rotmat(q * 3.0)[0]
    assert torch.allclose(r, torch.tensor([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]), atol=1e-6)
    rr = quat_wxyz_to_rotmat(torch.randn(10, 4))
    assert torch.allclose(rr @ rr.transpose(1, 2), torch.eye(3).expand(10, 3, 3), atol=1e-5)


def test_init_from_depth_lies_on_the_plane_in_world():
    v = _plane_view()
    m = GaussianModel.init_from_views([v], budget=10_000, seed=0, opacity=0.3)
    assert m.init_info["init"] == "depth" and m.num_gaussians == 12 * 16
    cam_pts = m.means.detach().double().numpy() @ v.cam_from_world[:3, :3].T + v.cam_from_world[:3, 3]
    assert np.allclose(cam_pts[:, 2], 2.0, atol=1e-5)  # back in the camera, z-depth is the input
    assert torch.allclose(m.opacities, torch.full((m.num_gaussians,), 0.3), atol=1e-5)
    # colours are the pixels' (logit round trip, colours in [0.1, 0.9])
    got = np.sort(m.colors.detach().numpy().reshape(-1))
    assert np.allclose(got, np.sort(v.image.reshape(-1)), atol=1e-4)
    # pixel spacing at 2 m is 2 / f; scales follow the 3-NN spacing
    spacing = 2.0 / v.K[0, 0]
    assert np.median(m.scales.detach().numpy()) == pytest.approx(spacing, rel=0.25)


def test_init_respects_budget_confidence_and_seed():
    v = _plane_view()
    conf = np.zeros((12, 16), np.float32)
    conf[:, :8] = 1.0
    v.depth_conf = conf
    m = GaussianModel.init_from_views([v], budget=40, seed=3)
    assert m.num_gaussians == 40 and m.init_info["n_candidates"] == 12 * 8
    cam_pts = m.means.detach().double().numpy() @ v.cam_from_world[:3, :3].T + v.cam_from_world[:3, 3]
    u = cam_pts[:, 0] / cam_pts[:, 2] * v.K[0, 0] + v.K[0, 2]
    assert (u < 7.5).all()  # only the confident left half
    again = GaussianModel.init_from_views([v], budget=40, seed=3)
    other = GaussianModel.init_from_views([v], budget=40, seed=4)
    assert torch.equal(m.means, again.means)
    assert not torch.equal(m.means, other.means)


def test_sphere_init_without_confident_depth():
    v = _plane_view(depth_value=2.5)
    v.depth_conf = np.zeros((12, 16), np.float32)  # depth known but not confident
    m = GaussianModel.init_from_views([v], budget=200, seed=0)
    assert m.init_info["init"] == "sphere"
    centre = camera_center(v.cam_from_world)
    r = np.linalg.norm(m.means.detach().double().numpy() - centre, axis=1)
    assert np.allclose(r, 2.5, atol=1e-5)  # median of the known depth
    v2 = _plane_view()
    v2.depth = None
    m2 = GaussianModel.init_from_views([v2], budget=50, seed=0)
    r2 = np.linalg.norm(m2.means.detach().double().numpy() - centre, axis=1)
    assert m2.init_info["init"] == "sphere" and np.allclose(r2, 3.0, atol=1e-5)


def test_snapshot_restore_and_optimizer_layout():
    m = GaussianModel.init_from_views([_plane_view()], budget=20, seed=0)
    snap = m.snapshot()
    opt = make_optimizer(m, {n: 0.1 for n in PARAM_NAMES})
    assert [g["name"] for g in opt.param_groups] == list(PARAM_NAMES)
    (m.means.sum() + m.colors.sum()).backward()
    opt.step()
    assert not torch.equal(m.means, snap["means"])
    m.restore(snap)
    assert torch.equal(m.means, snap["means"]) and m.all_finite()
    with pytest.raises(InputError, match="^lrs:"):
        make_optimizer(m, {"means": 0.1})


def test_our_adam_follows_torchs_per_tensor_adam():
    """splat.optim.Adam (no torch.optim import) against torch's per-tensor Adam (the oracle), 20 steps."""
    a = GaussianModel.init_from_views([_plane_view()], budget=30, seed=0)
    b = a.detached()
    lrs = {n: 0.01 * (i + 1) for i, n in enumerate(PARAM_NAMES)}
    fast = make_optimizer(a, lrs)
    ref = torch.optim.Adam([{"params": [getattr(b, n)], "lr": lrs[n]} for n in PARAM_NAMES], lr=0.0, eps=1e-15,
                           foreach=False, fused=False)
    assert type(fast).__module__ == "panoimager_ros.splat.optim"
    for step in range(20):
        for m, opt in ((a, fast), (b, ref)):
            opt.zero_grad(set_to_none=True)
            g = torch.Generator().manual_seed(step)
            loss = sum((getattr(m, n) * torch.randn(getattr(m, n).shape, generator=g)).sum() for n in PARAM_NAMES)
            loss.backward()
            opt.step()
    for n in PARAM_NAMES:
        assert torch.allclose(getattr(a, n), getattr(b, n), rtol=1e-6, atol=1e-7), n
        assert torch.allclose(fast.state[getattr(a, n)]["exp_avg_sq"], ref.state[getattr(b, n)]["exp_avg_sq"]), n
    assert not torch.equal(a.means, GaussianModel.init_from_views([_plane_view()], budget=30, seed=0).means)


# ------------------------------------------------------------ frustum_candidates
def _random_gaussians(n=1500, seed=0):
    g = torch.Generator().manual_seed(seed)
    means = (torch.rand(n, 3, generator=g) - 0.5) * 8.0
    scales = torch.exp(torch.randn(n, 3, generator=g) * 0.8 - 3.0)
    quats = torch.nn.functional.normalize(torch.randn(n, 4, generator=g), dim=1)
    return means, quats, scales, torch.rand(n, generator=g) * 0.9 + 0.05, torch.rand(n, 3, generator=g)


def test_frustum_candidates_shape_and_superset_of_drawn():
    from panoimager_ros.splat.model import frustum_candidates
    from panoimager_ros.splat.rasterize import RasterBackend, render

    means, quats, scales, op, col = _random_gaussians()
    cam, k = torch.eye(4), torch.as_tensor(intrinsics_from_fov(90.0, 48, 40), dtype=torch.float32)
    keep = frustum_candidates(means, scales, cam, k, 48, 40)
    assert keep.shape == (1500,) and keep.dtype == torch.bool
    assert 0 < int(keep.sum()) < 1500  # the view sees part of the cloud
    full = render(means, quats, scales, op, col, cam, k, 48, 40, backend=RasterBackend.REFERENCE)
    assert not bool((full.meta["visible"] & ~keep).any())  # nothing drawn is dropped
    sub = render(means[keep], quats[keep], scales[keep], op[keep], col[keep], cam, k, 48, 40,
                 backend=RasterBackend.REFERENCE)
    assert torch.allclose(sub.rgb, full.rgb, atol=1e-6) and torch.allclose(sub.alpha, full.alpha, atol=1e-6)


def test_frustum_candidates_known_values():
    from panoimager_ros.splat.model import frustum_candidates

    k = torch.as_tensor(intrinsics_from_fov(90.0, 32, 32), dtype=torch.float32)
    means = torch.tensor([[0.0, 0.0, 2.0], [0.0, 0.0, -2.0], [50.0, 0.0, 2.0], [2.3, 0.0, 2.0]])
    scales = torch.tensor([[0.01] * 3, [0.01] * 3, [0.01] * 3, [0.5] * 3])  # the last is big enough to reach in
    keep = frustum_candidates(means, scales, torch.eye(4), k, 32, 32)
    assert keep.tolist() == [True, False, False, True]


# ------------------------------------------------------------ surface-aligned init
def _random_rotations(n: int, seed: int = 0) -> torch.Tensor:  # [n, 3, 3]
    g = torch.Generator().manual_seed(seed)
    return quat_wxyz_to_rotmat(torch.randn(n, 4, generator=g, dtype=torch.float64))


def test_rotmat_to_quat_known_value_and_round_trip():
    rz = torch.tensor([[[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]])  # 90 deg about z
    q = rotmat_to_quat_wxyz(rz)
    assert torch.allclose(q, torch.tensor([[math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4)]]), atol=1e-6)
    # 180 deg turns (trace -1) take the x/y/z branches; random ones mostly the w branch
    half_turns = torch.diag_embed(torch.tensor([[1.0, -1.0, -1.0], [-1.0, 1.0, -1.0], [-1.0, -1.0, 1.0]]))
    r = torch.cat([_random_rotations(200).float(), half_turns])
    q = rotmat_to_quat_wxyz(r)
    assert q.shape == (203, 4) and (q[:, 0] >= 0).all()
    assert torch.allclose(q.norm(dim=1), torch.ones(203), atol=1e-6)
    assert torch.allclose(quat_wxyz_to_rotmat(q), r, atol=1e-5)


def test_rotmat_to_quat_gradient():
    r = _random_rotations(3, seed=2).requires_grad_(True)
    assert torch.autograd.gradcheck(rotmat_to_quat_wxyz, (r,), eps=1e-6, atol=1e-5)


def test_surface_frames_on_a_tilted_plane():
    rng = np.random.default_rng(0)
    normal = np.array([1.0, 2.0, 2.0]) / 3.0
    t1 = np.cross(normal, [0.0, 0.0, 1.0])
    t1 /= np.linalg.norm(t1)
    t2 = np.cross(normal, t1)
    ab = rng.uniform(-1, 1, size=(300, 2))
    pts = ab[:, :1] * t1 + ab[:, 1:] * t2 + np.array([0.5, -1.0, 3.0])
    f = surface_frames(pts)
    assert f.shape == (300, 3, 3)
    assert np.allclose(np.abs(f[:, :, 2] @ normal), 1.0, atol=1e-6)  # third column = the normal (either sign)
    assert np.allclose(np.linalg.det(f), 1.0, atol=1e-9)  # right-handed rotations
    assert np.allclose(np.einsum("mji,mjk->mik", f, f), np.eye(3), atol=1e-9)
    assert np.array_equal(surface_frames(pts[:2]), np.repeat(np.eye(3)[None], 2, axis=0))  # too few: identity


def test_disc_init_lies_flat_on_the_depth_surface():
    v = _plane_view()
    m = GaussianModel.init_from_views([v], budget=10_000, seed=0, normal_ratio=0.25)
    iso = GaussianModel.init_from_views([v], budget=10_000, seed=0)
    assert torch.equal(m.means, iso.means) and m.init_info["normal_ratio"] == 0.25
    s = m.scales.detach()
    assert torch.allclose(s[:, 2], 0.25 * s[:, 0]) and torch.allclose(s[:, 0], s[:, 1])
    assert torch.allclose(s[:, 0], iso.scales.detach()[:, 0])
    # the thin axis is the plane's normal: the camera's optical axis in the world
    normal_world = torch.as_tensor(v.cam_from_world[2, :3], dtype=torch.float32)
    thin_axis = quat_wxyz_to_rotmat(m.quats_normalized.detach())[:, :, 2]
    assert torch.allclose((thin_axis @ normal_world).abs(), torch.ones(m.num_gaussians), atol=1e-4)
    assert torch.allclose(iso.quats_normalized, torch.tensor([1.0, 0.0, 0.0, 0.0]).expand(iso.num_gaussians, 4))
    with pytest.raises(InputError, match="normal_ratio"):
        GaussianModel.init_from_views([v], budget=10, normal_ratio=0.0)


def test_fill_holes_covers_unconfident_pixels_on_the_surface():
    v = _plane_view()
    conf = np.ones((12, 16), np.float32)
    conf[4:8, 5:11] = 0.0  # a hole the prior could not measure
    v.depth_conf = conf
    plain = GaussianModel.init_from_views([v], budget=10_000, seed=0)
    filled = GaussianModel.init_from_views([v], budget=10_000, seed=0, fill_holes=True)
    assert plain.num_gaussians == 12 * 16 - 24 and plain.init_info["n_filled"] == 0
    assert filled.num_gaussians == 12 * 16 and filled.init_info["n_filled"] == 24
    cam_pts = filled.means.detach().double().numpy() @ v.cam_from_world[:3, :3].T + v.cam_from_world[:3, 3]
    assert np.allclose(cam_pts[:, 2], 2.0, atol=1e-4)  # the filled ones lie on the plane too
    # a view that is mostly unknown is not extrapolated from its few confident pixels
    sparse = np.zeros((12, 16), np.float32)
    sparse[:2, :4] = 1.0
    v.depth_conf = sparse
    few = GaussianModel.init_from_views([v], budget=10_000, seed=0, fill_holes=True)
    assert few.num_gaussians == 8 and few.init_info["n_filled"] == 0


def test_adam_groups_are_checked_and_grads_cleared():
    from panoimager_ros.splat.optim import Adam

    with pytest.raises(InputError, match="group 0"):
        Adam([{"params": [torch.zeros(2), torch.zeros(2)], "lr": 0.1}])
    p = torch.zeros(3, requires_grad=True)
    opt = Adam([{"params": [p], "lr": 0.1}])
    p.grad = torch.ones(3)
    opt.step()
    assert torch.allclose(p.detach(), torch.full((3,), -0.1))  # first Adam step: -lr * sign(g)
    opt.zero_grad(set_to_none=False)
    assert p.grad is not None and not p.grad.any()
    opt.zero_grad()
    assert p.grad is None


def test_all_finite_one_reduction_and_its_overflow_fallback():
    ok = [torch.ones(5), torch.zeros(3, 2)]
    assert all_finite(ok) and all_finite([])
    assert not all_finite([*ok, torch.tensor([1.0, float("nan")])])
    assert not all_finite([torch.tensor([float("inf"), -float("inf")])])  # the sum is NaN, still caught
    big = torch.full((4,), 3e38)  # finite values whose float32 sum overflows: not a false alarm
    assert all_finite([big])


def test_activated_subset_equals_the_full_activations_gathered():
    m = GaussianModel.init_from_views([_plane_view()], budget=40, seed=1)
    idx = torch.tensor([3, 0, 17, 5])
    sub = m.activated(idx)
    full = (m.means, m.quats_normalized, m.scales, m.opacities, m.colors)
    for got, want in zip(sub, full):
        assert torch.allclose(got, want[idx], rtol=1e-6, atol=0.0)
    for got, want in zip(m.activated(None), full):
        assert torch.equal(got, want)
    (sub[2].sum() + sub[3].sum()).backward()  # gradients reach the raw parameters of the subset only
    assert m.log_scales.grad is not None and bool((m.log_scales.grad[idx] != 0).all())
    rest = torch.ones(m.num_gaussians, dtype=torch.bool)
    rest[idx] = False
    assert bool((m.log_scales.grad[rest] == 0).all()) and bool((m.opacity_logits.grad[rest] == 0).all())


def test_gather_rows_equals_indexing_with_its_gradients():
    from panoimager_ros.splat.model import gather_rows

    g = torch.Generator().manual_seed(3)
    a = torch.randn(50, 3, generator=g, requires_grad=True)
    b = torch.randn(50, generator=g, requires_grad=True)
    c = torch.randn(50, 4, generator=g, requires_grad=True)
    idx = torch.tensor([0, 4, 7, 8, 31, 49])
    ra, rb, rc = gather_rows(idx, a, b, c)
    assert torch.equal(ra, a[idx]) and torch.equal(rb, b[idx]) and torch.equal(rc, c[idx])
    wa, wb = torch.randn(6, 3, generator=g), torch.randn(6, generator=g)
    ((ra * wa).sum() + (rb * wb).sum()).backward()  # c's rows unused: no gradient reaches it
    ga, gb = a.grad.clone(), b.grad.clone()
    assert c.grad is None or not c.grad.any()
    a.grad = b.grad = None
    ((a[idx] * wa).sum() + (b[idx] * wb).sum()).backward()  # torch's indexing backward: the oracle
    assert torch.equal(ga, a.grad) and torch.equal(gb, b.grad)
