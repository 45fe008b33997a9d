"""Novel ERP views blended from the captured photos by the map's depth (image-based rendering).

The map's rendered ray depth at the target pose places every target pixel on a surface point X.
Each captured photo that sees X (its own rendered depth along the ray to X agrees within
``depth_tolerance`` of the distance) lends its colour there, weighted by how close its viewing
ray is to the target's (a Gaussian in the angle between them, ``angle_sigma_deg``) and by the
distance of the capture from the target (``1 / (distance + distance_floor_m)``). Where no photo
sees X, or the map has no depth, the Gaussian render fills in with weight ``render_weight``.
With ``exposure``, the photos' colours are first scaled to agree, one gain per photo and colour
channel (:mod:`.blend_exposure`).

Poses are ``world_from_cam`` (4, 4) of the panoramas' optical frames; depths are ray depths,
0 where unknown.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from panoimager_ros.core.errors import InputError
from panoimager_ros.geometry.erp import dir_to_pixel, erp_directions, sample_erp
from panoimager_ros.prior.layout_depth import LayoutRoom, room_from_points
from panoimager_ros.splat.blend_config import PhotoBlendConfig
from panoimager_ros.splat.erp_render import render_panorama

if TYPE_CHECKING:
    from panoimager_ros.splat.model import GaussianModel
    from panoimager_ros.splat.room_floor import FloorSweep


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
    depth: np.ndarray | None = None  # (h, 2h) the map's own ray depth at the pose, where the renderer drew it
    gains: np.ndarray | None = None  # (n, 3) the per-channel gain of each source (output.photo_blend.exposure)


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
                  params: PhotoBlendConfig) -> tuple[np.ndarray, np.ndarray]:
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


@dataclass
class _Sum:
    """The photos' weighted colour sums at one candidate geometry."""

    weight: np.ndarray  # (h, w) sum of weights
    colour: np.ndarray  # (h, w, 3) sum of weight x colour
    square: np.ndarray  # (h, w) sum of weight x |colour|^2
    count: np.ndarray  # (h, w) how many photos lend a pixel a weight

    def spread(self, render: np.ndarray, lone: float) -> np.ndarray:
        """(h, w) weighted variance of the photos' colours; where one photo alone lends a weight, ``lone`` times the
        squared distance of its colour from the map's ``render`` (h, w, 3) instead (one photo agrees with itself);
        inf where none does.
        """
        w = np.maximum(self.weight, 1e-12)
        mean = self.colour / w[..., None]
        alone = lone * np.sum((mean - render) ** 2, -1)
        var = np.where(self.count > 1, self.square / w - np.sum(mean * mean, -1), alone)
        return np.where(self.weight > 0, np.maximum(var, 0.0), np.inf)


def _lent(depth: np.ndarray, world_from_cam: np.ndarray, sources: Sequence[SourcePhoto],
          params: PhotoBlendConfig) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """(weight (h, w), colour (h, w, 3)) each source lends the view's pixels at ray ``depth``, in turn."""
    centre = np.asarray(world_from_cam, np.float64)[:3, 3]
    points = target_points(depth, world_from_cam)
    for src in sources:
        weight, colour = source_weight(points, centre, src, params)
        yield np.where(depth > 0, weight, 0.0), colour


def _sum(lent: Iterable[tuple[np.ndarray, np.ndarray]], shape: tuple[int, ...],
         gains: np.ndarray | None = None) -> _Sum:
    """The weighted sums over ``shape`` (h, w) of what the sources lend, each colour times its ``gains`` (n, 3) row."""
    out = _Sum(np.zeros(shape), np.zeros((*shape, 3)), np.zeros(shape), np.zeros(shape, np.int64))
    for i, (weight, colour) in enumerate(lent):
        colour = colour if gains is None else colour * gains[i]
        out.count += weight > 0
        out.weight += weight
        out.colour += weight[..., None] * colour
        out.square += weight * np.sum(colour * colour, -1)
    return out


