"""Tests of pinhole helpers (panoimager_ros/geometry/pinhole.py)."""

from __future__ import annotations

import numpy as np
import pytest

from panoimager_ros.core.errors import ConfigError
from panoimager_ros.geometry import pinhole


def test_intrinsics_from_fov_known_values() -> None:
    k = pinhole.intrinsics_from_fov(90.0, 64, 48)
    assert k.shape == (3, 3)
    assert k[0, 0] == pytest.approx(32.0) and k[1, 1] == pytest.approx(32.0)
    assert k[0, 2] == pytest.approx(31.5) and k[1, 2] == pytest.approx(23.5)
    np.testing.assert_allclose(k[2], [0, 0, 1])
    with pytest.raises(ConfigError, match="config 'fov_x_deg'"):
        pinhole.intrinsics_from_fov(180.0, 64, 64)
    with pytest.raises(ConfigError, match="config 'fov_x_deg'"):
        pinhole.intrinsics_from_fov(0.0, 64, 64)


def test_fov_edges_at_pixel_borders() -> None:
    # The left border of pixel 0 (u = -0.5) sits at -fov/2.
    k = pinhole.intrinsics_from_fov(60.0, 32, 32)
    x = (-0.5 - k[0, 2]) / k[0, 0]
    assert np.degrees(np.arctan(x)) == pytest.approx(-30.0)


def test_pixel_grid_and_rays() -> None:
    u, v = pinhole.pixel_grid(4, 6)
    assert u.shape == (4, 6) and v.shape == (4, 6)
    assert u[0, 5] == 5 and v[3, 0] == 3
    k = pinhole.intrinsics_from_fov(90.0, 6, 4)
    rays = pinhole.pixel_rays(k, 4, 6)
    assert rays.shape == (4, 6, 3)
    np.testing.assert_allclose(rays[..., 2], 1.0)
    np.testing.assert_allclose(rays[0, 0, :2], [(0 - 2.5) / 3.0, (0 - 1.5) / 3.0])


def test_backproject_project_round_trip() -> None:
    rng = np.random.default_rng(0)
    k = pinhole.intrinsics_from_fov(70.0, 20, 10)
    depth = rng.uniform(0.5, 5.0, size=(10, 20))
    pts = pinhole.backproject(depth, k)
    assert pts.shape == (10, 20, 3)
    np.testing.assert_allclose(pts[..., 2], depth)
    u, v, z = pinhole.project(pts, k)
    ug, vg = pinhole.pixel_grid(10, 20)
    np.testing.assert_allclose(u, ug, atol=1e-9)
    np.testing.assert_allclose(v, vg, atol=1e-9)
    np.testing.assert_allclose(z, depth)


def test_project_behind_camera_is_nan() -> None:
    k = pinhole.intrinsics_from_fov(90.0, 8, 8)
    u, v, z = pinhole.project(np.array([[0.0, 0.0, -1.0], [0.0, 0.0, 2.0]]), k)
    assert np.isnan(u[0]) and np.isnan(v[0]) and z[0] == -1.0
    assert u[1] == pytest.approx(3.5) and v[1] == pytest.approx(3.5)


def test_field_of_view_bounds() -> None:
    k = pinhole.intrinsics_from_fov(0.5, 64, 48)  # narrow, but a field of view
    assert k[0, 0] == pytest.approx(32 / np.tan(np.radians(0.25)))
    for bad in (0.0, 180.0, -10.0):
        with pytest.raises(ConfigError, match=rf"^config 'fov_x_deg': must lie in \(0, 180\), got {bad}$"):
            pinhole.intrinsics_from_fov(bad, 64, 48)
