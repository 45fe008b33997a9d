"""The README's overview picture: input panoramas -> point cloud -> a render at a new viewpoint.

Drawn from a ``panoimager refine`` output folder and the input it was made from::

    python -m panoimager_ros.demo --figure docs/img/overview.png          # refines the bundled sample first
    python -m panoimager_ros.eval.overview_figure OUT --input INPUT -o overview.png

Top row: the panoramas the run selected (matched to ``poses.tum`` by their stamps). Bottom left:
``cloud.ply`` seen from above (the outputs' map frame is z up, so the view looks along −z; the upper
part of the room is cut away so the floor shows), with each panorama's centre. Bottom right: the Gaussians
rendered as an ERP panorama at a pose no panorama was taken from (the centres' mean, turned 45°
from panorama 0).
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from panoimager_ros.core.errors import InputError
from panoimager_ros.geometry.se3 import axis_angle_to_matrix, make_pose

WIDTH = 800  # width of the figure in pixels
THUMB_H = 100  # height of each input thumbnail (width 2x)
MAP_H = 200  # height of the cloud view and of the render (the render is 2x wide)
TITLE_H = 24  # height of a caption band
COLOR_BITS = 5  # bits kept per colour channel: the committed PNG stays under 300 KB
FONT = cv2.FONT_HERSHEY_SIMPLEX
CAMERA_COLOR = (220, 40, 30)  # RGB of the panorama centres in the top view
NOVEL_YAW_DEG = 45.0  # the novel view's yaw from panorama 0


def caption(width: int, text: str) -> np.ndarray:
    """A white band ``TITLE_H`` high with ``text`` in it: (TITLE_H, width, 3) uint8 RGB."""
    band = np.full((TITLE_H, width, 3), 255, np.uint8)
    cv2.putText(band, text, (8, TITLE_H - 8), FONT, 0.5, (20, 20, 20), 1, cv2.LINE_AA)
    return band


def input_row(images: Sequence[np.ndarray]) -> np.ndarray:
    """The input panoramas side by side, each scaled to fit WIDTH / n: (h, WIDTH, 3) uint8."""
    if not images:
        raise InputError("overview inputs", "expected at least one input panorama")
    w = WIDTH // len(images)
    h = min(THUMB_H, w // 2)
    row = np.full((h, WIDTH, 3), 255, np.uint8)
    for i, img in enumerate(images):
        row[:, i * w:i * w + 2 * h] = cv2.resize(img, (2 * h, h), interpolation=cv2.INTER_AREA)
    return row


def top_view(xyz: np.ndarray, rgb: np.ndarray, centres: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """The cloud from above, (h, w, 3) uint8.

    Args:
        xyz: [N, 3] points in the map frame (z up, as every refine output).
        rgb: [N, 3] uint8 colours.
        centres: [P, 3] panorama centres, drawn as numbered dots.
        size: (w, h) of the image.
    """
    if len(xyz) == 0:
        raise InputError("cloud.ply", "expected a non-empty point cloud")
    w, h = size
    z = xyz[:, 2]
    keep = z < np.quantile(z, 0.65)  # cut away the upper 35 % (ceiling, upper walls): the floor shows
    pts, cols = xyz[keep], rgb[keep]
    order = np.argsort(pts[:, 2])  # lowest first, so the higher points are drawn over them
    pts, cols = pts[order], cols[order]
    origin = np.median(pts[:, :2], axis=0)
    axes = room_axes(pts[:, :2] - origin)
    flat = (pts[:, :2] - origin) @ axes.T
    lo, hi = np.quantile(flat, 0.01, axis=0), np.quantile(flat, 0.99, axis=0)
    scale = 0.92 * min(w / max(hi[0] - lo[0], 1e-6), h / max(hi[1] - lo[1], 1e-6))
    mid = (lo + hi) / 2

    def to_px(p: np.ndarray) -> np.ndarray:  # p: [M, 3] -> [M, 2] int pixels, the room's long axis across
        q = (p[:, :2] - origin) @ axes.T - mid
        return np.stack([q[:, 0] * scale + w / 2, h / 2 - q[:, 1] * scale], axis=1).round().astype(int)

    img = np.full((h, w, 3), 255, np.uint8)
    px = to_px(pts)
    inside = (px[:, 0] >= 0) & (px[:, 0] < w - 1) & (px[:, 1] >= 0) & (px[:, 1] < h - 1)
    px, cols = px[inside], cols[inside]
    for du in (0, 1):  # 2x2 dots
        for dv in (0, 1):
            img[px[:, 1] + dv, px[:, 0] + du] = cols
    for i, (u, v) in enumerate(to_px(centres)):
        cv2.circle(img, (int(u), int(v)), 5, CAMERA_COLOR, -1, cv2.LINE_AA)
        cv2.putText(img, str(i), (int(u) + 7, int(v) - 5), FONT, 0.45, CAMERA_COLOR, 1, cv2.LINE_AA)
    return img


def room_axes(ground: np.ndarray) -> np.ndarray:
    """(2, 2) rows = the room's axes in the ground plane: the rotation whose 2-98 % box is smallest.

    Args:
        ground: [M, 2] points on the ground plane (x, y), centred.
    """
    sample = ground[:: max(1, len(ground) // 20000)]
    best, best_area = np.eye(2), np.inf
    for deg in range(90):
        t = np.deg2rad(deg)
        axes = np.array([[np.cos(t), np.sin(t)], [-np.sin(t), np.cos(t)]])
        flat = sample @ axes.T
        extent = np.quantile(flat, 0.98, axis=0) - np.quantile(flat, 0.02, axis=0)
        if extent[0] < extent[1]:  # the long side across the image
            axes, extent = axes[::-1] * np.array([[1.0], [-1.0]]), extent[::-1]
        if extent[0] * extent[1] < best_area:
            best, best_area = axes, float(extent[0] * extent[1])
    return best


def novel_pose(world_from_cams: Sequence[np.ndarray]) -> np.ndarray:
    """world_from_cam (4, 4) at the centres' mean, turned NOVEL_YAW_DEG about the vertical from panorama 0.

    Poses are optical (as ``read_tum`` returns them): the turn is about the camera's own y axis, which is
    the vertical of a level camera.
    """
    centre = np.mean([p[:3, 3] for p in world_from_cams], axis=0)
    yaw = axis_angle_to_matrix(np.array([0.0, np.deg2rad(NOVEL_YAW_DEG), 0.0]))  # optical y: the camera's down
    return make_pose(world_from_cams[0][:3, :3] @ yaw, centre)


def compose(inputs: Sequence[np.ndarray], cloud: np.ndarray, render: np.ndarray, n_points: int) -> np.ndarray:
    """The whole figure (H, WIDTH, 3) uint8 from its three parts."""
    top = [caption(WIDTH, f"{len(inputs)} input panoramas (ERP)"), input_row(inputs)]
    left_w = WIDTH - render.shape[1]
    bottom = np.concatenate([
        np.concatenate([caption(left_w, f"-> cloud.ply from above ({n_points} points)"), cloud], axis=0),
        np.concatenate([caption(render.shape[1], "-> the map rendered at a new viewpoint"), render], axis=0),
    ], axis=1)
    return np.concatenate([*top, bottom], axis=0)


def draw(output: str | Path, input_path: str | Path, figure: str | Path, image_topic: str | None = None) -> Path:
    """Draw the overview of refine output ``output`` (made from ``input_path``) into PNG ``figure``."""
    from panoimager_ros.io.atomic import atomic_write_bytes
    from panoimager_ros.io.inputs import read_frames
    from panoimager_ros.io.tum import read_tum
    from panoimager_ros.splat.erp_render import render_panorama
    from panoimager_ros.splat.export import read_cloud_ply
    from panoimager_ros.splat.model_io import load_model

    out = Path(output)
    stamps, poses = read_tum(out / "poses.tum")
    frames = read_frames(input_path, image_topic)
    chosen = [min(frames, key=lambda f, s=s: abs(f.stamp - s)).image for s in stamps]
    xyz, rgb = read_cloud_ply(out / "cloud.ply")
    centres = np.array([p[:3, 3] for p in poses])
    render_w = 2 * MAP_H
    cloud = top_view(xyz, rgb, centres, (WIDTH - render_w, MAP_H))
    image, _depth = render_panorama(load_model(out / "gaussians.ply"), novel_pose(poses), MAP_H)
    render = (np.clip(image, 0.0, 1.0) * 255 + 0.5).astype(np.uint8)
    return atomic_write_bytes(figure, encode_png(compose(chosen, cloud, render, len(xyz))))


def encode_png(rgb: np.ndarray) -> bytes:
    """(H, W, 3) uint8 RGB as the bytes of a small PNG: COLOR_BITS bits a channel, compression 9."""
    drop = 8 - COLOR_BITS
    quantised = ((rgb >> drop) << drop) + (1 << drop >> 1)  # the middle of each kept level
    ok, buf = cv2.imencode(".png", cv2.cvtColor(quantised.astype(np.uint8), cv2.COLOR_RGB2BGR),
                           [cv2.IMWRITE_PNG_COMPRESSION, 9])
    if not ok:
        raise InputError("overview figure", "could not encode the image as PNG")
    return buf.tobytes()


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m panoimager_ros.eval.overview_figure OUT --input INPUT -o PNG``."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("output", help="a `panoimager refine` output folder")
    parser.add_argument("--input", required=True, help="the bag or image folder it was refined from")
    parser.add_argument("--image-topic", default=None, help="the bag's image topic (default: the only one)")
    parser.add_argument("-o", "--figure", required=True, help="the PNG to write")
    args = parser.parse_args(argv)
    print(f"wrote {draw(args.output, args.input, args.figure, args.image_topic)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
