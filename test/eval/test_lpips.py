"""Tests of the torch AlexNet-LPIPS (weights-dependent tests skip when no backbone is installed)."""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np
import pytest
import torch

from panoimager_ros.core.errors import BackendUnavailableError, InputError
from panoimager_ros.eval import lpips as L

needs_weights = pytest.mark.skipif(not L.available(), reason="AlexNet-LPIPS backbone weights not installed")


def _image(seed: int = 0, size: int = 64) -> np.ndarray:
    """A float (size, size, 3) image in [0.2, 0.8]: smooth colour blobs plus fine texture."""
    import cv2

    rng = np.random.default_rng(seed)
    coarse = cv2.resize(rng.random((6, 6, 3)).astype(np.float32), (size, size), interpolation=cv2.INTER_CUBIC)
    return (0.2 + 0.45 * coarse.clip(0, 1) + 0.15 * rng.random((size, size, 3))).astype(np.float32)


@pytest.fixture(scope="module")
def model() -> L.LpipsAlex:
    torch.set_num_threads(1)
    return L.LpipsAlex.load()


def _random_flax_params(rng: np.random.Generator) -> dict:
    alex = {f"Conv_{i}": {"kernel": rng.normal(0, 0.05, (k, k, c, o)).astype(np.float32),
                          "bias": rng.normal(0, 0.1, o).astype(np.float32)}
            for i, (o, c, k, _, _) in enumerate(L.ALEX_CONVS)}
    params = {"AlexNet_0": alex}
    for i, (o, *_) in enumerate(L.ALEX_CONVS):
        params[f"NetLinLayer_{i}"] = {"Conv_0": {"kernel": rng.random((1, 1, o, 1)).astype(np.float32)}}
    return params


# ------------------------------------------------------------ no weights needed

def test_vendored_heads() -> None:
    heads = L.load_heads()
    assert [h.shape for h in heads] == [(o,) for o, *_ in L.ALEX_CONVS]
    assert all((h >= 0).all() and h.max() > 0 for h in heads)  # LPIPS clamps heads to >= 0


def test_flax_kernel_layout_matches_direct_correlation() -> None:
    """HWIO -> OIHW conversion: conv1 (stride 4, pad 2) equals an explicit flax-style correlation."""
    rng = np.random.default_rng(1)
    params = _random_flax_params(rng)
    w = L._from_jax_ckpt(pickle.dumps(params), "synthetic")
    m = L.LpipsAlex(w)
    x = rng.random((3, 40, 36)).astype(np.float32)
    h = (2 * x - 1 - np.array(L._SHIFT, np.float32)[:, None, None]) / np.array(L._SCALE, np.float32)[:, None, None]
    hp = np.pad(h, ((0, 0), (2, 2), (2, 2)))
    k, b = params["AlexNet_0"]["Conv_0"]["kernel"], params["AlexNet_0"]["Conv_0"]["bias"]  # (11, 11, 3, 64)
    out = m.features(torch.from_numpy(x)[None])[0][0].numpy()  # [64, h1, w1]
    for yy, xx in [(0, 0), (3, 5), (out.shape[1] - 1, out.shape[2] - 1)]:
        patch = hp[:, 4 * yy:4 * yy + 11, 4 * xx:4 * xx + 11]  # (3, 11, 11)
        ref = np.maximum(np.einsum("iyx,yxio->o", patch, k) + b, 0.0)
        np.testing.assert_allclose(out[:, yy, xx], ref, rtol=1e-4, atol=1e-4)
    np.testing.assert_array_equal(w.lin_weights[2], params["NetLinLayer_2"]["Conv_0"]["kernel"].reshape(-1))


def test_unpickler_refuses_code() -> None:
    class Evil:
        def __reduce__(self):
            return (print, ("pwned",))

    with pytest.raises(InputError, match="^evil:"):
        L._from_jax_ckpt(pickle.dumps({"AlexNet_0": Evil()}), "evil")


def test_save_read_round_trip(tmp_path: Path) -> None:
    w = L._from_jax_ckpt(pickle.dumps(_random_flax_params(np.random.default_rng(2))), "synthetic")
    back = L.read_weights(L.save_weights(w, tmp_path / "w.npz", with_heads=True))
    for a, b in zip(w.conv_weights + w.conv_biases + w.lin_weights, back.conv_weights + back.conv_biases
                    + back.lin_weights):
        np.testing.assert_array_equal(a, b)
    no_heads = L.read_weights(L.save_weights(w, tmp_path / "b.npz"))  # heads fall back to the vendored ones
    np.testing.assert_array_equal(no_heads.lin_weights[0], L.load_heads()[0])


