"""The README's overview picture: its parts, from synthetic points and images (no pipeline run)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from panoimager_ros.core.errors import InputError
from panoimager_ros.eval import overview_figure as of
from panoimager_ros.geometry.se3 import axis_angle_to_matrix, make_pose, rotation_angle_deg


def _rect_outline(width: float, depth: float, yaw_deg: float, n: int = 4000) -> np.ndarray:
    """[n, 2] points on the outline of a width x depth rectangle turned by yaw_deg, centred."""
    rng = np.random.default_rng(0)
    t = rng.uniform(0, 2 * (width + depth), n)
    x = np.where(t < width, t, np.where(t < width + depth, width, np.where(t < 2 * width + depth,
                 2 * width + depth - t, 0.0)))
    z = np.where(t < width, 0.0, np.where(t < width + depth, t - width, np.where(t < 2 * width + depth,
                 depth, 2 * (width + depth) - t)))
    pts = np.stack([x - width / 2, z - depth / 2], axis=1)
    a = np.deg2rad(yaw_deg)
    rot = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    return pts @ rot.T


@pytest.mark.parametrize("yaw", [0.0, 17.0, 63.0])
def test_room_axes_align_a_turned_rectangle(yaw) -> None:
    axes = of.room_axes(_rect_outline(6.0, 3.0, yaw))
    assert np.allclose(axes @ axes.T, np.eye(2), atol=1e-9) and np.linalg.det(axes) > 0  # a rotation, no mirror
    long_axis = np.array([np.cos(np.deg2rad(yaw)), np.sin(np.deg2rad(yaw))])
    assert abs(abs(axes[0] @ long_axis) - 1.0) < 1e-3  # the long side runs across the image


def test_top_view_draws_the_cloud_and_the_centres() -> None:
    ground = _rect_outline(6.0, 3.0, 30.0)
    xyz = np.stack([ground[:, 0], ground[:, 1], np.full(len(ground), -1.2)], axis=1)  # z up: a floor at -1.2
    ceiling = xyz.copy()
    ceiling[:, 2] = 1.4
    rgb = np.tile(np.array([[0, 0, 255]], np.uint8), (2 * len(xyz), 1))
    rgb[len(xyz):] = (0, 255, 0)  # the ceiling green: it must be cut away
    img = of.top_view(np.concatenate([xyz, ceiling]), rgb, np.zeros((2, 3)), (300, 200))
    assert img.shape == (200, 300, 3) and img.dtype == np.uint8
    blue = (img[..., 2] == 255) & (img[..., 0] == 0) & (img[..., 1] == 0)
    green = (img[..., 1] == 255) & (img[..., 0] == 0)
    assert blue.sum() > 500 and green.sum() == 0
    ys, xs = np.nonzero(blue)
    assert xs.max() - xs.min() > 1.5 * (ys.max() - ys.min())  # the 6 m side across, the 3 m side down
    assert (np.abs(img.astype(int) - of.CAMERA_COLOR).sum(axis=2) == 0).sum() > 20  # the centres' dots


def test_top_view_refuses_an_empty_cloud() -> None:
    with pytest.raises(InputError, match="non-empty point cloud"):
        of.top_view(np.zeros((0, 3)), np.zeros((0, 3), np.uint8), np.zeros((1, 3)), (100, 50))


def test_novel_pose_is_the_mean_centre_turned_about_the_vertical() -> None:
    first = make_pose(axis_angle_to_matrix(np.array([0.0, 0.3, 0.0])), np.array([1.0, 0.0, 0.0]))
    second = make_pose(np.eye(3), np.array([-1.0, 0.2, 2.0]))
    pose = of.novel_pose([first, second])
    assert np.allclose(pose[:3, 3], [0.0, 0.1, 1.0])
    rel = first[:3, :3].T @ pose[:3, :3]
    assert rotation_angle_deg(rel) == pytest.approx(of.NOVEL_YAW_DEG)
    assert np.allclose(rel @ np.array([0.0, 1.0, 0.0]), [0.0, 1.0, 0.0])  # about the vertical (y)


def test_compose_and_encode_give_a_small_png_of_the_figure() -> None:
    rng = np.random.default_rng(1)
    inputs = [rng.integers(0, 256, (64, 128, 3), dtype=np.uint8) for _ in range(4)]
    render = rng.integers(0, 256, (of.MAP_H, 2 * of.MAP_H, 3), dtype=np.uint8)
    cloud = np.full((of.MAP_H, of.WIDTH - 2 * of.MAP_H, 3), 255, np.uint8)
    fig = of.compose(inputs, cloud, render, 123)
    assert fig.shape == (2 * of.TITLE_H + of.THUMB_H + of.MAP_H, of.WIDTH, 3)
    decoded = cv2.cvtColor(cv2.imdecode(np.frombuffer(of.encode_png(fig), np.uint8), cv2.IMREAD_COLOR),
                           cv2.COLOR_BGR2RGB)
    assert decoded.shape == fig.shape
    step = 1 << (8 - of.COLOR_BITS)
    assert np.abs(decoded.astype(int) - fig.astype(int)).max() <= step // 2  # only the quantisation moved it


def test_input_row_refuses_no_inputs() -> None:
    with pytest.raises(InputError, match="at least one input panorama"):
        of.input_row([])


def test_draw_makes_the_figure_from_an_output_folder(tmp_path) -> None:
    """draw() end to end on a tiny refine-like output: poses.tum, cloud.ply, gaussians.ply and 4 inputs."""
    from panoimager_ros.io.tum import write_tum
    from panoimager_ros.splat.export import write_cloud_ply, write_gaussians_ply

    rng = np.random.default_rng(2)
    inputs = tmp_path / "in"
    inputs.mkdir()
    colours = [(200, 30, 30), (30, 200, 30), (30, 30, 200), (200, 200, 30)]
    for i, c in enumerate(colours):  # folder frames are stamped by their index
        cv2.imwrite(str(inputs / f"p{i}.png"), np.full((64, 128, 3), c[::-1], np.uint8))
    out = tmp_path / "out"
    out.mkdir()
    poses = [make_pose(axis_angle_to_matrix(np.array([0.0, 0.5 * i, 0.0])), np.array([0.1 * i, 0.0, 0.0]))
             for i in range(3)]
    write_tum(out / "poses.tum", [0.0, 2.0, 3.0], poses)  # panoramas 0, 2 and 3 selected
    pts = rng.uniform(-2.0, 2.0, (600, 3))
    write_cloud_ply(out / "cloud.ply", pts, rng.integers(0, 256, (600, 3), dtype=np.uint8))
    n = 200
    write_gaussians_ply(out / "gaussians.ply", pts[:n], np.tile([1.0, 0.0, 0.0, 0.0], (n, 1)),
                        np.full((n, 3), np.log(0.3)), np.full(n, 3.0), rng.uniform(0.1, 0.9, (n, 3)))
    figure = of.draw(out, inputs, tmp_path / "fig.png")
    img = cv2.cvtColor(cv2.imread(str(figure)), cv2.COLOR_BGR2RGB)
    thumb_h = min(of.THUMB_H, of.WIDTH // 3 // 2)  # 3 thumbnails across
    assert img.shape == (2 * of.TITLE_H + thumb_h + of.MAP_H, of.WIDTH, 3)
    row = img[of.TITLE_H:of.TITLE_H + 10]  # the top row shows the selected inputs in order: 0, 2, 3
    thumb_w = of.WIDTH // 3
    for k, c in enumerate((colours[0], colours[2], colours[3])):
        assert np.abs(row[:, k * thumb_w + 5].astype(int) - c).max() <= 8, (k, c)
    render = img[-of.MAP_H:, -2 * of.MAP_H:]
    assert render.std() > 1.0  # the Gaussians were rendered, not a blank panel
