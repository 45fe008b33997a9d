"""Tests of panoimager_ros/splat/densify.py: each operation fires and keeps Adam state consistent."""

from __future__ import annotations

import dataclasses
import math

import pytest
import torch

from panoimager_ros.core.errors import InputError
from panoimager_ros.splat.densify import DensifyPolicy, DensifyState, clone, prune, reset_opacity, split
from panoimager_ros.splat.model import PARAM_NAMES, GaussianModel, make_optimizer


def _model(n=6, scale=0.01, opacity=0.5):
    torch.manual_seed(0)
    return GaussianModel.from_activated(torch.randn(n, 3), torch.full((n, 3), scale), torch.full((n,), opacity),
                                        torch.rand(n, 3))


def _opt_with_state(model):
    opt = make_optimizer(model, {n: 1e-3 for n in PARAM_NAMES})
    loss = sum((p ** 2).sum() for p in model.named_params().values())
    loss.backward()
    opt.step()
    opt.zero_grad()
    return opt


def _assert_consistent(model, opt):
    n = model.num_gaussians
    for group in opt.param_groups:
        p = group["params"][0]
        assert p is getattr(model, group["name"])  # the optimizer holds the model's tensor
        assert p.shape[0] == n
        st = opt.state[p]
        if st:
            assert st["exp_avg"].shape == p.shape and st["exp_avg_sq"].shape == p.shape


def _meta(n, grad_rows, value=1.0, radii=5):
    m2d = torch.zeros(n, 2, requires_grad=True)
    m2d.grad = torch.zeros(n, 2)
    m2d.grad[grad_rows, 0] = value
    return {"means2d": m2d, "visible": torch.ones(n, dtype=torch.bool), "radii": torch.full((n,), radii),
            "width": 32, "height": 32}


def test_clone_copies_rows_and_extends_adam_state():
    m = _model()
    opt = _opt_with_state(m)
    old_means = m.means.detach().clone()
    old_avg = opt.state[m.means]["exp_avg"].clone()
    mask = torch.tensor([True, False, True, False, False, False])
    clone(m, opt, mask)
    assert m.num_gaussians == 8
    assert torch.equal(m.means[6:], old_means[mask]) and torch.equal(m.means[:6], old_means)
    _assert_consistent(m, opt)
    st = opt.state[m.means]
    assert torch.equal(st["exp_avg"][:6], old_avg) and torch.all(st["exp_avg"][6:] == 0)
    # the optimizer still steps the new tensor
    m.means.sum().backward()
    opt.step()
    assert not torch.equal(m.means.detach()[:6], old_means)


def test_split_replaces_by_two_smaller_children():
    m = _model(scale=0.2)
    opt = _opt_with_state(m)
    parent_mean = m.means.detach()[0].clone()
    parent_scale = m.scales.detach()[0].clone()
    mask = torch.zeros(6, dtype=torch.bool)
    mask[0] = True
    split(m, opt, mask, factor=1.6)
    assert m.num_gaussians == 7
    kids = slice(5, 7)
    assert torch.allclose(m.scales[kids], (parent_scale / 1.6).expand(2, 3), rtol=1e-5)
    assert ((m.means[kids] - parent_mean).norm(dim=1) < 5 * parent_scale.max()).all()
    assert not torch.equal(m.means[5], m.means[6])  # sampled, not copied
    _assert_consistent(m, opt)


def test_prune_keeps_rows_and_state_aligned():
    m = _model()
    opt = _opt_with_state(m)
    avg = opt.state[m.color_logits]["exp_avg"].clone()
    keep = torch.tensor([True, False, True, True, False, True])
    old = m.color_logits.detach().clone()
    prune(m, opt, keep)
    assert m.num_gaussians == 4
    assert torch.equal(m.color_logits, old[keep])
    assert torch.equal(opt.state[m.color_logits]["exp_avg"], avg[keep])
    _assert_consistent(m, opt)


def test_reset_opacity_caps_and_never_raises():
    m = GaussianModel.from_activated(torch.zeros(3, 3), torch.ones(3, 3), torch.tensor([0.9, 0.005, 0.5]),
                                     torch.rand(3, 3))
    opt = _opt_with_state(m)
    before = m.opacities.detach().clone()
    reset_opacity(m, opt, 0.01)
    assert torch.allclose(m.opacities, torch.clamp(before, max=0.01), atol=1e-7)
    assert float(m.opacities.detach()[1]) < 0.01  # a lower opacity is kept, not raised
    assert torch.all(opt.state[m.opacity_logits]["exp_avg"] == 0)
    _assert_consistent(m, opt)


