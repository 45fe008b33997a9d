"""Tests of the ERP convention (panoimager_ros/geometry/erp.py)."""

from __future__ import annotations

import numpy as np
import pytest

from panoimager_ros.core.errors import InputError
from panoimager_ros.geometry import erp

H, W = 8, 16


def test_check_erp_shape() -> None:
    assert erp.check_erp_shape(np.zeros((H, W, 3))) == (H, W)
    assert erp.check_erp_shape(np.zeros((H, W))) == (H, W)
    with pytest.raises(InputError, match="^panorama: expected a 2:1"):
        erp.check_erp_shape(np.zeros((H, H, 3)))
    with pytest.raises(InputError, match="^panorama: expected an HxW"):
        erp.check_erp_shape(np.zeros((H,)))


def test_centre_pixel_looks_forward() -> None:
    # The centre of the image is the corner between the four middle pixels.
    d = erp.pixel_to_dir(np.array(W / 2 - 0.5), np.array(H / 2 - 0.5), W, H)
    np.testing.assert_allclose(d, [0.0, 0.0, 1.0], atol=1e-12)


def test_row_zero_looks_up_and_last_row_down() -> None:
    top = erp.pixel_to_dir(np.array(W / 2 - 0.5), np.array(-0.5), W, H)
    bottom = erp.pixel_to_dir(np.array(W / 2 - 0.5), np.array(H - 0.5), W, H)
    np.testing.assert_allclose(top, [0.0, -1.0, 0.0], atol=1e-12)  # optical -y is up
    np.testing.assert_allclose(bottom, [0.0, 1.0, 0.0], atol=1e-12)
    d0 = erp.pixel_to_dir(np.array(3.0), np.array(0.0), W, H)
    assert d0[1] < -0.9  # row 0 is close to straight up


