"""Tests of the PLY exporters (INRIA Gaussian layout and coloured clouds)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from plyfile import PlyData

from panoimager_ros.core.errors import InputError, NumericalError
from panoimager_ros.splat.export import (
    SH_C0,
    ColorKind,
    read_cloud_ply,
    read_gaussians_ply,
    write_cloud_ply,
    write_gaussians_ply,
)


def _params(n: int = 7, seed: int = 0):
    rng = np.random.default_rng(seed)
    return dict(
        means=rng.normal(size=(n, 3)).astype(np.float32),
        quats_wxyz=rng.normal(size=(n, 4)).astype(np.float32),
        log_scales=rng.normal(size=(n, 3)).astype(np.float32) - 3,
        opacity_logits=rng.normal(size=n).astype(np.float32),
        colors_or_sh_dc=rng.uniform(size=(n, 3)).astype(np.float32),
    )


def test_gaussian_layout_and_round_trip(tmp_path):
    p = _params()
    path = write_gaussians_ply(tmp_path / "g.ply", **p)
    ply = PlyData.read(str(path))
    assert ply.byte_order == "<" and not ply.text
    names = [q.name for q in ply["vertex"].properties]
    expected = (["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"] + [f"f_rest_{i}" for i in range(45)]
                + ["opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"])
    assert names == expected
    g = read_gaussians_ply(path)
    np.testing.assert_allclose(g.means, p["means"])
    np.testing.assert_allclose(g.quats_wxyz, p["quats_wxyz"])
    np.testing.assert_allclose(g.log_scales, p["log_scales"])
    np.testing.assert_allclose(g.opacity_logits, p["opacity_logits"])
    np.testing.assert_allclose(g.sh_dc, (p["colors_or_sh_dc"] - 0.5) / SH_C0, rtol=1e-6)
    np.testing.assert_allclose(g.colors, p["colors_or_sh_dc"], atol=1e-6)
    assert g.sh_rest.shape == (7, 15, 3) and np.all(g.sh_rest == 0)
    assert not [f for f in tmp_path.iterdir() if f.name != "g.ply"]  # no temp file left


def test_sh_rest_channel_major_and_torch_inputs(tmp_path):
    p = {k: torch.from_numpy(v) for k, v in _params(5).items()}
    rest = torch.arange(5 * 3 * 3, dtype=torch.float32).reshape(5, 3, 3)  # degree 1: (N, 3 coeffs, 3 channels)
    path = write_gaussians_ply(tmp_path / "g.ply", **p, sh_rest=rest, color_kind=ColorKind.SH_DC)
    v = PlyData.read(str(path))["vertex"]
    assert float(v["f_rest_1"][0]) == float(rest[0, 1, 0])  # red coefficient 2
    assert float(v["f_rest_3"][0]) == float(rest[0, 0, 1])  # green coefficient 1
    g = read_gaussians_ply(path)
    np.testing.assert_array_equal(g.sh_rest, rest.numpy())
    np.testing.assert_allclose(g.sh_dc, p["colors_or_sh_dc"].numpy())


def test_no_sh_rest_padding(tmp_path):
    path = write_gaussians_ply(tmp_path / "g.ply", **_params(3), pad_sh_degree=0)
    assert not any(q.name.startswith("f_rest") for q in PlyData.read(str(path))["vertex"].properties)
    assert read_gaussians_ply(path).sh_rest is None


def test_nan_raises_and_leaves_no_file(tmp_path):
    p = _params()
    p["log_scales"][2, 1] = np.nan
    with pytest.raises(NumericalError, match="log_scales"):
        write_gaussians_ply(tmp_path / "g.ply", **p)
    assert list(tmp_path.iterdir()) == []


def test_failed_write_keeps_previous_file(tmp_path):
    target = tmp_path / "g.ply"
    write_gaussians_ply(target, **_params(4))
    before = target.read_bytes()
    p = _params(4, seed=1)
    p["means"][0, 0] = np.inf
    with pytest.raises(NumericalError, match=r"write_gaussians_ply\(g\.ply\): 1 non-finite values in 'means'"):
        write_gaussians_ply(target, **p)
    assert target.read_bytes() == before and len(list(tmp_path.iterdir())) == 1


def test_bad_shape_raises(tmp_path):
    p = _params()
    p["quats_wxyz"] = p["quats_wxyz"][:, :3]
    with pytest.raises(InputError, match="quats_wxyz"):
        write_gaussians_ply(tmp_path / "g.ply", **p)


def test_cloud_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    xyz = rng.normal(size=(11, 3)).astype(np.float32)
    rgb = rng.integers(0, 256, size=(11, 3), dtype=np.uint8)
    path = write_cloud_ply(tmp_path / "sub" / "c.ply", xyz, rgb)
    v = PlyData.read(str(path))["vertex"]
    assert [q.name for q in v.properties] == ["x", "y", "z", "red", "green", "blue"]
    xyz2, rgb2 = read_cloud_ply(path)
    np.testing.assert_array_equal(xyz2, xyz)
    np.testing.assert_array_equal(rgb2, rgb)
    assert rgb2.dtype == np.uint8


def test_cloud_rejects_bad_input(tmp_path):
    xyz = np.zeros((3, 3), np.float32)
    with pytest.raises(InputError, match="rgb"):
        write_cloud_ply(tmp_path / "c.ply", xyz, np.zeros((3, 3), np.float32))
    xyz[1, 1] = np.nan
    with pytest.raises(NumericalError, match=r"^non-finite values at write_cloud_ply\(c\.ply\): 1 non-finite xyz"):
        write_cloud_ply(tmp_path / "c.ply", xyz, np.zeros((3, 3), np.uint8))
    assert list(tmp_path.iterdir()) == []
