"""Tests of panoimager_ros/splat/losses.py."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from panoimager_ros.core.errors import InputError
from panoimager_ros.geometry.pinhole import intrinsics_from_fov
from panoimager_ros.geometry.se3 import axis_angle_to_matrix, make_pose
from panoimager_ros.splat import losses as L


def _img(h=16, w=16, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.rand(h, w, 3, generator=g)


# ------------------------------------------------------------ photometric
def test_l1_known_value_weights_and_shape_error():
    a, b = torch.zeros(4, 5, 3), torch.full((4, 5, 3), 0.5)
    assert float(L.l1(a, b)) == pytest.approx(0.5)
    w = torch.zeros(4, 5)
    w[:2] = 1.0
    assert float(L.l1(a, b, w)) == pytest.approx(0.25)  # not renormalised by the weights
    with pytest.raises(InputError, match="^gt:"):
        L.l1(a, b[:3])
    with pytest.raises(InputError, match="^weight_map:"):
        L.l1(a, b, torch.ones(5, 4))


def test_ssim_identity_and_known_constant_value():
    x = _img()
    assert torch.allclose(L.ssim_map(x, x), torch.ones(16, 16), atol=1e-5)
    assert float(L.dssim(x, x)) == pytest.approx(0.0, abs=1e-5)
    # constant images: interior SSIM = (2 mx my + C1) / (mx^2 + my^2 + C1)
    a, b = torch.full((24, 24, 3), 0.2), torch.full((24, 24, 3), 0.6)
    expect = (2 * 0.2 * 0.6 + L.SSIM_C1) / (0.04 + 0.36 + L.SSIM_C1)
    assert float(L.ssim_map(a, b)[12, 12]) == pytest.approx(expect, rel=1e-4)


def test_dssim_is_symmetric_bounded_and_differentiable():
    x, y = _img(seed=1), _img(seed=2)
    d = L.dssim(x, y)
    assert float(d) == pytest.approx(float(L.dssim(y, x)), rel=1e-5)
    assert 0.0 < float(d) < 2.0
    xr = x.clone().requires_grad_(True)
    L.dssim(xr, y).backward()
    assert xr.grad is not None and torch.isfinite(xr.grad).all() and xr.grad.abs().sum() > 0
    xd = x[:8, :8].double().requires_grad_(True)
    assert torch.autograd.gradcheck(lambda t: L.dssim(t, y[:8, :8].double()), (xd,), eps=1e-6, atol=1e-4)


def test_photometric_mix_and_color_term_scaling():
    x, y = _img(seed=1), _img(seed=2)
    pho = L.photometric_loss(x, y, 0.2)
    assert float(pho) == pytest.approx(0.8 * float(L.l1(x, y)) + 0.2 * float(L.dssim(x, y)), rel=1e-6)
    assert float(L.photometric_loss(x, y, 0.0)) == pytest.approx(float(L.l1(x, y)))
    cap = L.color_term(x, y, synthetic=False, omega=0.3, lambda_syn=0.5)
    syn = L.color_term(x, y, synthetic=True, omega=0.3, lambda_syn=0.5)
    assert float(cap) == pytest.approx(float(pho), rel=1e-6)
    assert float(syn) == pytest.approx(0.5 * 0.3 * float(pho), rel=1e-6)


# ------------------------------------------------------------ depth
def test_depth_l1_known_value_confidence_and_invalid():
    pred = torch.tensor([[1.0, 2.0], [3.0, 4.0]], requires_grad=True)
    tgt = torch.tensor([[1.5, 0.0], [2.0, float("nan")]])
    conf = torch.tensor([[1.0, 1.0], [3.0, 1.0]])
    # valid: (0,0) |d|=0.5 c=1 ; (1,0) |d|=1 c=3 -> (0.5 + 3) / 4
    d = L.depth_l1(pred, tgt, conf)
    assert float(d.detach()) == pytest.approx(3.5 / 4)
    d.backward()
    assert pred.grad[0, 1] == 0 and pred.grad[1, 1] == 0 and torch.isfinite(pred.grad).all()
    assert float(L.depth_l1(pred, torch.zeros(2, 2)).detach()) == 0.0


def test_depth_term_synthetic_and_missing_depth():
    pred = torch.full((3, 3), 2.0, requires_grad=True)
    tgt = torch.full((3, 3), 3.0)
    assert float(L.depth_term(pred, tgt, False, 0.4, 0.5).detach()) == pytest.approx(1.0)
    assert float(L.depth_term(pred, tgt, True, 0.4, 0.5).detach()) == pytest.approx(0.2)
    none = L.depth_term(pred, None, False, 1.0, 0.5)
    assert float(none.detach()) == 0.0 and none.requires_grad


def test_kept_ssim_target_gives_the_same_ssim_and_gradient():
    x, y = _img(seed=3), _img(seed=4)
    tg = L.ssim_target(y)
    assert torch.equal(L.ssim_map(x, y, target=tg), L.ssim_map(x, y))
    xa, xb = x.clone().requires_grad_(True), x.clone().requires_grad_(True)
    L.dssim(xa, y).backward()
    L.dssim(xb, y, target=tg).backward()
    assert xa.grad is not None and xb.grad is not None and torch.equal(xa.grad, xb.grad)
    assert not torch.equal(L.ssim_map(x, y, target=L.ssim_target(x)), L.ssim_map(x, y))  # the target is used


def test_separable_ssim_matches_the_2d_oracle_and_its_gradient():
    x, y = _img(20, 28, seed=5).double(), _img(20, 28, seed=6).double()
    assert torch.allclose(L.ssim_map(x, y), L.ssim_map_reference(x, y), atol=1e-12)
    xa, xb = x.clone().requires_grad_(True), x.clone().requires_grad_(True)
    L.ssim_map(xa, y).sum().backward()
    L.ssim_map_reference(xb, y).sum().backward()
    assert xa.grad is not None and xb.grad is not None and torch.allclose(xa.grad, xb.grad, atol=1e-10)
    xf, yf = x.float(), y.float()
    assert torch.allclose(L.ssim_map(xf, yf), L.ssim_map_reference(xf, yf), atol=1e-5)


@pytest.mark.parametrize("hw", [(24, 31), (16, 16)])
def test_ssim_map_matches_the_textbook_formula(hw, ssim_textbook, ssim_pair):
    # The oracle (test/splat/conftest.py) is SSIM from Wang et al. 2004 with its own constants
    # K1 = 0.01, K2 = 0.03, L = 1 and explicit windowed (co)variances; compared on the interior,
    # where the zero padding of ssim_map does not reach.
    pred, gt = ssim_pair(*hw, 11)
    want = ssim_textbook(pred, gt)
    got = L.ssim_map(torch.from_numpy(pred), torch.from_numpy(gt)).numpy()[5:-5, 5:-5]
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-10)
    assert 0.05 < want.mean() < 0.95  # neither trivial end: the constants matter here
    ref = L.ssim_map_reference(torch.from_numpy(pred), torch.from_numpy(gt)).numpy()[5:-5, 5:-5]
    np.testing.assert_allclose(ref, want, rtol=0, atol=1e-10)


# ------------------------------------------------------------ geometric consistency
K = torch.tensor(intrinsics_from_fov(60.0, 32, 24))


def test_reprojection_identity_round_trip():
    d = 1.0 + _img(24, 32)[..., 0]
    d[0, :5] = 0.0
    rep = L.reprojected_depth(d, K, torch.eye(4), K, torch.eye(4), (24, 32))
    assert torch.equal(rep.landed, d > 0)
    assert torch.allclose(rep.depth, d, atol=1e-5)
    assert float(rep.phi[rep.landed].max()) < 1e-6 and torch.isinf(rep.phi[~rep.landed]).all()


def test_reprojection_known_shift_of_a_plane():
    d = torch.full((24, 32), 2.0)
    dst = torch.tensor(make_pose(np.eye(3), np.array([-0.2, 0.0, 0.0])))  # camera moved +0.2 m along x
    rep = L.reprojected_depth(d, K, torch.eye(4), K, dst, (24, 32))
    shift = float(K[0, 0]) * 0.2 / 2.0  # pixels
    cols = rep.landed.any(0).nonzero().ravel()
    assert int(cols.max()) == pytest.approx(31 - shift, abs=1.0)
    assert torch.allclose(rep.depth[rep.landed], torch.tensor(2.0))
    assert float(rep.phi[rep.landed].max()) < 1e-4  # consistent back-projection


def test_zbuffer_keeps_the_nearest_surface():
    d = torch.full((24, 32), 4.0)
    d[8:16, 12:20] = 1.0  # a near patch in front of a far wall
    dst = torch.tensor(make_pose(np.eye(3), np.array([-0.1, 0.0, 0.0])))
    rep = L.reprojected_depth(d, K, torch.eye(4), K, dst, (24, 32))
    f = float(K[0, 0])
    # patch pixels land shifted by f * 0.1 / 1 px; every such pixel must show the patch, not the wall behind
    for u in range(12, 20):
        ut = round(u - f * 0.1 / 1.0)
        assert torch.allclose(rep.depth[8:16, ut], torch.tensor(1.0)), u
    assert set(torch.unique(rep.depth[rep.landed]).tolist()) <= {1.0, 4.0}


def test_kept_forward_splat_gives_the_same_reprojection():
    d = 1.5 + _img(24, 32)[..., 0]
    d[3:6, 4:9] = 0.0
    dst = torch.tensor(make_pose(axis_angle_to_matrix(np.array([0.0, 0.1, 0.02])), np.array([-0.3, 0.05, 0.1])))
    fs = L.forward_splat(d, K, torch.eye(4), K, dst, (24, 32))
    for back in (None, 1.2 * L.reprojected_depth(d, K, torch.eye(4), K, dst, (24, 32)).depth):
        one = L.reprojected_depth(d, K, torch.eye(4), K, dst, (24, 32), dst_depth=back)
        kept = L.check_backward(fs, K, dst_depth=back)
        for name in ("depth", "phi", "landed"):
            assert torch.equal(getattr(one, name), getattr(kept, name)), name
    assert fs.nbytes() > 0 and int(fs.landed().sum()) == len(fs.pix)


def test_sparse_warp_loss_equals_the_dense_oracle_with_its_gradient():
    d = 1.5 + _img(24, 32)[..., 0]
    dst = torch.tensor(make_pose(axis_angle_to_matrix(np.array([0.0, 0.1, 0.02])), np.array([-0.3, 0.05, 0.1])))
    fs = L.forward_splat(d, K, torch.eye(4), K, dst, (24, 32))
    proj = L.reprojected_depth(d, K, torch.eye(4), K, dst, (24, 32)).depth
    rendered = (proj + 0.05 * _img(24, 32, seed=9)[..., 1] - 0.02).clamp(min=0.0)  # near, not equal
    rendered[::5, ::7] = 0.0  # holes: no back projection there
    a, b = rendered.clone().requires_grad_(True), rendered.clone().requires_grad_(True)
    rep = L.check_backward(fs, K, a.detach())
    dense = L.geometric_consistency_loss(a, rep.depth, rep.phi, 1.0, 0.1)
    sparse = L.warp_consistency_loss(fs, K, b, 1.0, 0.1)
    assert float(dense.detach()) > 0 and float(sparse.detach()) == pytest.approx(float(dense.detach()), rel=1e-5)
    dense.backward()
    sparse.backward()
    assert a.grad is not None and b.grad is not None and torch.allclose(a.grad, b.grad, atol=1e-7)


def test_forward_backward_residual_flags_inconsistent_depth():
    d = torch.full((24, 32), 2.0)
    dst = torch.tensor(make_pose(axis_angle_to_matrix(np.array([0.0, 0.05, 0.0])), np.array([-0.2, 0.0, 0.0])))
    good = L.reprojected_depth(d, K, torch.eye(4), K, dst, (24, 32))
    assert float(good.phi[good.landed].max()) < 1e-3  # consistent depth, rotated + translated camera
    shifted = torch.tensor(make_pose(np.eye(3), np.array([-0.6, 0.0, 0.0])))
    ok = L.reprojected_depth(d, K, torch.eye(4), K, shifted, (24, 32))
    wrong = L.reprojected_depth(d, K, torch.eye(4), K, shifted, (24, 32), dst_depth=ok.depth * 1.5)
    m = ok.landed
    # lifting at 3 m instead of 2 m over a 0.6 m baseline: disparity error f b (1/2 - 1/3) px
    expect = float(K[0, 0]) * 0.6 * (1 / 2 - 1 / 3)
    assert float(wrong.phi[m].median()) == pytest.approx(expect, rel=0.02)
    assert float(L.fb_weight(wrong.phi, tau=1.0)[m].max()) < float(L.fb_weight(ok.phi, tau=1.0)[m].min())


def test_fb_weight_and_huber_known_values():
    phi = torch.tensor([0.0, 0.5, 1.0, 2.0, math.inf])
    assert torch.allclose(L.fb_weight(phi, 1.0), torch.tensor([1.0, math.exp(-0.5), 0.0, 0.0, 0.0]))
    x = torch.tensor([-2.0, -0.05, 0.0, 0.05, 0.1, 0.3])
    assert torch.allclose(L.huber(x, 0.1), torch.tensor([0.1 * 1.95, 0.00125, 0.0, 0.00125, 0.005, 0.1 * 0.25]))
    xr = torch.linspace(-1, 1, 41, dtype=torch.float64, requires_grad=True)
    g, = torch.autograd.grad(L.huber(xr, 0.3).sum(), xr)
    assert torch.allclose(g, xr.detach().clamp(-0.3, 0.3))  # gradient is the clipped residual


def test_geometric_consistency_loss_value_and_gradient():
    rend = torch.tensor([[1.0, 2.0], [3.0, 4.0]], requires_grad=True)
    proj = torch.tensor([[1.05, 2.5], [0.0, 4.0]])
    phi = torch.tensor([[0.0, 0.5], [0.0, 5.0]])
    loss = L.geometric_consistency_loss(rend, proj, phi, tau=1.0, delta=0.1, eps=0.0)
    w = torch.tensor([1.0, math.exp(-0.5)])  # (1,0) has no D_proj, (1,1) fails tau
    rho = torch.tensor([0.5 * 0.05 ** 2, 0.1 * (0.5 - 0.05)])
    assert float(loss.detach()) == pytest.approx(float((w * rho).sum() / w.sum()), rel=1e-5)
    loss.backward()
    assert rend.grad[1, 0] == 0 and rend.grad[1, 1] == 0 and rend.grad[0, 1] < 0 < -rend.grad[0, 0] + 1


# ------------------------------------------------------------ anti-floater
def test_anti_floater_mask_and_value():
    prior = torch.tensor([[3.0, 3.0, 0.0, 3.0]])
    rend = torch.tensor([[1.0, 2.95, 1.0, 1.0]], requires_grad=True)
    alpha = torch.tensor([[0.9, 0.9, 0.9, 0.2]], requires_grad=True)
    m = L.suspicious_mask(rend, alpha, prior, tau_d=0.2, a0=0.5)
    assert m.tolist() == [[True, False, False, False]]  # close depth / no prior / low alpha are spared
    loss = L.anti_floater_loss(rend, alpha, prior, 0.2, 0.5, lambda_alpha=1.0, lambda_D=0.1)
    assert float(loss.detach()) == pytest.approx((0.9 + 0.1 * 2.0) / 4)
    loss.backward()
    assert alpha.grad.tolist() == [[0.25, 0.0, 0.0, 0.0]]
    assert rend.grad[0, 0] == pytest.approx(-0.1 / 4) and rend.grad[0, 1:].abs().sum() == 0


def test_anti_floater_removes_a_floater_with_the_real_renderer():
    from panoimager_ros.splat.config import LossWeights
    from panoimager_ros.splat.model import GaussianModel
    from panoimager_ros.splat.rasterize import render

    lw = LossWeights()  # the defaults must do the job

    torch.manual_seed(0)
    g = torch.linspace(-1.2, 1.2, 12)
    yy, xx = torch.meshgrid(g, g, indexing="ij")
    plane = torch.stack([xx.ravel(), yy.ravel(), torch.full((144,), 3.0)], 1)
    floater = torch.tensor([[0.0, 0.0, 1.5], [0.1, 0.05, 1.5], [-0.08, 0.1, 1.5]])
    n_plane = len(plane)
    means = torch.cat([plane, floater])
    scales = torch.cat([torch.full((n_plane, 3), 0.13), torch.full((3, 3), 0.06)])
    colors = torch.cat([torch.full((n_plane, 3), 0.6), torch.tensor([[0.1, 0.1, 0.9]]).repeat(3, 1)])
    model = GaussianModel.from_activated(means, scales, torch.full((n_plane + 3,), 0.9), colors)
    k = torch.tensor(intrinsics_from_fov(50.0, 24, 24), dtype=torch.float32)
    cam = torch.eye(4)

    def draw():
        return render(model.means, model.quats_normalized, model.scales, model.opacities, model.colors, cam, k, 24, 24)

    with torch.no_grad():
        out0 = draw()
        clean = GaussianModel.from_activated(plane, scales[:n_plane], torch.full((n_plane,), 0.9), colors[:n_plane])
        gt = render(clean.means, clean.quats_normalized, clean.scales, clean.opacities, clean.colors, cam, k, 24, 24)
    prior = torch.where(gt.alpha > 0.5, gt.depth, torch.zeros_like(gt.depth))
    hit = L.suspicious_mask(out0.depth, out0.alpha, prior, lw.tau_d, lw.a0)
    assert hit.sum() > 4  # the floater is visible and contradicts the prior
    opt = torch.optim.Adam([model.opacity_logits], lr=0.1)
    for _ in range(60):
        opt.zero_grad()
        out = draw()
        loss = L.anti_floater_loss(out.depth, out.alpha, prior, lw.tau_d, lw.a0, lw.lambda_alpha, lw.lambda_D) \
            + 0.2 * L.photometric_loss(out.rgb, gt.rgb, 0.0)
        loss.backward()
        opt.step()
    op = model.opacities.detach()
    assert float(op[n_plane:].max()) < 0.15  # the floater fades
    assert float(op[:n_plane].min()) > 0.8  # the plane (also the part behind the floater) keeps its opacity
    with torch.no_grad():
        out = draw()
    assert float(L.l1(out.rgb, gt.rgb)) < 0.5 * float(L.l1(out0.rgb, gt.rgb))
    err = (out.depth - prior).abs()[prior > 0]
    assert float(err.median()) < 0.05 and float(err.max()) < 0.3  # the plane renders where it was, floater gone