def _policy(**kw):
    base = dict(start_iter=10, stop_iter=1000, interval=10, grad_threshold=0.01, percent_dense=0.05,
                prune_opacity=0.05, opacity_reset_interval=30, max_screen_size=1e6, max_world_scale=10.0)
    base.update(kw)
    return DensifyPolicy(**base)


def test_policy_clones_small_and_splits_large_high_gradient_gaussians():
    n = 6
    scales = torch.tensor([0.01, 0.01, 0.5, 0.5, 0.01, 0.5])[:, None].repeat(1, 3)
    m = GaussianModel.from_activated(torch.randn(n, 3), scales, torch.full((n,), 0.5), torch.rand(n, 3))
    opt = _opt_with_state(m)
    pol = _policy()
    state = DensifyState(scene_extent=1.0)
    for step in range(1, 11):  # rows 0 (small) and 2 (large) get a big gradient
        fired = pol.step_post_backward(m, opt, state, _meta(m.num_gaussians, [0, 2]), step)
        if step < 10:
            assert fired["cloned"] == fired["split"] == 0
    assert fired["cloned"] == 1 and fired["split"] == 1
    assert m.num_gaussians == n + 1 + 1  # +1 clone, split: -1 +2
    _assert_consistent(m, opt)
    assert state.grad_accum.shape == (m.num_gaussians,) and float(state.grad_accum.sum()) == 0.0


def test_policy_prunes_transparent_and_huge():
    n = 5
    scales = torch.tensor([0.01, 0.01, 5.0, 0.01, 0.01])[:, None].repeat(1, 3)
    opac = torch.tensor([0.5, 0.01, 0.5, 0.5, 0.5])
    m = GaussianModel.from_activated(torch.randn(n, 3), scales, opac, torch.rand(n, 3))
    opt = _opt_with_state(m)
    keep_means = m.means.detach()[[0, 3, 4]].clone()
    fired = _policy(max_world_scale=1.0).step_post_backward(m, opt, DensifyState(1.0), _meta(n, []), 10)
    assert fired["pruned"] == 2 and m.num_gaussians == 3
    assert torch.equal(m.means, keep_means)
    _assert_consistent(m, opt)


def test_screen_size_pruning_only_after_first_reset():
    m = _model(n=3)
    opt = _opt_with_state(m)
    pol = _policy(max_screen_size=10.0, opacity_reset_interval=0)
    state = DensifyState(1.0)
    assert pol.step_post_backward(m, opt, state, _meta(3, [], radii=50), 10)["pruned"] == 0
    state.last_reset_step = 5
    meta = _meta(3, [], radii=1)
    meta["radii"][1] = 50
    assert pol.step_post_backward(m, opt, state, meta, 20)["pruned"] == 1 and m.num_gaussians == 2


def test_opacity_reset_fires_exactly_at_the_interval():
    m = _model(opacity=0.8)
    opt = _opt_with_state(m)
    pol = _policy(start_iter=10_000, opacity_reset_interval=30)
    state = DensifyState(1.0)
    before = m.opacities.detach().clone()
    for step in range(0, 30):
        assert pol.step_post_backward(m, opt, state, _meta(6, []), step)["reset"] == 0
    assert torch.equal(m.opacities, before)  # step 0 (and 1..29) did not reset
    assert pol.step_post_backward(m, opt, state, _meta(6, []), 30)["reset"] == 1
    assert torch.allclose(m.opacities, torch.full((6,), 0.01), atol=1e-5)
    assert state.last_reset_step == 30
    _assert_consistent(m, opt)


def test_growth_is_capped_by_max_gaussians():
    n = 6
    m = _model(n=n)
    opt = _opt_with_state(m)
    pol = _policy(max_gaussians=8)
    meta = _meta(n, [0, 1, 2, 3])
    meta["means2d"].grad[:4, 0] = torch.tensor([1.0, 4.0, 3.0, 2.0])
    before = m.means.detach().clone()
    fired = pol.step_post_backward(m, opt, DensifyState(1.0), meta, 10)
    assert fired["cloned"] == 2 and m.num_gaussians == 8
    assert torch.equal(m.means[6:], before[[1, 2]])  # the two largest gradients
    _assert_consistent(m, opt)