def _gained_sums(candidates: Sequence[tuple[np.ndarray, Sequence[SourcePhoto]]], world_from_cam: np.ndarray,
                 params: PhotoBlendConfig) -> tuple[list[_Sum], np.ndarray | None]:
    """Each candidate's sums, the captures' colours first brought to agree (:func:`.blend_exposure.source_gains`,
    found on the first candidate) when ``params.exposure``; and those gains (n, 3), or None.
    """
    from panoimager_ros.splat.blend_exposure import source_gains

    (depth, first), shape = candidates[0], candidates[0][0].shape
    if not params.exposure or len(first) < 2:
        return [_sum(_lent(d, world_from_cam, srcs, params), shape) for d, srcs in candidates], None
    if any(len(srcs) != len(first) for _, srcs in candidates):
        raise InputError("candidates", "expected the same captures, in the same order, in every candidate")
    weights = np.zeros((len(first), *shape))  # (n, h, w): the first candidate's warps, kept for the gains
    colours = np.zeros((len(first), *shape, 3), np.float32)  # (n, h, w, 3)
    for i, (weight, colour) in enumerate(_lent(depth, world_from_cam, first, params)):
        weights[i], colours[i] = weight, colour
    centre = np.asarray(world_from_cam, np.float64)[:3, 3]
    gains = source_gains(weights, colours, np.array([np.linalg.norm(s.world_from_cam[:3, 3] - centre)
                                                     for s in first]), params.distance_floor_m)
    return [_sum(zip(weights, colours), shape, gains),
            *(_sum(_lent(d, world_from_cam, srcs, params), shape, gains) for d, srcs in candidates[1:])], gains


def blend_photos(render_rgb: np.ndarray, render_depth: np.ndarray, world_from_cam: np.ndarray,
                 sources: Sequence[SourcePhoto], params: PhotoBlendConfig | None = None) -> BlendResult:
    """The target view (``render_rgb`` (h, 2h, 3), ``render_depth`` (h, 2h) of the map) blended from ``sources``."""
    return blend_candidates(render_rgb, [(render_depth, sources)], world_from_cam, params)


def blend_candidates(render_rgb: np.ndarray, candidates: Sequence[tuple[np.ndarray, Sequence[SourcePhoto]]],
                     world_from_cam: np.ndarray, params: PhotoBlendConfig | None = None) -> BlendResult:
    """Like :func:`blend_photos` over several candidate geometries, each (target ray depth (h, 2h), the sources
    with their depth in that geometry): each pixel takes the candidate whose photos agree best (the least
    weighted colour variance, box-averaged over ``params.window`` pixels; a photo alone is judged by its
    agreement with ``render_rgb``, :meth:`_Sum.spread`), or a mix of those that agree nearly as well
    (:func:`candidate_shares`, ``params.pick_softness``).
    """
    params = params if params is not None else PhotoBlendConfig()
    rgb = np.asarray(render_rgb, np.float64)
    h = rgb.shape[0]
    if rgb.shape != (h, 2 * h, 3):
        raise InputError("render_rgb", f"expected an (h, 2h, 3) ERP image, got shape {rgb.shape}")
    _check("world_from_cam", world_from_cam, (4, 4))
    if not candidates:
        raise InputError("candidates", "expected at least one candidate geometry")
    sums, gains = _gained_sums([(_check("render_depth", d, (h, 2 * h)), srcs) for d, srcs in candidates],
                               world_from_cam, params)
    shares = np.ones((1, h, 2 * h))
    if len(sums) > 1:
        import cv2

        spreads = np.stack([cv2.blur(np.minimum(s.spread(rgb, params.lone_photo_spread), 1e6),
                                     (params.window, params.window)) for s in sums])
        shares = candidate_shares(spreads, params.pick_softness)
    image, photo_weight = np.zeros_like(rgb), np.zeros((h, 2 * h))
    for share, best in zip(shares, sums):
        total = best.weight + params.render_weight
        image += share[..., None] * (best.colour + rgb * params.render_weight) / total[..., None]
        photo_weight += share * (1.0 - params.render_weight / total)
    return BlendResult(np.clip(image, 0.0, 1.0), photo_weight, gains=gains)


SPREAD_FLOOR = 1e-4  # colour variance of a photo's noise: spreads are judged relative to the least plus this


