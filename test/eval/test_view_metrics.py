"""Tests of panoimager_ros/eval/view_metrics.py: the latitude band, ZNCC, the nearest-photo re-orientation."""

from __future__ import annotations

import numpy as np
import pytest

from panoimager_ros.core.errors import InputError
from panoimager_ros.eval import view_metrics as vm
from panoimager_ros.geometry.erp import pixel_to_lonlat
from panoimager_ros.geometry.se3 import axis_angle_to_matrix, make_pose


def smooth_erp(h: int = 32, seed: int = 0) -> np.ndarray:
    """A smooth (h, 2h, 3) float image that is a function of the direction (continuous over the seam)."""
    from panoimager_ros.geometry.erp import erp_directions

    rng = np.random.default_rng(seed)
    d = erp_directions(h, 2 * h)
    w = rng.normal(size=(3, 3, 3))
    out = np.stack([0.5 + 0.15 * np.sum(np.sin(d @ w[c] * 2.0), axis=-1) for c in range(3)], axis=-1)
    return np.clip(out, 0, 1)


def test_latitude_rows_bound_the_band() -> None:
    h = 180
    r0, r1 = vm.latitude_rows(h, -60.0, 75.0)
    _, lat = pixel_to_lonlat(np.zeros(h), np.arange(h, dtype=float), 2 * h, h)
    lat = np.degrees(lat)
    assert lat[r0] <= 75.0 < lat[r0 - 1] and lat[r1 - 1] >= -60.0 > lat[r1]
    m = vm.latitude_mask(h, 2 * h)
    assert m[r0:r1].all() and not m[:r0].any() and not m[r1:].any()
    with pytest.raises(InputError, match=rf"^latitude band: expected .*-90 <= min < max <= 90, got {h}, 10.0..-10.0$"):
        vm.latitude_rows(h, 10.0, -10.0)


def test_scores_ignore_the_rows_outside_the_band() -> None:
    gt = smooth_erp(64)
    pred = gt.copy()
    r0, r1 = vm.latitude_rows(64)
    pred[:r0] = 1.0 - pred[:r0]  # wreck the ceiling and the tripod: the band is untouched
    pred[r1:] = 0.0
    s = vm.score_view(gt, pred)
    assert s.psnr == vm.PSNR_CAP_DB and s.zncc == pytest.approx(1.0) and s.ssim > 0.99
    pred[(r0 + r1) // 2] = 0.0  # one row inside the band does count
    assert vm.score_view(gt, pred).psnr < 40.0


def test_zncc_is_invariant_to_gain_and_offset_per_channel() -> None:
    a = smooth_erp(32, 1)
    b = a * np.array([0.5, 1.3, 0.8]) + np.array([0.2, -0.1, 0.05])
    assert vm.zncc(a, b) == pytest.approx(1.0, abs=1e-9)
    assert vm.zncc(a, 1.0 - a) == pytest.approx(-1.0, abs=1e-9)
    other = smooth_erp(32, 7)
    assert abs(vm.zncc(a, other)) < 0.9
    assert vm.zncc(a, np.full_like(a, 0.3)) == 0.0


def test_reorient_erp_undoes_a_known_rotation() -> None:
    h = 64
    img = smooth_erp(h, 3)
    src = make_pose(np.eye(3), np.zeros(3))
    rot = axis_angle_to_matrix(np.array([0.2, -0.5, 0.3]))
    tgt = make_pose(rot, np.array([1.0, 2.0, 3.0]))  # centres are ignored
    turned = vm.reorient_erp(img, src, tgt)
    back = vm.reorient_erp(turned, tgt, src)
    r0, r1 = vm.latitude_rows(h, -70, 70)
    assert np.abs(back - img)[r0:r1].mean() < 0.01  # there and back again
    assert np.abs(turned - img)[r0:r1].mean() > 0.03  # and the rotation did move it
    yaw = make_pose(axis_angle_to_matrix(np.array([0.0, -np.pi / 2, 0.0])), np.zeros(3))  # turn about the up axis
    shifted = vm.reorient_erp(img, src, yaw)
    assert np.allclose(shifted, np.roll(img, -h // 2, axis=1), atol=1e-6) or \
        np.allclose(shifted, np.roll(img, h // 2, axis=1), atol=1e-6)


def test_inside_extent_and_nearest() -> None:
    c = np.array([[0.0, 0.0, 1.4], [2.0, 0.0, 1.4], [1.0, 0.5, 1.4], [1.0, 3.0, 1.4]])
    assert vm.inside_extent(c, 2, 0.0) and not vm.inside_extent(c, 3, 0.0) and not vm.inside_extent(c, 0, 0.0)
    assert vm.inside_extent(c, 0, 1.0)
    assert vm.nearest_index(c, np.array([1.9, 0.2, 1.0])) == 1


def test_side_by_side_stacks_left_to_right() -> None:
    a, b = np.zeros((16, 32, 3)), np.ones((16, 32, 3))
    out = vm.side_by_side([a, b], ["a", "b"], gap=2)
    assert out.shape == (16, 66, 3) and out.dtype == np.uint8
    assert out[-1, 0].max() == 0 and out[-1, -1].min() == 255
    with pytest.raises(InputError, match=r"^side_by_side: expected as many labels as images, got 1 and 2$"):
        vm.side_by_side([a], ["a", "b"])
