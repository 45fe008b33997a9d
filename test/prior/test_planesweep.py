"""Tests of the spherical plane sweep (panoimager_ros/prior/planesweep.py)."""

from __future__ import annotations

import numpy as np
import pytest

from panoimager_ros.core.errors import InputError
from panoimager_ros.geometry.erp import erp_directions
from panoimager_ros.geometry.se3 import make_pose
from panoimager_ros.prior import planesweep as ps
from panoimager_ros.synthetic.scenes import TrajectoryKind, make_capture


def _noise(h: int = 32, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(0, 255, (h, 2 * h)).astype(np.float32)


def test_inverse_depth_samples() -> None:
    d = ps.inverse_depth_samples(0.5, 10.0, 8)
    assert d.shape == (8,) and d[0] == pytest.approx(0.5) and d[-1] == pytest.approx(10.0)
    assert np.all(np.diff(d) > 0)
    np.testing.assert_allclose(np.diff(1.0 / d), (1.0 / 10.0 - 1.0 / 0.5) / 7)
    with pytest.raises(InputError, match="^depth range:"):
        ps.inverse_depth_samples(2.0, 1.0, 8)


def test_zncc_known_values() -> None:
    a = _noise()
    np.testing.assert_allclose(ps.zncc(a, a, 5, eps=1e-6), 1.0, atol=1e-3)
    np.testing.assert_allclose(ps.zncc(a, 3.0 * a + 20.0, 5, eps=1e-6), 1.0, atol=1e-3)  # gain/offset invariant
    np.testing.assert_allclose(ps.zncc(a, 255.0 - a, 5, eps=1e-6), -1.0, atol=1e-3)


def test_warp_identity_round_trip() -> None:
    g = _noise()
    dirs = erp_directions(*g.shape)
    for depth in (0.5, 3.0):
        np.testing.assert_allclose(ps.warp_to_reference(g, dirs, np.zeros(3), depth), g, atol=1e-2)


def test_warp_yaw_rotation_is_column_shift() -> None:
    g = _noise()
    h, w = g.shape
    a = 2 * np.pi * 4 / w  # four columns
    c, s = np.cos(a), np.sin(a)
    r = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])  # neighbour sees lon + a
    warped = ps.warp_to_reference(g, erp_directions(h, w) @ r.T, np.zeros(3), 2.0)
    np.testing.assert_allclose(warped, np.roll(g, -4, axis=1), atol=1e-2)


def test_winner_take_all_subsample() -> None:
    depths = ps.inverse_depth_samples(1.0, 10.0, 16)
    inv = 1.0 / depths
    true_inv = inv[6] + 0.3 * (inv[7] - inv[6])
    vol = ((inv[:, None, None] - true_inv) ** 2 * np.ones((16, 2, 3))).astype(np.float32)
    d, c = ps.winner_take_all(vol, depths)
    assert d.shape == (2, 3) and c.shape == (2, 3)
    np.testing.assert_allclose(1.0 / d, true_inv, rtol=1e-5)


def test_triangulation_angle_known_value() -> None:
    poses = [np.eye(4), make_pose(np.eye(3), [1.0, 0.0, 0.0])]
    depth = np.ones((4, 8))  # points at distance 1 around cam 0
    ang = ps.triangulation_angle_deg(depth, poses, 0, [1])
    dirs = erp_directions(4, 8)
    a, b = -dirs, np.array([1.0, 0, 0]) - dirs
    expect = np.degrees(np.arccos(np.sum(a * b, -1) / np.linalg.norm(b, axis=-1)))
    np.testing.assert_allclose(ang, expect, atol=1e-8)


def test_edge_aware_fill() -> None:
    p = ps.SweepParams()
    depth = np.full((16, 32), 2.0, np.float32)
    conf = np.zeros((16, 32), np.float32)
    conf[:, :16] = 1.0
    d, c = ps.edge_aware_fill(depth * np.where(conf > 0, 1, 0), conf, np.zeros((16, 32), np.float32), p)
    np.testing.assert_allclose(d, 2.0, rtol=1e-5)  # constant depth spreads exactly
    assert np.all(c[:, :16] == 1.0) and np.all(c[:, 16:] == p.fill_confidence)
    d0, c0 = ps.edge_aware_fill(depth, np.zeros_like(conf), np.zeros_like(depth), p)
    assert not d0.any() and not c0.any()  # nothing confident -> nothing invented


@pytest.fixture(scope="module")
def orbit():
    return make_capture(TrajectoryKind.ORBIT, num_panos=3, height=96, seed=0)


def test_sweep_depths_on_orbit_scene(orbit) -> None:
    panos = orbit.panoramas
    poses = [p.world_from_cam_gt for p in panos]
    p = ps.SweepParams(height=48, num_planes=40)
    depths, confs, tri = ps.sweep_depths([x.image for x in panos], poses, 0.4, 8.0, p)
    assert len(depths) == 3 and depths[0].shape == (48, 96) and confs[0].dtype == np.float32
    for x, d, c in zip(panos, depths, confs):
        gt = x.depth_gt[1::2, 1::2]
        m = c >= 0.5
        assert m.mean() > 0.5
        assert np.median(np.abs(d[m] - gt[m]) / gt[m]) < 0.05
        assert np.all((c >= 0) & (c <= 1)) and np.all(d[c > 0] > 0)
    for x, d, c, t in zip(panos, depths, confs, tri):
        # triangulated: every confident pixel with its depth, plus matched ones the cross-check dropped
        gt, m, k = x.depth_gt[1::2, 1::2], c >= 0.5, t > 0
        np.testing.assert_array_equal(t[m], d[m])
        assert np.all(k[m]) and k.mean() > m.mean() and t.dtype == np.float32
        assert np.median(np.abs(t[k & ~m] - gt[k & ~m]) / gt[k & ~m]) < 0.1


def test_sweep_bad_inputs(orbit) -> None:
    img = orbit.panoramas[0].image
    with pytest.raises(InputError, match="^plane sweep:"):
        ps.sweep_depths([img], [np.eye(4)], 0.5, 5.0, ps.SweepParams(height=16))
    with pytest.raises(InputError, match="^plane sweep:"):
        ps.sweep_depths([img, img], [np.eye(4)], 0.5, 5.0, ps.SweepParams(height=16))
