"""Tests of the fit's step policy: several views per step and the convergence stop
(splat/schedule.py and its use in splat/train.py), on a tiny synthetic scene."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from panoimager_ros.core.config import make_config
from panoimager_ros.core.errors import ConfigError
from panoimager_ros.splat import densify as D
from panoimager_ros.splat import train as T
from panoimager_ros.splat.config import ConvergenceStop, LearningRates, SplatConfig
from panoimager_ros.splat.densify import DensifyPolicy
from panoimager_ros.splat.model import GaussianModel, make_optimizer
from panoimager_ros.splat.pose_refine import PoseRefineConfig, PoseRefineMode
from panoimager_ros.splat.rasterize import RasterBackend
from panoimager_ros.splat.schedule import ConvergenceTracker, ViewOrder

K = np.array([[20.0, 0.0, 11.5], [0.0, 20.0, 11.5], [0.0, 0.0, 1.0]])


@pytest.fixture(scope="module")
def scene(plane_views) -> tuple[GaussianModel, list[T.TrainView]]:
    return plane_views(10, 0.12, (-0.3, -0.1, 0.1, 0.3), K, 24, lambda i: i // 2)


def _cfg(iterations=24, **kw) -> SplatConfig:
    cfg = SplatConfig(iterations=iterations, backend=RasterBackend.REFERENCE,
                      densify=DensifyPolicy(start_iter=8, interval=8, stop_iter=20, opacity_reset_interval=0))
    return dataclasses.replace(cfg, **kw)


def _same_fit(a: T.FitResult, b: T.FitResult) -> None:
    assert a.diagnostics["loss_history"] == b.diagnostics["loss_history"]
    assert a.diagnostics["densify"] == b.diagnostics["densify"]
    for name, p in a.model.named_params().items():
        assert torch.equal(p, getattr(b.model, name)), name


def test_view_order_of_one_view_per_step_is_the_original_draw() -> None:
    old_rng, rng = np.random.default_rng(3), np.random.default_rng(3)
    old: list[int] = []
    expected = []
    for _ in range(17):  # the loop before views_per_step: one permutation per epoch, pop() from its end
        if not old:
            old = list(old_rng.permutation(5))
        expected.append(old.pop())
    order = ViewOrder(rng, 5)
    assert [order.draw(1)[0] for _ in range(17)] == expected


def test_view_order_draws_distinct_views_and_each_once_per_epoch() -> None:
    order = ViewOrder(np.random.default_rng(0), 5)
    steps = [order.draw(2) for _ in range(10)]  # 20 views = 4 epochs, the permutations run out mid-step
    assert all(len(set(s)) == 2 for s in steps)
    flat = [k for s in steps for k in s]
    assert all(sorted(flat[i:i + 5]) == list(range(5)) for i in range(0, 20, 5))


def test_defaults_and_an_idle_convergence_rule_leave_the_fit_unchanged(scene) -> None:
    gt, views = scene
    base = T.fit_gaussians(views, _cfg(init_budget=80))
    explicit = T.fit_gaussians(views, _cfg(init_budget=80, views_per_step=1,
                                           convergence=ConvergenceStop(enabled=True, min_fraction=1.0)))
    _same_fit(base, explicit)
    d = explicit.diagnostics
    assert d["stop_reason"] == "completed" and d["views_rendered"] == d["steps_run"] == 24
    assert d["views_per_step"] == 1 and len(d["epoch_losses"]) == 24 // 4


def test_two_views_per_step_render_two_and_count_both_in_the_statistics(scene, perturbed, monkeypatch) -> None:
    gt, views = scene
    calls = {"render": 0, "accumulate": 0}
    real_render, real_acc = T.render, D.accumulate  # the fit accumulates through densify.step_post_backward

    def counting_render(*a, **kw):
        calls["render"] += 1
        return real_render(*a, **kw)

    def counting_acc(*a, **kw):
        calls["accumulate"] += 1
        return real_acc(*a, **kw)

    monkeypatch.setattr(T, "render", counting_render)
    monkeypatch.setattr(D, "accumulate", counting_acc)
    res = T.fit_gaussians(views, _cfg(12, views_per_step=2), init=perturbed(gt))
    d = res.diagnostics
    assert calls["render"] == 24 and d["views_rendered"] == 24 and d["steps_run"] == 12
    assert calls["accumulate"] == 24  # every rendered view's meta (stop_iter 20 > the last step)
    assert len(d["loss_history"]["total"]) == 12 and len(d["epoch_losses"]) == 6
    assert d["densify"]["cloned"] + d["densify"]["split"] + d["densify"]["pruned"] >= 0 and res.model.all_finite()
    clamped = T.fit_gaussians(views, _cfg(2, views_per_step=9), init=perturbed(gt))
    assert clamped.diagnostics["views_per_step"] == 4 and clamped.diagnostics["views_rendered"] == 8


def test_a_step_of_two_views_averages_their_gradients_and_keeps_each_views_screen_gradient(scene,
                                                                                        perturbed) -> None:
    gt, views = scene
    cfg = _cfg(1)
    prepared = [T.prepare_view(v, cfg, torch.device("cpu")) for v in views]
    for pv, src in zip(prepared, T.lg_sources(prepared, 2)):
        pv.sources = src
    model = perturbed(gt)
    for name, p in model.named_params().items():
        setattr(model, name, p.detach().requires_grad_(True))
    bg = torch.zeros(3)
    singles, grads2d = [], []
    for pv in prepared[:2]:  # each view alone: its loss's gradients
        opt = make_optimizer(model, {n: 0.0 for n in model.named_params()})
        bad, _, metas = T._one_step(model, opt, [pv], prepared, cfg, bg)
        assert bad is None
        singles.append({n: p.grad.clone() for n, p in model.named_params().items()})
        grads2d.append(metas[0]["means2d"].grad.clone())
    opt = make_optimizer(model, {n: 0.0 for n in model.named_params()})  # lr 0: the model stays put
    bad, values, metas = T._one_step(model, opt, prepared[:2], prepared, cfg, bg)
    assert bad is None and len(metas) == 2
    for name, p in model.named_params().items():
        torch.testing.assert_close(p.grad, (singles[0][name] + singles[1][name]) / 2, rtol=1e-5, atol=1e-8)
    for meta, want in zip(metas, grads2d):
        torch.testing.assert_close(meta["means2d"].grad, want, rtol=1e-5, atol=1e-9)


def test_two_views_per_step_with_pose_refinement(scene, perturbed) -> None:
    gt, views = scene
    pr = PoseRefineConfig(mode=PoseRefineMode.ON, start_fraction=0.0)
    res = T.fit_gaussians(views, _cfg(8, views_per_step=3, pose_refine=pr), init=perturbed(gt))
    assert res.diagnostics["nan_skips"] == 0 and set(res.pose_corrections) == {0, 1}
    assert not np.allclose(res.pose_corrections[1], np.eye(4))  # the second panorama's correction moved


def test_convergence_stop_fires_on_a_plateau_and_not_when_disabled(scene) -> None:
    gt, views = scene
    frozen = LearningRates(means_init=0.0, means_final=0.0, log_scales=0.0, quats=0.0, opacity_logits=0.0,
                           colors=0.0)  # the loss is the same every epoch: a plateau
    off = DensifyPolicy(enabled=False)
    rule = ConvergenceStop(enabled=True, min_fraction=0.25, tolerance=1e-3, patience=2)
    res = T.fit_gaussians(views, _cfg(60, lr=frozen, densify=off, convergence=rule), init=gt)
    d = res.diagnostics
    # the first judged epoch closes at step 19 (its reference at 15 >= 60 / 4 - 1), the second flat one at 23
    assert d["stop_reason"].startswith("converged at step 24") and d["steps_run"] == 24
    full = T.fit_gaussians(views, _cfg(60, lr=frozen, densify=off), init=gt)
    assert full.diagnostics["stop_reason"] == "completed" and full.diagnostics["steps_run"] == 60


def test_convergence_tracker_judges_from_the_start_step_and_restarts_after_a_reset() -> None:
    rule = ConvergenceStop(enabled=True, tolerance=0.01, patience=2)
    tr = ConvergenceTracker(rule, n_views=2, start_step=6)
    stops = [tr.add(1.0, 1, step, resets=0) for step in range(8)]  # epochs close at steps 1, 3, 5, 7
    assert tr.epoch_end_steps == [1, 3, 5, 7] and tr.epoch_means == [1.0] * 4
    assert stops == [False] * 8 and tr.flat == 1  # only the epoch at 7 was compared (its reference closed at 5)
    assert not tr.add(1.0, 1, 8, resets=1) and not tr.add(1.0, 1, 9, resets=1)  # a reset: the streak restarts
    assert tr.flat == 0
    assert not tr.add(0.5, 2, 11, resets=1) and tr.flat == 0  # improved by half
    assert not tr.add(0.499, 2, 13, resets=1) and tr.add(0.499, 2, 15, resets=1)
    assert tr.reason(15).startswith("converged at step 16")
    idle = ConvergenceTracker(dataclasses.replace(rule, enabled=False), n_views=1, start_step=0)
    assert not any(idle.add(1.0, 1, s, 0) for s in range(10)) and idle.flat == 9


@pytest.mark.parametrize("kw, key", [
    ({"views_per_step": 0}, "splat.views_per_step"),
    ({"views_per_step": 1.5}, "splat.views_per_step"),
    ({"views_per_step": True}, "splat.views_per_step"),
    ({"convergence": {"enabled": 1}}, "splat.convergence.enabled"),
    ({"convergence": {"min_fraction": 1.5}}, "splat.convergence.min_fraction"),
    ({"convergence": {"min_fraction": float("nan")}}, "splat.convergence.min_fraction"),
    ({"convergence": {"tolerance": -0.1}}, "splat.convergence.tolerance"),
    ({"convergence": {"tolerance": float("inf")}}, "splat.convergence.tolerance"),
    ({"convergence": {"patience": 0}}, "splat.convergence.patience"),
    ({"convergence": {"patience": 2.0}}, "splat.convergence.patience"),
])
def test_bad_values_are_rejected_with_the_full_key(kw, key) -> None:
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        if "convergence" in kw:
            ConvergenceStop(**kw["convergence"])
        else:
            SplatConfig(**kw)


@pytest.mark.parametrize("override, key", [
    ("splat.views_per_step=0", "splat.views_per_step"),
    ("splat.convergence.tolerance=-1", "splat.convergence.tolerance"),
    ("splat.convergence.patience=0", "splat.convergence.patience"),
])
def test_bad_overrides_name_the_dotted_key(override, key) -> None:
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        make_config("fast", overrides=[override])
    ok = make_config("fast", overrides=["splat.views_per_step=2", "splat.convergence.enabled=true"])
    assert ok.splat.views_per_step == 2 and ok.splat.convergence.enabled