def test_missing_weights(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    assert not L.available(tmp_path / "nope.npz")
    with pytest.raises(BackendUnavailableError, match=r"^backend 'lpips' unavailable: no AlexNet weights at .*nope\.npz"):
        L.LpipsAlex.load(tmp_path / "nope.npz")
    monkeypatch.setenv(L.ENV_VAR, str(tmp_path / "nope.npz"))
    assert not L.available()
    with pytest.raises(InputError, match="^PANOIMAGER_LPIPS_WEIGHTS:"):
        L.find_weights()
    bad = tmp_path / "x.txt"
    bad.write_text("x")
    with pytest.raises(InputError, match=r"x\.txt: a \.npz"):
        L.read_weights(bad)


def test_env_var_is_used(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    p = L.save_weights(L._from_jax_ckpt(pickle.dumps(_random_flax_params(np.random.default_rng(3))), "s"),
                       tmp_path / "env.npz")
    monkeypatch.setenv(L.ENV_VAR, str(p))
    assert L.find_weights() == p and L.available()


def test_input_checks() -> None:
    m = L.LpipsAlex(L._from_jax_ckpt(pickle.dumps(_random_flax_params(np.random.default_rng(4))), "s"))
    with pytest.raises(InputError, match="^images: expected two"):
        m(torch.rand(1, 3, 64, 64), torch.rand(1, 3, 64, 48))
    with pytest.raises(InputError, match="^images: expected H, W >= 32"):
        m(torch.rand(1, 3, 16, 16), torch.rand(1, 3, 16, 16))
    with pytest.raises(InputError, match="^image: expected a float image"):
        L.to_tensor(np.full((32, 32, 3), 2.0, np.float32))
    with pytest.raises(InputError, match=r"^image: expected an \(H, W, 3\)"):
        L.to_tensor(np.zeros((32, 32), np.float32))


# --------------------------------------------------------------- real weights

@needs_weights
def test_identical_is_zero_and_symmetric(model: L.LpipsAlex) -> None:
    a, b = _image(0), _image(1)
    assert L.lpips(a, a, model) == pytest.approx(0.0, abs=1e-7)
    d_ab, d_ba = L.lpips(a, b, model), L.lpips(b, a, model)
    assert d_ab > 0.05
    assert d_ab == pytest.approx(d_ba, rel=1e-5)


@needs_weights
def test_noise_monotone_and_bounded(model: L.LpipsAlex) -> None:
    a = _image(0)
    noise = np.random.default_rng(5).normal(size=a.shape).astype(np.float32)
    d = [L.lpips(a, np.clip(a + s * noise, 0, 1), model) for s in (0.01, 0.03, 0.1, 0.3)]
    assert all(x < y for x, y in zip(d, d[1:]))
    assert 0.0 < d[0] and d[-1] < model.upper_bound()


@needs_weights
def test_global_shift_is_milder_than_noise(model: L.LpipsAlex) -> None:
    # LPIPS is built to tolerate small photometric shifts far more than structural noise.
    a = _image(2)
    shifted = L.lpips(a, np.clip(a + 0.05, 0, 1), model)
    noisy = L.lpips(a, np.clip(a + 0.05 * np.random.default_rng(6).normal(size=a.shape), 0, 1).astype(np.float32),
                    model)
    assert 0.0 < shifted < noisy


@needs_weights
def test_batch_uint8_and_gradient(model: L.LpipsAlex) -> None:
    a, b = _image(3), _image(4)
    ta, tb = L.to_tensor(a), L.to_tensor(b)
    batch = model(torch.cat([ta, tb]), torch.cat([tb, tb]))
    assert batch.shape == (2,)
    assert batch[0].item() == pytest.approx(L.lpips(a, b, model), rel=1e-5) and batch[1].item() == pytest.approx(0)
    a8 = (a * 255).round().astype(np.uint8)
    assert L.lpips(a8, a8.astype(np.float32) / 255, model) == pytest.approx(0.0, abs=1e-7)
    x = ta.clone().requires_grad_(True)
    model(x, tb).sum().backward()
    assert x.grad is not None and torch.isfinite(x.grad).all() and x.grad.abs().sum() > 0
