"""Novel ERP views blended from the captured photos by the map's depth (image-based rendering).

The map's rendered ray depth at the target pose places every target pixel on a surface point X.
Each captured photo that sees X (its own rendered depth along the ray to X agrees within
``depth_tolerance`` of the distance) lends its colour there, weighted by how close its viewing
ray is to the target's (a Gaussian in the angle between them, ``angle_sigma_deg``) and by the
distance of the capture from the target (``1 / (distance + distance_floor_m)``). Where no photo
sees X, or the map has no depth, the Gaussian render fills in with weight ``render_weight``.

Poses are ``world_from_cam`` (4, 4) of the panoramas' optical frames; depths are ray depths,
0 where unknown.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from panoimager_ros.core.errors import ConfigError, InputError
from panoimager_ros.geometry.erp import dir_to_pixel, erp_directions, sample_erp
from panoimager_ros.splat.erp_render import render_panorama

if TYPE_CHECKING:
    from panoimager_ros.splat.model import GaussianModel


@dataclass(frozen=True)
class BlendParams:
    """How the photos are weighted (see the module docstring)."""

    depth_tolerance: float = 0.3  # relative depth agreement for a photo to see a point
    angle_sigma_deg: float = 20.0  # Gaussian width of the angle between the target's and the photo's rays
    distance_floor_m: float = 0.1  # map units added to the capture distance before it is inverted
    render_weight: float = 1e-9  # weight of the Gaussian render (wins only where no photo sees)

    def check(self) -> None:
        """Raise ConfigError on a value out of range."""
        for name in ("depth_tolerance", "angle_sigma_deg", "distance_floor_m", "render_weight"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ConfigError(f"photo_blend.{name}", f"must be a finite number > 0, got {value}")


@dataclass
class SourcePhoto:
    """One captured panorama: its colours, the map's ray depth seen from it, its pose."""

    image: np.ndarray  # (h, 2h, 3) float [0, 1]
    depth: np.ndarray  # (h', 2h') ray depth (0 = unknown), any ERP size
    world_from_cam: np.ndarray  # (4, 4)


@dataclass
class BlendResult:
    """The blended view and how much of it came from photos."""

    image: np.ndarray  # (h, 2h, 3) float [0, 1]
    photo_weight: np.ndarray  # (h, 2h) sum of the photos' weights over the sum of all weights, in [0, 1]