def candidate_shares(spreads: np.ndarray, softness: float) -> np.ndarray:
    """(k, h, w) each candidate geometry's share of a pixel, from the k candidates' box-averaged colour
    spreads (k, h, w): all to the least (the first on ties) when ``softness`` is 0, else in proportion to
    ``exp(-(spread - least) / (softness (least + SPREAD_FLOOR)))``, so that near-equal candidates mix instead of
    switching from one pixel to the next.
    """
    least = spreads.min(axis=0, keepdims=True)  # (1, h, w)
    if softness <= 0:
        pick = np.argmin(spreads, axis=0)[None]  # (1, h, w); the first minimum
        return np.asarray(np.arange(len(spreads))[:, None, None] == pick, np.float64)
    share = np.exp(-(spreads - least) / (softness * (least + SPREAD_FLOOR)))
    return np.asarray(share / share.sum(axis=0, keepdims=True))


DrawFn = Callable[[np.ndarray, int], tuple[np.ndarray, np.ndarray]]  # (world_from_cam, h) -> (rgb, ray depth)


def gaussian_draw(model: GaussianModel) -> DrawFn:
    """The map's own ERP render (rgb, ray depth) of ``model``, as :class:`PhotoBlendRenderer` draws it."""
    return lambda world_from_cam, height: render_panorama(model, world_from_cam, height)


def seen_points(points: np.ndarray, world_from_cams: Sequence[np.ndarray], depths: Sequence[np.ndarray],
                tolerance: float) -> np.ndarray:
    """(N,) bool: which world ``points`` (N, 3) some capture sees, no further along its ray than ``(1 + tolerance)``
    times its ray depth there (``depths``: one ERP ray depth (h, 2h) per pose, 0 = unknown: sees nothing).
    """
    pts = np.asarray(points, np.float64).reshape(-1, 3)
    seen = np.zeros(len(pts), bool)
    for pose, depth in zip(world_from_cams, depths):
        pose = _check("world_from_cam", pose, (4, 4))
        local = (pts - pose[:3, 3]) @ pose[:3, :3]  # R^T (X - C)
        dist = np.linalg.norm(local, axis=1)
        there = _at(np.asarray(depth, np.float64), local / np.maximum(dist, 1e-9)[:, None], nearest=True)
        seen |= (there > 0) & (dist <= (1.0 + tolerance) * there)
    return seen


def room_of_model(model: GaussianModel, world_from_cams: Sequence[np.ndarray], min_opacity: float = 0.5,
                  seen_tolerance: float = PhotoBlendConfig.room_seen_tolerance, depth_height: int = 256) -> LayoutRoom:
    """The planar room (:func:`~panoimager_ros.prior.layout_depth.room_from_points`) of the model's opaque means
    that a capture sees (:func:`seen_points` against its render's ray depth at ``depth_height``): Gaussians hidden
    behind a surface from every capture would pull the walls and the floor outward.
    """
    keep = model.opacities.detach().cpu().numpy() > min_opacity
    means = model.means.detach().cpu().numpy()[keep]
    depths = [render_panorama(model, pose, depth_height)[1] for pose in world_from_cams]
    return room_from_points(means[seen_points(means, world_from_cams, depths, seen_tolerance)], world_from_cams)


def model_blender(model: GaussianModel, photos: Sequence[tuple[np.ndarray, np.ndarray]],
                  params: PhotoBlendConfig | None = None, ignore: np.ndarray | None = None) -> PhotoBlendRenderer:
    """The :class:`PhotoBlendRenderer` of a fitted ``model`` and its captures (image, world_from_cam), as
    ``panoimager render`` draws them: the model's own render, and its room (:func:`room_of_model`, its floor then
    moved to where the photos agree, :func:`floor_from_photos`, when ``params.floor_sweep`` > 0) when
    ``params.room``; ``ignore``: the captures' directions the fit ignored (``prior.mask``).
    """
    params = params if params is not None else PhotoBlendConfig()
    poses = [pose for _, pose in photos]
    room = room_of_model(model, poses, seen_tolerance=params.room_seen_tolerance) if params.room else None
    if room is not None and params.floor_sweep > 0 and len(photos) >= 2:
        floor_from_photos(room, photos, params, ignore)
    return PhotoBlendRenderer(gaussian_draw(model), photos, params, room, ignore)


