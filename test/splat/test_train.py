"""Tests of panoimager_ros/splat/train.py on a tiny synthetic scene (real reference renderer)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from panoimager_ros.core.errors import CancelledError, ConfigError, InputError
from panoimager_ros.core.types import CancelToken
from panoimager_ros.splat import train as T
from panoimager_ros.splat.config import LearningRates, LossSwitches, SplatConfig
from panoimager_ros.splat.densify import DensifyPolicy
from panoimager_ros.splat.model import GaussianModel
from panoimager_ros.splat.rasterize import RasterBackend

K = np.array([[28.0, 0.0, 15.5], [0.0, 28.0, 15.5], [0.0, 0.0, 1.0]])


@pytest.fixture(scope="module")
def scene(plane_views) -> tuple[GaussianModel, list[T.TrainView]]:
    return plane_views(14, 0.1, (-0.3, 0.0, 0.3), K, 32)


def _perturbed(gt: GaussianModel, seed=0) -> GaussianModel:
    g = torch.Generator().manual_seed(seed)
    m = gt.detached()
    with torch.no_grad():
        m.color_logits.copy_(torch.randn(m.color_logits.shape, generator=g))
        m.opacity_logits.fill_(-1.0)
        m.means.add_(0.05 * torch.randn(m.means.shape, generator=g))
    return m


def _cfg(iterations=60, **kw) -> SplatConfig:
    cfg = SplatConfig(iterations=iterations, backend=RasterBackend.REFERENCE,
                      densify=DensifyPolicy(start_iter=20, interval=20, stop_iter=50, opacity_reset_interval=0))
    return dataclasses.replace(cfg, **kw)


def test_loss_decreases_substantially(scene):
    gt, views = scene
    calls = []
    cfg = _cfg(80, lr=dataclasses.replace(LearningRates(), colors=0.02))  # random colours: a faster colour lr
    res = T.fit_gaussians(views, cfg, progress=lambda *a: calls.append(a), init=_perturbed(gt))
    hist = res.diagnostics["loss_history"]["L_c"]
    print("L_c first/last 10:", np.mean(hist[:10]), np.mean(hist[-10:]))
    assert len(hist) == 80 and res.diagnostics["stop_reason"] == "completed"
    assert np.mean(hist[-10:]) < 0.5 * np.mean(hist[:10])
    assert res.model.all_finite() and res.diagnostics["nan_skips"] == 0
    # progress every ~5 %, fraction rising to 1
    assert 18 <= len(calls) <= 22 and all(c[0] == "splat" for c in calls)
    assert calls[-1][1] == pytest.approx(1.0) and np.all(np.diff([c[1] for c in calls]) > 0)
    assert set(res.diagnostics["timings"]) >= {"init_s", "train_s", "per_step_ms"}
    assert res.diagnostics["n_gaussians"] == res.model.num_gaussians


def test_same_seed_same_parameters(scene):
    gt, views = scene
    a = T.fit_gaussians(views, _cfg(30, seed=5), init=_perturbed(gt))
    b = T.fit_gaussians(views, _cfg(30, seed=5), init=_perturbed(gt))
    c = T.fit_gaussians(views, _cfg(30, seed=6), init=_perturbed(gt))
    for name, p in a.model.named_params().items():
        assert torch.equal(p, getattr(b.model, name)), name
    assert not torch.equal(a.model.color_logits, c.model.color_logits)


def test_default_init_from_depth_and_densify_fire(scene):
    _, views = scene
    cfg = _cfg(41, init_budget=150)
    res = T.fit_gaussians(views, cfg)
    d = res.diagnostics
    assert d["init"] == "depth" and d["init_info"]["n_init"] == 150
    assert d["densify"]["cloned"] + d["densify"]["split"] > 0 and res.model.num_gaussians != 150
    assert d["lg_sources"][1] and 1 not in d["lg_sources"][1]  # the middle view has overlapping neighbours


def test_nan_in_some_steps_is_skipped_and_never_returned(scene, monkeypatch):
    gt, views = scene
    real = T.render
    count = {"n": 0}

    def flaky(*args, **kwargs):
        out = real(*args, **kwargs)
        count["n"] += 1
        if count["n"] % 4 == 0:
            out.rgb = out.rgb * float("nan")
        return out

    monkeypatch.setattr(T, "render", flaky)
    res = T.fit_gaussians(views, _cfg(20), init=_perturbed(gt))
    d = res.diagnostics
    assert d["nan_skips"] == 5 and d["stop_reason"] == "completed"
    assert d["nan_events"][0] == "step 3: loss L_c"
    assert res.model.all_finite()


def test_persistent_nan_stops_cleanly(scene, monkeypatch):
    gt, views = scene
    real = T.render

    def broken(*args, **kwargs):
        out = real(*args, **kwargs)
        out.depth = out.depth + float("inf")
        return out

    monkeypatch.setattr(T, "render", broken)
    init = _perturbed(gt)
    res = T.fit_gaussians(views, _cfg(50, max_bad_steps=3), init=init)
    assert res.diagnostics["steps_run"] == 3 and res.diagnostics["stop_reason"].startswith("numerical")
    assert res.model.all_finite()
    # no bad update was applied (equal up to the float rounding of the fit's world scaling, splat/scale.py)
    torch.testing.assert_close(res.model.means, init.means, rtol=1e-6, atol=1e-6)


def test_nan_gradient_is_detected(scene, monkeypatch):
    gt, views = scene
    real = T.render

    def bad_grad(means, *args, **kwargs):
        means = means * 1.0
        means.register_hook(lambda g: g * float("nan"))
        return real(means, *args, **kwargs)

    monkeypatch.setattr(T, "render", bad_grad)
    res = T.fit_gaussians(views, _cfg(10, max_bad_steps=2), init=_perturbed(gt))
    assert res.diagnostics["nan_events"][0] == "step 0: gradient of means"
    assert res.model.all_finite()


def test_cancel_stops_the_fit(scene):
    gt, views = scene
    token = CancelToken()
    seen = []

    def progress(stage, frac, msg):
        seen.append(frac)
        token.cancel()

    with pytest.raises(CancelledError, match="^cancelled at splat step 5$"):
        T.fit_gaussians(views, _cfg(100), progress=progress, cancel=token, init=_perturbed(gt))
    assert len(seen) == 1  # the step after the first report was never run


@pytest.mark.parametrize("off", ["use_l_d", "use_l_g", "use_l_a"])
def test_each_term_can_be_switched_off(scene, off):
    gt, views = scene
    sw = dataclasses.replace(LossSwitches(), **{off: False})
    res = T.fit_gaussians(views, _cfg(6, switches=sw), init=_perturbed(gt))
    hist = res.diagnostics["loss_history"]
    term = {"use_l_d": "L_d", "use_l_g": "L_g", "use_l_a": "L_a"}[off]
    assert all(v == 0.0 for v in hist[term])
    assert any(v > 0.0 for v in hist["L_d" if term != "L_d" else "L_g"])  # the others still run
    if off == "use_l_g":
        assert res.diagnostics["lg_sources"] == [[], [], []]


def _prepared_with_sources(views, cfg):
    prepared = [T.prepare_view(v, cfg, torch.device("cpu")) for v in views]
    for pv, src in zip(prepared, T.lg_sources(prepared, 2)):
        pv.sources = src
    return prepared


def test_step_terms_match_the_switches(scene):
    gt, views = scene
    cfg = _cfg(1)
    prepared = _prepared_with_sources(views, cfg)
    m = _perturbed(gt)
    out = T._render(m, prepared[0], cfg, torch.zeros(3))
    assert set(T.step_terms(m, out, prepared[0], prepared, cfg)) == {"L_c", "L_d", "L_g", "L_a"}
    cfg2 = dataclasses.replace(cfg, switches=LossSwitches(False, False, False, True))
    assert set(T.step_terms(m, out, prepared[0], prepared, cfg2)) == {"L_c"}


def test_kept_lg_warps_give_the_same_terms_and_follow_a_moved_pose(scene):
    gt, views = scene
    cfg = _cfg(1)
    prepared = _prepared_with_sources(views, cfg)
    m = _perturbed(gt)
    dst = prepared[1]
    assert dst.sources
    out = T._render(m, dst, cfg, torch.zeros(3))
    fresh = T.step_terms(m, out, dst, prepared, cfg)["L_g"]  # no cache: every warp computed
    warps = T.WarpCache(64.0)
    first = T.step_terms(m, out, dst, prepared, cfg, warps)["L_g"]
    again = T.step_terms(m, out, dst, prepared, cfg, warps)["L_g"]
    assert torch.equal(fresh, first) and torch.equal(first, again)
    assert warps.misses == len(dst.sources) and warps.hits == len(dst.sources) and warps.used_bytes > 0
    moved = prepared[dst.sources[0]]
    moved.cam = moved.cam.clone()
    moved.cam[0, 3] += 0.3  # the source's pose moved: its warp is computed anew
    T.step_terms(m, out, dst, prepared, cfg, warps)
    assert warps.misses == len(dst.sources) + 1
    none = T.WarpCache(0.0)  # no budget: nothing kept, same terms
    assert torch.equal(T.step_terms(m, out, dst, prepared, cfg, none)["L_g"],
                       T.step_terms(m, out, dst, prepared, cfg)["L_g"])
    assert none.used_bytes == 0 and not none.kept


def test_synthetic_views_are_weighted_and_can_be_dropped(scene):
    gt, views = scene
    syn = dataclasses.replace(views[1], synthetic=True, weight=0.0)
    res = T.fit_gaussians([views[0], syn], _cfg(8), init=_perturbed(gt))
    assert res.diagnostics["n_views"] == 2
    assert 0.0 in res.diagnostics["loss_history"]["L_c"]  # omega = 0: no photometric pull from the target
    res2 = T.fit_gaussians([views[0], syn], _cfg(2, switches=LossSwitches(use_synthetic=False)), init=gt)
    assert res2.diagnostics["n_views"] == 1


def test_input_validation(scene):
    _, views = scene
    bad = dataclasses.replace(views[0], image=views[0].image.copy())
    bad.image[0, 0, 0] = np.nan
    with pytest.raises(InputError, match="view 0 image"):
        T.fit_gaussians([bad], _cfg(1))
    with pytest.raises(InputError, match="view 1 depth"):
        T.fit_gaussians([views[0], dataclasses.replace(views[1], depth=np.zeros((3, 3)))], _cfg(1))
    with pytest.raises(InputError, match="views"):
        T.fit_gaussians([], _cfg(1))


def test_sphere_init_recorded_without_depth(scene):
    _, views = scene
    nodepth = [dataclasses.replace(v, depth=None, depth_conf=None) for v in views]
    res = T.fit_gaussians(nodepth, _cfg(2, init_budget=64))
    assert res.diagnostics["init"] == "sphere" and res.model.num_gaussians <= 64 + 64


def test_coarse_to_fine_draws_half_resolution_views_first(scene, monkeypatch):
    gt, views = scene
    sizes = []
    real = T._one_step

    def spy(model, opt, pvs, *args, **kwargs):
        sizes.extend(pv.hw for pv in pvs)
        return real(model, opt, pvs, *args, **kwargs)

    monkeypatch.setattr(T, "_one_step", spy)
    res = T.fit_gaussians(views, _cfg(8, coarse_fraction=0.5), init=_perturbed(gt))
    full = tuple(np.asarray(views[0].image).shape[:2])
    assert sizes[:4] == [(full[0] // 2, full[1] // 2)] * 4 and sizes[4:] == [full] * 4
    assert res.diagnostics["coarse_steps"] == 4 and res.model.all_finite()
    with pytest.raises(ConfigError, match="coarse_fraction"):
        SplatConfig(coarse_fraction=1.0)
