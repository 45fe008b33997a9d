"""Tests of panoimager_ros/eval/npz_cache.py: private cache folders and the pickle-free codec."""

from __future__ import annotations

import os
import stat
import zipfile

import numpy as np
import pytest
import torch

from panoimager_ros.core.errors import InputError
from panoimager_ros.core.types import ChartGeometry, Panorama, PriorDiagnostics, PriorResult, ScaleKind
from panoimager_ros.eval import npz_cache


def test_cache_dir_is_private_under_xdg(tmp_path, monkeypatch) -> None:
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    monkeypatch.delenv("BENCH_SPLAT_CACHE", raising=False)
    path = npz_cache.cache_dir("bench_splat", "BENCH_SPLAT_CACHE")
    assert path == tmp_path / "xdg" / "panoimager" / "bench_splat"
    assert stat.S_IMODE(path.stat().st_mode) == 0o700 and stat.S_IMODE(path.parent.stat().st_mode) == 0o700


def test_cache_dir_refuses_a_folder_others_can_write(tmp_path, monkeypatch) -> None:
    shared = tmp_path / "shared"
    shared.mkdir()
    os.chmod(shared, 0o777)
    monkeypatch.setenv("BENCH_SPLAT_CACHE", str(shared))
    with pytest.raises(InputError, match="others cannot write"):
        npz_cache.cache_dir("bench_splat", "BENCH_SPLAT_CACHE")


def test_round_trip_of_pipeline_dataclasses(tmp_path) -> None:
    rng = np.random.default_rng(0)
    pano = Panorama(rng.integers(0, 255, (4, 8, 3), dtype=np.uint8), 1.5, 2, "cam", np.eye(4), None)
    geo = ChartGeometry(np.eye(4), np.eye(3), rng.random((2, 2), dtype=np.float32), np.ones((2, 2), np.float32))
    prior = PriorResult(charts=[geo], pano_world_from_cam=[np.eye(4)], scale=list(ScaleKind)[-1],
                        diagnostics=PriorDiagnostics([3], [0.5], None))
    obj = ([pano], prior, {"t": 1.25}, torch.arange(3.0), None, (1, "x"))
    path = npz_cache.save(tmp_path / "c.npz", obj)
    with zipfile.ZipFile(path) as z:  # arrays and a JSON structure only: nothing for an unpickler
        assert all(n.endswith(".npy") for n in z.namelist())
    back = npz_cache.load(path)
    assert isinstance(back[0][0], Panorama) and back[0][0].stamp == 1.5 and back[0][0].depth_gt is None
    np.testing.assert_array_equal(back[0][0].image, pano.image)
    assert back[1].scale is prior.scale and back[1].diagnostics.inlier_counts == [3]
    np.testing.assert_array_equal(back[1].charts[0].depth, geo.depth)
    assert back[2] == {"t": 1.25} and torch.equal(back[3], torch.arange(3.0)) and back[4] is None
    assert back[5] == (1, "x")


def test_load_rebuilds_only_panoimager_classes(tmp_path) -> None:
    import json

    path = tmp_path / "evil.npz"
    structure = {"__dataclass__": "subprocess:Popen", "fields": {"args": "true"}}
    np.savez(path, __structure__=np.array(json.dumps(structure)))
    with pytest.raises(InputError, match="panoimager_ros"):
        npz_cache.load(path)
    np.savez(path, x=np.array([object()], dtype=object))  # a pickled object array
    with pytest.raises(InputError, match="readable .npz"):
        npz_cache.load(path)


def test_bench_splat_capture_cache_is_npz(tmp_path, monkeypatch) -> None:
    from panoimager_ros.eval import bench_splat

    monkeypatch.setenv("BENCH_SPLAT_CACHE", str(tmp_path / "c"))
    cap = bench_splat._capture("orbit", 2, 16, 0)
    again = bench_splat._capture("orbit", 2, 16, 0)  # from the cache
    assert [p.name for p in (tmp_path / "c").iterdir()] == ["orbit_2_16_0.npz"]
    assert again.scene == cap.scene and len(again.held_out) == len(cap.held_out)
    np.testing.assert_array_equal(again.panoramas[1].image, cap.panoramas[1].image)
    assert stat.S_IMODE((tmp_path / "c").stat().st_mode) == 0o700