def floor_from_photos(room: LayoutRoom, photos: Sequence[tuple[np.ndarray, np.ndarray]],
                      params: PhotoBlendConfig, ignore: np.ndarray | None = None) -> FloorSweep | None:
    """The room's floor moved to where the photos (image, world_from_cam) agree on it (:mod:`.room_floor`),
    in place; the sweep, or None when the room has no floor to start from. ``ignore``: the captures'
    directions the fit ignored (``prior.mask``), left out of the sweep too.
    """
    from panoimager_ros.prior.layout_planes import PlaneSide
    from panoimager_ros.splat.room_floor import swept_floor

    floor = next((p for p in room.planes.planes if p.side is PlaneSide.FLOOR and p.distance), None)
    if floor is None or floor.distance is None:
        return None
    sweep = swept_floor([img for img, _ in photos], [pose for _, pose in photos], room.planes.up,
                        room.planes.centre, floor.distance, params.floor_sweep, params.floor_nadir_deg,
                        params.floor_sweep_height, ignore)
    if sweep.distance is not None:
        floor.distance = sweep.distance
    return sweep


class PhotoBlendRenderer:
    """Renders a map's novel views blended from its captured photos (:func:`blend_candidates`).

    ``draw`` is the map's own render (:func:`gaussian_draw`); its ray depth at each capture is
    drawn once per output height and kept. With a ``room`` (:func:`room_of_model`), each pixel
    takes the room's planes or the map's depth, whichever the photos agree on best.
    """

    def __init__(self, draw: DrawFn, photos: Sequence[tuple[np.ndarray, np.ndarray]],
                 params: PhotoBlendConfig | None = None, room: LayoutRoom | None = None,
                 ignore: np.ndarray | None = None) -> None:
        """``photos``: (image (H, 2H, 3) uint8 or float [0, 1], world_from_cam (4, 4)) of each capture;
        ``ignore``: (h, 2h) bool ERP of any size, True = directions no capture lends its colour from (a tripod,
        a robot body: ``prior.mask``).
        """
        if not photos:
            raise InputError("photos", "expected at least one captured photo to blend")
        if ignore is not None and (np.ndim(ignore) != 2 or np.shape(ignore)[1] != 2 * np.shape(ignore)[0]):
            raise InputError("blend ignore mask", f"expected an (h, 2h) ERP mask, got shape {np.shape(ignore)}")
        self.draw, self.room, self.ignore = draw, room, None if ignore is None else np.asarray(ignore, bool)
        self.params = params if params is not None else PhotoBlendConfig()
        self.photos = [(_as_float(img), _check("photo world_from_cam", pose, (4, 4))) for img, pose in photos]
        self._sources: dict[tuple[int, bool], list[SourcePhoto]] = {}

    def sources(self, height: int, room: bool = False) -> list[SourcePhoto]:
        """The captures at ERP ``height`` with the map's depth (``room``: the room's) seen from each."""
        if (height, room) not in self._sources:
            import cv2

            other = self._sources.get((height, not room))  # the photos at this height, resized once
            out = []
            for k, (img, pose) in enumerate(self.photos):
                sized = other[k].image if other is not None else img if img.shape[0] == height else cv2.resize(
                    img, (2 * height, height), interpolation=cv2.INTER_AREA)
                depth = self.room.ray_depth(pose, height) if room and self.room is not None \
                    else np.asarray(self.draw(pose, height)[1], np.float64)
                if self.ignore is not None:  # no depth there: source_weight lends nothing
                    depth = np.where(cv2.resize(self.ignore.astype(np.uint8), depth.shape[::-1],
                                                interpolation=cv2.INTER_NEAREST) > 0, 0.0, depth)
                out.append(SourcePhoto(sized, depth, pose))
            self._sources[(height, room)] = out
        return self._sources[(height, room)]

    def render(self, world_from_cam: np.ndarray, height: int) -> BlendResult:
        """The blended ERP view (height, 2 height) at ``world_from_cam``."""
        rgb, depth = self.draw(world_from_cam, height)
        candidates = [(np.asarray(depth, np.float64), self.sources(height))]
        if self.params.room and self.room is not None and self.room.has_geometry:
            candidates.insert(0, (self.room.ray_depth(world_from_cam, height), self.sources(height, room=True)))
        out = blend_candidates(rgb, candidates, world_from_cam, self.params)
        out.depth = np.asarray(depth, np.float32)
        return out


def _as_float(image: np.ndarray) -> np.ndarray:
    img = np.asarray(image)
    if img.ndim != 3 or img.shape[2] != 3 or img.shape[1] != 2 * img.shape[0]:
        raise InputError("photo", f"expected an (H, 2H, 3) ERP image, got shape {img.shape}")
    return img.astype(np.float64) / 255.0 if img.dtype == np.uint8 else img.astype(np.float64)
