"""Tests of the cv2 plotting helpers of the benchmark (eval/plots.py)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from panoimager_ros.core.errors import InputError
from panoimager_ros.eval import plots
from panoimager_ros.io.atomic import atomic_write_png


def test_nice_ticks_known_values() -> None:
    np.testing.assert_allclose(plots.nice_ticks(0.0, 1.0, 5), [0.0, 0.25, 0.5, 0.75, 1.0])
    np.testing.assert_allclose(plots.nice_ticks(0.0, 10.0, 6), [0, 2, 4, 6, 8, 10])
    ticks = plots.nice_ticks(-0.3, 0.3, 5)
    zero = ticks[np.isclose(ticks, 0.0)]
    assert zero.size == 1 and not np.signbit(zero[0])  # no "-0" label
    with pytest.raises(InputError, match="^tick range:"):
        plots.nice_ticks(1.0, 1.0)


def test_axes_corners_map_to_plot_box() -> None:
    ax = plots.Axes(plots.blank_canvas(200, 300), (0.0, 10.0), (0.0, 5.0), margin=(50, 20, 20, 40))
    left, top, right, bottom = ax.box
    assert (left, top, right, bottom) == (50, 20, 279, 159)
    c, r = ax.to_pixel(0.0, 0.0)
    assert (float(c), float(r)) == (left, bottom)  # y grows upwards on screen
    c, r = ax.to_pixel(10.0, 5.0)
    assert (float(c), float(r)) == (right, top)
    c, r = ax.to_pixel(5.0, 2.5)
    assert float(c) == pytest.approx((left + right) / 2) and float(r) == pytest.approx((top + bottom) / 2)


def test_point_lands_on_known_pixel() -> None:
    canvas = plots.blank_canvas(200, 300)
    ax = plots.Axes(canvas, (0.0, 10.0), (0.0, 5.0), margin=(50, 20, 20, 40))
    color = (10, 200, 30)
    ax.points([2.0], [4.0], color, radius=1)
    c, r = ax.to_pixel(2.0, 4.0)
    col, row = int(round(float(c))), int(round(float(r)))
    assert tuple(canvas[row, col]) == color
    assert tuple(canvas[row, col + 5]) == (255, 255, 255)  # nothing drawn beside it
    ys, xs = np.nonzero(np.all(canvas == color, axis=-1))
    assert abs(xs.mean() - col) < 0.5 and abs(ys.mean() - row) < 0.5


def test_line_and_legend() -> None:
    canvas = plots.blank_canvas(121, 200)  # box rows 10..110: y = 0.5 is row 60 exactly
    ax = plots.Axes(canvas, (0.0, 1.0), (0.0, 1.0), margin=(10, 10, 10, 10))
    color = (0, 0, 250)
    ax.line([0.0, 1.0], [0.5, 0.5], color, thickness=1, label="mid")
    _, r = ax.to_pixel(0.5, 0.5)
    row = canvas[int(round(float(r)))]
    assert np.all(row[30:170] == color)  # a horizontal line across the box
    ax.draw_legend()
    assert ax.legend == [("mid", color)]
    with pytest.raises(InputError, match="^axes:"):
        plots.Axes(plots.blank_canvas(50, 50), (1.0, 0.0), (0.0, 1.0))


def test_trajectory_plot_draws_both_trajectories(tmp_path) -> None:
    gt = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]])
    est = gt + np.array([0.3, -0.2])
    img = plots.trajectory_plot(est, gt, held_out_xy=np.array([[0.5, 0.5]]), title="t", size=240)
    assert img.shape == (240, 240, 3) and img.dtype == np.uint8
    for color in (plots.GT_COLOR, plots.EST_COLOR, plots.HELD_COLOR):
        assert np.all(img == color, axis=-1).sum() > 5
    path = atomic_write_png(tmp_path / "traj.png", img)
    back = cv2.cvtColor(cv2.imread(str(path)), cv2.COLOR_BGR2RGB)
    np.testing.assert_array_equal(back, img)
    with pytest.raises(InputError, match="^est_xy/gt_xy:"):
        plots.trajectory_plot(est[:2], gt)


def test_heat_map_range_and_mask() -> None:
    v = np.array([[0.0, 1.0], [2.0, 0.5]])
    hm = plots.heat_map(v, vmax=1.0, valid=np.array([[True, True], [True, False]]))
    assert hm.shape == (2, 2, 3) and hm.dtype == np.uint8
    assert hm[0, 0].sum() < 30  # inferno starts near black
    np.testing.assert_array_equal(hm[1, 0], hm[0, 1])  # clipped at vmax
    assert hm[0, 1].sum() > 400  # and ends near white-yellow
    assert hm[1, 1].sum() == 0  # invalid pixels are black


def test_error_map_panel_identical_images_show_no_error() -> None:
    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, (16, 24, 3), dtype=np.uint8)
    panel = plots.error_map_panel(img, img.astype(np.float32) / 255.0)
    up = -(-plots.MIN_TILE_WIDTH // 24)
    assert panel.shape[0] == 16 * up + 18 and panel.shape[1] == 3 * (24 * up + 4)
    third = panel[18:, 2 * (24 * up + 4) + 2:3 * (24 * up + 4) - 2]
    assert third.reshape(-1, 3).max(0).sum() < 30  # zero error everywhere
    worse = plots.error_map_panel(img, 255 - img)
    assert worse[18:, 2 * (24 * up + 4) + 2:].mean() > third.mean()
    with pytest.raises(InputError, match="^gt/render:"):
        plots.error_map_panel(img, img[:8])


def test_depth_error_panel_shape_and_errors() -> None:
    gt = np.full((10, 10), 2.0)
    panel = plots.depth_error_panel(gt, gt * 1.25)
    assert panel.ndim == 3 and panel.dtype == np.uint8
    with pytest.raises(InputError, match="^gt_depth/pred_depth:"):
        plots.depth_error_panel(gt, gt[:5])