def test_disabled_policy_changes_nothing():
    m = _model()
    opt = _opt_with_state(m)
    pol = dataclasses.replace(_policy(), enabled=False)
    fired = pol.step_post_backward(m, opt, DensifyState(1.0), _meta(6, [0, 1, 2]), 30)
    assert sum(fired.values()) == 0 and m.num_gaussians == 6


def test_pre_backward_keeps_means2d_grad():
    x = torch.ones(4, 2, requires_grad=True)
    m2d = x * 2.0
    DensifyPolicy().step_pre_backward({"means2d": m2d})
    m2d.sum().backward()
    assert m2d.grad is not None and torch.allclose(m2d.grad, torch.ones(4, 2))


def test_ndc_gradient_scaling():
    state = DensifyState(1.0)
    m = _model(n=2)
    opt = _opt_with_state(m)
    meta = _meta(2, [0], value=0.01)
    _policy(start_iter=100).step_post_backward(m, opt, state, meta, 1, image_hw=(20, 40))
    assert float(state.grad_accum[0]) == pytest.approx(0.01 * 40 / 2)
    assert float(state.counts[0]) == 1.0 and float(state.max_radii[0]) == 5.0
    assert math.isclose(float(state.mean_grad()[1]), 0.0)


def test_full_render_meta_scatters_a_subset_render():
    from panoimager_ros.splat.densify import full_render_meta

    sub = torch.tensor([[1.0, 2.0], [3.0, 4.0]], requires_grad=True)
    sub.grad = torch.tensor([[0.5, -0.5], [1.0, 2.0]])
    meta = {"means2d": sub, "radii": torch.tensor([3, 4]), "visible": torch.tensor([True, True]),
            "depths": torch.tensor([1.5, 2.5]), "subset": torch.tensor([1, 3]), "num_gaussians": 5, "width": 8}
    full = full_render_meta(meta)
    assert full["means2d"].shape == (5, 2) and full["means2d"].grad.shape == (5, 2)
    assert torch.equal(full["means2d"].grad[[1, 3]], sub.grad) and float(full["means2d"].grad[[0, 2, 4]].abs().sum()) == 0
    assert full["radii"].tolist() == [0, 3, 0, 4, 0] and full["visible"].tolist() == [False, True, False, True, False]
    assert full["width"] == 8
    whole = {"means2d": sub, "subset": None, "num_gaussians": 2}
    assert full_render_meta(whole) is whole  # nothing to scatter


def test_accumulate_on_a_subset_meta_equals_the_scattered_meta():
    """Adding a subset render's K rows in place gives bitwise the sums of its scattered N rows."""
    from panoimager_ros.splat.densify import accumulate, full_render_meta

    g = torch.Generator().manual_seed(0)
    n, idx = 50, torch.tensor([3, 7, 8, 20, 41, 49])
    states = [DensifyState(1.0), DensifyState(1.0)]
    for s in states:  # earlier steps' statistics
        s.reset(n)
        s.grad_accum += torch.rand(n, generator=g)
        s.counts += 2.0
        s.max_radii += torch.randint(0, 9, (n,), generator=g).float()
    states[1].grad_accum.copy_(states[0].grad_accum)
    states[1].max_radii.copy_(states[0].max_radii)
    for _ in range(3):
        sub = torch.zeros(len(idx), 2, requires_grad=True)
        sub.grad = torch.randn(len(idx), 2, generator=g) * 1e-3
        meta = {"means2d": sub, "radii": torch.randint(0, 12, (len(idx),), generator=g),
                "visible": torch.rand(len(idx), generator=g) > 0.3, "subset": idx, "num_gaussians": n}
        accumulate(states[0], full_render_meta(meta), n, (30, 40))
        accumulate(states[1], meta, n, (30, 40))
    for name in ("grad_accum", "counts", "max_radii"):
        assert torch.equal(getattr(states[1], name), getattr(states[0], name)), name
    assert float(states[1].counts.max()) > 2.0  # the subset rows were added
    with pytest.raises(InputError, match="rendered Gaussian"):
        bad = {"means2d": sub, "subset": idx[:3], "num_gaussians": n}
        accumulate(states[1], bad, n, (30, 40))