def _check(name: str, arr: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    a = np.asarray(arr, np.float64)
    if a.shape != shape:
        raise InputError(name, f"expected shape {shape}, got {a.shape}")
    return a


def target_points(depth: np.ndarray, world_from_cam: np.ndarray) -> np.ndarray:
    """(h, w, 3) world points of the ERP ray depth ``depth`` (h, w) at ``world_from_cam``."""
    pose = _check("world_from_cam", world_from_cam, (4, 4))
    rays = erp_directions(*depth.shape) * np.asarray(depth, np.float64)[..., None]
    return np.asarray(rays @ pose[:3, :3].T + pose[:3, 3])


def _at(image: np.ndarray, dirs: np.ndarray, nearest: bool) -> np.ndarray:
    """The ERP ``image`` (any size) along the unit directions ``dirs`` (..., 3): bilinear or nearest pixel."""
    h, w = image.shape[:2]
    u, v = dir_to_pixel(dirs, w, h)
    if not nearest:
        return sample_erp(np.asarray(image, np.float64), u, v)
    cols = np.mod(np.floor(u + 0.5).astype(np.int64), w)
    rows = np.clip(np.floor(v + 0.5).astype(np.int64), 0, h - 1)
    return np.asarray(image[rows, cols], np.float64)


def source_weight(points: np.ndarray, target_centre: np.ndarray, src: SourcePhoto,
                  params: BlendParams) -> tuple[np.ndarray, np.ndarray]:
    """(weight (h, w), colour (h, w, 3)) the photo ``src`` lends the world ``points`` (h, w, 3)."""
    pose = _check("source world_from_cam", src.world_from_cam, (4, 4))
    local = (points - pose[:3, 3]) @ pose[:3, :3]  # R^T (X - C)
    dist = np.linalg.norm(local, axis=-1)
    safe = np.maximum(dist, 1e-9)
    dirs = local / safe[..., None]
    seen = _at(np.asarray(src.depth), dirs, nearest=True)
    visible = (seen > 0) & (np.abs(seen - dist) <= params.depth_tolerance * dist)
    to_t = points - target_centre
    cos = np.sum(to_t * (points - pose[:3, 3]), -1) / np.maximum(np.linalg.norm(to_t, axis=-1) * safe, 1e-12)
    angle = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    baseline = float(np.linalg.norm(pose[:3, 3] - target_centre))
    weight = np.exp(-0.5 * (angle / params.angle_sigma_deg) ** 2) / (baseline + params.distance_floor_m)
    return np.where(visible, weight, 0.0), _at(np.asarray(src.image), dirs, nearest=False)


def blend_photos(render_rgb: np.ndarray, render_depth: np.ndarray, world_from_cam: np.ndarray,
                 sources: Sequence[SourcePhoto], params: BlendParams = BlendParams()) -> BlendResult:
    """The target view (``render_rgb`` (h, 2h, 3), ``render_depth`` (h, 2h) of the map) blended from ``sources``."""
    params.check()
    rgb = np.asarray(render_rgb, np.float64)
    h = rgb.shape[0]
    if rgb.shape != (h, 2 * h, 3):
        raise InputError("render_rgb", f"expected an (h, 2h, 3) ERP image, got shape {rgb.shape}")
    depth = _check("render_depth", render_depth, (h, 2 * h))
    centre = _check("world_from_cam", world_from_cam, (4, 4))[:3, 3]
    points = target_points(depth, world_from_cam)
    has_depth = depth > 0
    total_w = np.full((h, 2 * h), params.render_weight)
    acc = rgb * params.render_weight
    for src in sources:
        weight, colour = source_weight(points, centre, src, params)
        weight = np.where(has_depth, weight, 0.0)
        total_w += weight
        acc += weight[..., None] * colour
    return BlendResult(np.clip(acc / total_w[..., None], 0.0, 1.0), 1.0 - params.render_weight / total_w)


DrawFn = Callable[[np.ndarray, int], tuple[np.ndarray, np.ndarray]]  # (world_from_cam, h) -> (rgb, ray depth)


def gaussian_draw(model: GaussianModel) -> DrawFn:
    """The map's own ERP render (rgb, ray depth) of ``model``, as :class:`PhotoBlendRenderer` draws it."""
    return lambda world_from_cam, height: render_panorama(model, world_from_cam, height)


class PhotoBlendRenderer:
    """Renders a map's novel views blended from its captured photos (:func:`blend_photos`).

    ``draw`` is the map's own render (:func:`gaussian_draw`); its ray depth at each capture is
    drawn once per output height and kept.
    """

    def __init__(self, draw: DrawFn, photos: Sequence[tuple[np.ndarray, np.ndarray]],
                 params: BlendParams = BlendParams()) -> None:
        """``photos``: (image (H, 2H, 3) uint8 or float [0, 1], world_from_cam (4, 4)) of each capture."""
        params.check()
        if not photos:
            raise InputError("photos", "expected at least one captured photo to blend")
        self.draw, self.params = draw, params
        self.photos = [(_as_float(img), _check("photo world_from_cam", pose, (4, 4))) for img, pose in photos]
        self._sources: dict[int, list[SourcePhoto]] = {}

    def sources(self, height: int) -> list[SourcePhoto]:
        """The captures at ERP ``height`` with the map's depth seen from each."""
        if height not in self._sources:
            import cv2

            out = []
            for img, pose in self.photos:
                sized = img if img.shape[0] == height else cv2.resize(img, (2 * height, height),
                                                                       interpolation=cv2.INTER_AREA)
                out.append(SourcePhoto(sized, np.asarray(self.draw(pose, height)[1], np.float64), pose))
            self._sources[height] = out
        return self._sources[height]

    def render(self, world_from_cam: np.ndarray, height: int) -> BlendResult:
        """The blended ERP view (height, 2 height) at ``world_from_cam``."""
        rgb, depth = self.draw(world_from_cam, height)
        return blend_photos(rgb, depth, world_from_cam, self.sources(height), self.params)


def _as_float(image: np.ndarray) -> np.ndarray:
    img = np.asarray(image)
    if img.ndim != 3 or img.shape[2] != 3 or img.shape[1] != 2 * img.shape[0]:
        raise InputError("photo", f"expected an (H, 2H, 3) ERP image, got shape {img.shape}")
    return img.astype(np.float64) / 255.0 if img.dtype == np.uint8 else img.astype(np.float64)