def test_known_directions_right_and_back() -> None:
    # lon = +90 deg (3/4 of the width) looks along +x (right); the seam looks along -z.
    right = erp.pixel_to_dir(np.array(0.75 * W - 0.5), np.array(H / 2 - 0.5), W, H)
    back = erp.pixel_to_dir(np.array(-0.5), np.array(H / 2 - 0.5), W, H)
    np.testing.assert_allclose(right, [1.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(back, [0.0, 0.0, -1.0], atol=1e-12)


def test_u_wraps() -> None:
    lon = np.array([np.pi - 1e-9, -np.pi, np.pi + 0.1, -np.pi - 0.1])
    u, _ = erp.lonlat_to_pixel(lon, np.zeros(4), W, H)
    assert np.all(u >= -0.5) and np.all(u < W - 0.5)
    np.testing.assert_allclose(u[2], 0.1 / (2 * np.pi) * W - 0.5, atol=1e-9)
    np.testing.assert_allclose(u[3], W - 0.1 / (2 * np.pi) * W - 0.5, atol=1e-9)


def test_pixel_dir_round_trip() -> None:
    rng = np.random.default_rng(0)
    u = rng.uniform(-0.49, W - 0.51, 500)
    v = rng.uniform(0.0, H - 1.0, 500)
    d = erp.pixel_to_dir(u, v, W, H)
    assert d.shape == (500, 3)
    np.testing.assert_allclose(np.linalg.norm(d, axis=-1), 1.0, atol=1e-12)
    u2, v2 = erp.dir_to_pixel(d * 3.0, W, H)  # non-unit directions are fine
    np.testing.assert_allclose(u2, u, atol=1e-9)
    np.testing.assert_allclose(v2, v, atol=1e-9)


def test_dir_pixel_round_trip() -> None:
    rng = np.random.default_rng(1)
    d = rng.normal(size=(500, 3))
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    u, v = erp.dir_to_pixel(d, W, H)
    np.testing.assert_allclose(erp.pixel_to_dir(u, v, W, H), d, atol=1e-9)


def test_erp_directions_grid() -> None:
    g = erp.erp_directions(H, W)
    assert g.shape == (H, W, 3)
    np.testing.assert_allclose(g[2, 5], erp.pixel_to_dir(np.array(5.0), np.array(2.0), W, H))
    assert np.all(g[0, :, 1] < 0) and np.all(g[-1, :, 1] > 0)


def test_sample_erp_integer_pixels_exact() -> None:
    rng = np.random.default_rng(2)
    img = rng.uniform(size=(H, W, 3))
    vv, uu = np.meshgrid(np.arange(H), np.arange(W), indexing="ij")
    out = erp.sample_erp(img, uu.astype(float), vv.astype(float))
    assert out.shape == (H, W, 3) and out.dtype == np.float64
    np.testing.assert_allclose(out, img, atol=1e-12)
    gray = erp.sample_erp(img[..., 0], np.array([1.5]), np.array([2.0]))
    np.testing.assert_allclose(gray, [(img[2, 1, 0] + img[2, 2, 0]) / 2])


def test_sample_erp_seam_wrap() -> None:
    img = np.zeros((H, W))
    img[:, W - 1] = 1.0
    img[:, 0] = 3.0
    out = erp.sample_erp(img, np.array([W - 0.5, -0.5, W - 0.75]), np.full(3, 3.0))
    np.testing.assert_allclose(out, [2.0, 2.0, 0.75 * 1.0 + 0.25 * 3.0])


def test_sample_erp_pole_reflection() -> None:
    img = np.zeros((H, W))
    img[0, 2] = 1.0
    img[0, 2 + W // 2] = 5.0
    img[H - 1, 3] = 2.0
    img[H - 1, 3 + W // 2] = 4.0
    # v = -0.5 is the north pole: half row 0 at u, half row 0 at u + W/2 (across the pole).
    np.testing.assert_allclose(erp.sample_erp(img, np.array([2.0]), np.array([-0.5])), [3.0])
    np.testing.assert_allclose(erp.sample_erp(img, np.array([3.0]), np.array([H - 0.5])), [3.0])
    # v = -1 is row 0 seen from the other side of the pole.
    np.testing.assert_allclose(erp.sample_erp(img, np.array([2.0 + W // 2]), np.array([-1.0])), [1.0])


def test_sample_erp_continuous_across_seam() -> None:
    # A smooth function of the direction sampled just left / right of the seam agrees.
    g = erp.erp_directions(64, 128)
    img = g[..., 0] + 2 * g[..., 1]
    eps = 1e-6
    a = erp.sample_erp(img, np.array([128 - 0.5 - eps]), np.array([20.0]))
    b = erp.sample_erp(img, np.array([-0.5 + eps]), np.array([20.0]))
    np.testing.assert_allclose(a, b, atol=1e-4)


def _direction_from_the_convention(u: np.ndarray, v: np.ndarray, w: int, h: int) -> np.ndarray:
    """The convention written out here (DEVELOPING.md), independent of erp.py.

    lon = (u+0.5)/W*2pi - pi, lat = pi/2 - (v+0.5)/H*pi, extended past the poles (|lat| > pi/2
    is a direction on the far side of the pole); x = cos(lat)sin(lon), y = -sin(lat), z = cos(lat)cos(lon).
    """
    lon = (u + 0.5) / w * 2 * np.pi - np.pi
    lat = np.pi / 2 - (v + 0.5) / h * np.pi
    return np.stack([np.cos(lat) * np.sin(lon), -np.sin(lat), np.cos(lat) * np.cos(lon)], axis=-1)


def _in_range_pixel_of(d: np.ndarray, w: int, h: int) -> tuple[np.ndarray, np.ndarray]:
    """The in-range integer pixel a direction falls on, by atan2/asin (not erp.dir_to_pixel)."""
    lon = np.arctan2(d[..., 0], d[..., 2])
    lat = np.arcsin(np.clip(-d[..., 1], -1.0, 1.0))
    u = (lon + np.pi) / (2 * np.pi) * w - 0.5
    v = (np.pi / 2 - lat) / np.pi * h - 0.5
    return np.mod(np.rint(u).astype(np.int64), w), np.rint(v).astype(np.int64)


@pytest.mark.parametrize("rows_past", [(-1, -2, -3), (H, H + 1, H + 2)], ids=["north", "south"])
def test_sample_erp_past_the_pole_is_the_pixel_across_it(rows_past: tuple[int, ...]) -> None:
    # A row k past a pole looks in a direction (computed on the sphere) that lands on an in-range
    # pixel across the pole, at lon + pi; sampling there must give that pixel's value. Rows one,
    # two and three past the pole: clipping would hide an off-by-one only on the first.
    rng = np.random.default_rng(7)
    img = rng.uniform(size=(H, W))
    vv, uu = np.meshgrid(np.array(rows_past, dtype=float), np.arange(W, dtype=float), indexing="ij")
    cols, rows = _in_range_pixel_of(_direction_from_the_convention(uu, vv, W, H), W, H)
    assert np.all((rows >= 0) & (rows < H))
    np.testing.assert_array_equal(cols, np.mod(uu.astype(np.int64) + W // 2, W))  # across the pole
    np.testing.assert_allclose(erp.sample_erp(img, uu, vv), img[rows, cols], atol=1e-12)
    # Between two rows past the pole the sample blends the two pixels across it.
    mid = erp.sample_erp(img, uu[0], vv[0] + 0.5 * np.sign(vv[1] - vv[0]))
    np.testing.assert_allclose(mid, 0.5 * (img[rows[0], cols[0]] + img[rows[1], cols[1]]), atol=1e-12)


def test_the_smallest_erp_and_the_image_centre() -> None:
    assert erp.check_erp_shape(np.zeros((2, 4))) == (2, 4)  # 2 rows: the smallest 2:1 panorama
    with pytest.raises(InputError, match=r"^panorama: expected a 2:1 equirectangular image, got 2x1$"):
        erp.check_erp_shape(np.zeros((1, 2)))
    lon, lat = erp.pixel_to_lonlat(np.array([7.5, 0.0]), np.array([3.5, 0.0]), 16, 8)
    assert lon[0] == pytest.approx(0.0) and lat[0] == pytest.approx(0.0)  # the centre looks along +z
    assert -np.pi <= lon[1] < np.pi and lon[1] == pytest.approx(-np.pi + np.pi / 16)  # within [-pi, pi)


def test_dir_to_lonlat_ignores_length_and_survives_zero() -> None:
    d = erp.lonlat_to_dir(np.array([0.7, -2.0]), np.array([0.3, -1.1]))
    lon, lat = erp.dir_to_lonlat(0.25 * d)  # shorter than unit: the same angles
    np.testing.assert_allclose(lon, [0.7, -2.0], atol=1e-12)
    np.testing.assert_allclose(lat, [0.3, -1.1], atol=1e-12)
    lon0, lat0 = erp.dir_to_lonlat(np.zeros(3))
    assert lon0 == 0.0 and lat0 == 0.0  # no direction: finite, not nan


def test_sample_erp_far_past_the_poles_stays_in_the_image() -> None:
    img = np.arange(8 * 16, dtype=np.float64).reshape(8, 16)
    got = erp.sample_erp(img, np.array([3.0, 3.0]), np.array([-30.0, 40.0]))
    assert np.isfinite(got).all() and (got >= img.min()).all() and (got <= img.max()).all()
