"""Procedural ground-truth room: axis-aligned boxes, analytic ray casting, exact RGB + depth.

World frame: REP-103-like, z up (x forward, y left), metres. The room is a shell
box seen from inside plus a few furniture boxes; every face carries a
deterministic procedural texture (:mod:`panoimager_ros.synthetic.textures`) hashed
from the face and the seed.

Cameras are given by ``world_from_cam`` (4, 4) of the OpenCV optical frame
(x right, y down, z forward). ERP images follow :mod:`panoimager_ros.geometry.erp`
exactly and ERP depth is ray depth; pinhole depth is z-depth.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from panoimager_ros.core.errors import InputError
from panoimager_ros.core.odometry import OdometryTrack
from panoimager_ros.core.types import Panorama
from panoimager_ros.synthetic.render import Tracer, erp_render, pinhole_render
from panoimager_ros.synthetic.textures import surface_texture
from panoimager_ros.synthetic.trajectories import (
    CAMERA_HEIGHT,
    TrajectoryKind,
    held_out_poses,
    level_pose,
    make_trajectory,
)

__all__ = [
    "outdoor_scene", "sky_color", "SKY_SURFACE",
    "Box", "Room", "RayHits", "SceneCapture", "TrajectoryKind", "default_room", "cast_rays",
    "room_tracer", "scene_tracer", "render_scene_erp", "render_scene_pinhole", "render_erp", "render_pinhole",
           "make_trajectory", "held_out_poses",
    "level_pose", "make_capture", "CAMERA_HEIGHT", "STAMP_START", "STAMP_STEP", "FRAME_ID",
]

STAMP_START = 1_700_000_000.0  # seconds, stamp of the first panorama of a capture
STAMP_STEP = 0.5  # seconds between panoramas of a capture
FRAME_ID = "pano_camera_optical"  # optical frame id of the capture camera


@dataclass(frozen=True)
class Box:
    """Axis-aligned box ``[lo, hi]`` in world coordinates (metres)."""

    lo: tuple[float, float, float]  # min corner (x, y, z)
    hi: tuple[float, float, float]  # max corner (x, y, z)

    def clearance(self, point: np.ndarray) -> float:
        """Euclidean distance from a point (3,) outside the box to the box (<= 0 inside)."""
        lo, hi = np.asarray(self.lo), np.asarray(self.hi)
        out = np.maximum(np.maximum(lo - point, point - hi), 0.0)
        inside = np.min(np.minimum(point - lo, hi - point))
        return float(np.linalg.norm(out)) if np.any(out > 0) else -float(inside)

    def clearances(self, points: np.ndarray) -> np.ndarray:  # points (N, 3) -> (N,)
        """:meth:`clearance` of many points at once."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        lo, hi = np.asarray(self.lo), np.asarray(self.hi)
        out = np.maximum(np.maximum(lo - p, p - hi), 0.0)
        inside = np.min(np.minimum(p - lo, hi - p), axis=1)
        return np.where(np.any(out > 0, axis=1), np.linalg.norm(out, axis=1), -inside)


@dataclass(frozen=True)
class Room:
    """A shell seen from inside plus furniture boxes; textures depend on ``seed``."""

    shell: Box  # the room itself, rays hit its inner faces
    furniture: tuple[Box, ...]  # solid boxes inside the shell
    seed: int = 0  # texture seed
    sky: bool = False  # True: the shell has no ceiling; rays leaving through its top see the sky (depth inf)

    def clearance(self, point: np.ndarray) -> float:
        """Distance from a point (3,) to the nearest wall or furniture (negative if not free)."""
        p = np.asarray(point, dtype=np.float64)
        lo, hi = np.asarray(self.shell.lo), np.asarray(self.shell.hi)
        d_shell = float(np.min(np.minimum(p - lo, hi - p)))
        return min([d_shell] + [b.clearance(p) for b in self.furniture])

    def clearances(self, points: np.ndarray) -> np.ndarray:  # points (N, 3) -> (N,)
        """:meth:`clearance` of many points at once; ``abs`` of it is the distance to the nearest surface."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        lo, hi = np.asarray(self.shell.lo), np.asarray(self.shell.hi)
        d = np.min(np.minimum(p - lo, hi - p), axis=1)
        for b in self.furniture:
            d = np.minimum(d, b.clearances(p))
        return d


def default_room(seed: int = 0) -> Room:
    """A 6 x 5 x 2.8 m room with six furniture boxes near the walls (the centre is free)."""
    furniture = (
        Box((2.35, -1.5, 0.0), (3.0, 0.3, 1.9)),  # cabinet on the +x wall
        Box((-0.6, 1.45, 0.0), (0.8, 2.2, 0.75)),  # table on the +y side
        Box((-2.2, -2.5, 0.0), (-0.4, -2.1, 2.2)),  # bookshelf on the -y wall
        Box((-2.3, 0.8, 0.0), (-1.8, 1.3, 2.8)),  # pillar, floor to ceiling
        Box((-3.0, -1.6, 0.0), (-2.25, 0.2, 0.8)),  # low sofa block on the -x wall
        Box((1.3, -2.2, 0.0), (1.9, -1.5, 0.5)),  # crate
    )
    return Room(shell=Box((-3.0, -2.5, 0.0), (3.0, 2.5, 2.8)), furniture=furniture, seed=seed)


def outdoor_scene(seed: int = 0) -> Room:
    """An open 24 x 18 m yard under the sky: walls 3.5 m high ("buildings"), a few blocks (cars, sheds).

    From a camera at CAMERA_HEIGHT near the centre the sky fills most of the upper hemisphere.
    """
    blocks = (
        Box((4.0, -2.5, 0.0), (8.5, -0.7, 1.5)),  # a van
        Box((-6.0, 3.0, 0.0), (-3.0, 6.0, 2.6)),  # a shed
        Box((-2.0, -6.5, 0.0), (2.5, -4.8, 1.2)),  # a car
        Box((6.0, 4.0, 0.0), (7.0, 5.0, 3.0)),  # a kiosk
    )
    return Room(shell=Box((-12.0, -9.0, 0.0), (12.0, 9.0, 3.5)), furniture=blocks, seed=seed, sky=True)


SKY_SURFACE = 5  # surface id of the shell's +z face (2 * axis 2 + side 1): the sky of an open Room


def sky_color(dirs: np.ndarray) -> np.ndarray:  # dirs (N, 3) unit world -> (N, 3) float32 RGB in [0, 1]
    """Sky radiance by direction only (it lies at infinity): a blue gradient with soft clouds."""
    d = np.asarray(dirs, dtype=np.float64)
    elev = np.clip(d[:, 2], 0.0, 1.0)[:, None]
    base = (1.0 - elev) * np.array([0.78, 0.85, 0.93]) + elev * np.array([0.25, 0.45, 0.85])
    cloud = (np.sin(7.0 * d[:, 0] + 2.0 * np.sin(5.0 * d[:, 1])) * np.sin(6.0 * d[:, 1] + 3.0 * d[:, 2])
             + 0.5 * np.sin(17.0 * d[:, 0] - 13.0 * d[:, 1] + 5.0 * d[:, 2]))
    cover = np.clip(cloud - 0.3, 0.0, 1.0)[:, None]
    return np.clip(base * (1.0 - cover) + 0.95 * cover, 0.0, 1.0).astype(np.float32)


@dataclass
class RayHits:
    """First hits of N rays."""

    t: np.ndarray  # (N,) float64 ray depth (inf where nothing was hit)
    surface: np.ndarray  # (N,) int64 surface id: 6 * box + 2 * axis + side (box 0 = shell)
    axis: np.ndarray  # (N,) int64 axis of the face normal (0 x, 1 y, 2 z)
    point: np.ndarray  # (N, 3) float64 world hit points


def _safe_dirs(dirs: np.ndarray) -> np.ndarray:
    return np.where(np.abs(dirs) < 1e-12, 1e-12, dirs)


def cast_rays(room: Room, origin: np.ndarray, dirs: np.ndarray) -> RayHits:
    """Slab-method first hit of rays from one origin (3,) along unit dirs (N, 3), world frame."""
    o = np.asarray(origin, dtype=np.float64).reshape(3)
    if room.clearance(o) <= 0.0:
        raise InputError("camera centre", f"expected a point in the room's free space, got {o.tolist()}")
    d = _safe_dirs(np.asarray(dirs, dtype=np.float64))
    inv = 1.0 / d
    lo, hi = np.asarray(room.shell.lo), np.asarray(room.shell.hi)
    t_exit = np.where(d > 0, (hi - o) * inv, (lo - o) * inv)  # (N, 3)
    axis = np.argmin(t_exit, axis=1)
    t = np.take_along_axis(t_exit, axis[:, None], axis=1)[:, 0]
    side = (np.take_along_axis(d, axis[:, None], axis=1)[:, 0] > 0).astype(np.int64)
    surface = 2 * axis + side
    for bi, box in enumerate(room.furniture, start=1):
        cand = _sphere_candidates(box, o, dirs)  # cheap bounding-sphere cull first
        if cand.size == 0:
            continue
        blo, bhi = np.asarray(box.lo), np.asarray(box.hi)
        t_a, t_b = (blo - o) * inv[cand], (bhi - o) * inv[cand]
        t_near_ax = np.minimum(t_a, t_b)
        t_near = t_near_ax.max(axis=1)
        t_far = np.maximum(t_a, t_b).min(axis=1)
        hit = (t_near <= t_far) & (t_near > 1e-9) & (t_near < t[cand])
        if not np.any(hit):
            continue
        idx = cand[hit]
        ax = np.argmax(t_near_ax[hit], axis=1)
        d_ax = np.take_along_axis(d[idx], ax[:, None], axis=1)[:, 0]
        t[idx] = t_near[hit]
        axis[idx] = ax
        surface[idx] = 6 * bi + 2 * ax + (d_ax < 0).astype(np.int64)
    return RayHits(t=t, surface=surface, axis=axis, point=o + t[:, None] * dirs)


def _sphere_candidates(box: Box, origin: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """Indices of unit rays that pass within the bounding sphere of a box (a superset of its hits)."""
    lo, hi = np.asarray(box.lo), np.asarray(box.hi)
    rel = 0.5 * (lo + hi) - origin
    r2 = float(np.sum((0.5 * (hi - lo)) ** 2)) * (1.0 + 1e-9) + 1e-12
    proj = dirs @ rel
    perp2 = float(rel @ rel) - proj * proj
    return np.nonzero((perp2 <= r2) & (proj > -np.sqrt(r2)))[0]


_UV_AXES = np.array([[1, 2], [0, 2], [0, 1]])  # surface coordinates per normal axis


def shade_hits(room: Room, hits: RayHits, dirs: np.ndarray, pixel_angle: np.ndarray) -> np.ndarray:
    """RGB (N, 3) float32 in [0, 1] of ray hits; ``pixel_angle`` (N,) is each ray's pixel size in rad."""
    uv_idx = _UV_AXES[hits.axis]  # (N, 2)
    uv = np.take_along_axis(hits.point, uv_idx, axis=1)
    cos_inc = np.abs(np.take_along_axis(dirs, hits.axis[:, None], axis=1)[:, 0])
    footprint = hits.t * pixel_angle / np.maximum(cos_inc, 0.2)
    return surface_texture(hits.surface, uv, footprint, seed=room.seed)


def room_tracer(room: Room) -> Tracer:
    """Tracer (see :mod:`panoimager_ros.synthetic.render`) of a room."""

    def trace(origin: np.ndarray, dirs: np.ndarray, pixel_angle: np.ndarray,
              shade: bool) -> tuple[np.ndarray, np.ndarray | None]:
        hits = cast_rays(room, origin, dirs)
        rgb = shade_hits(room, hits, dirs, pixel_angle) if shade else None
        if room.sky:
            sky = hits.surface == SKY_SURFACE
            hits.t[sky] = np.inf
            if rgb is not None:
                rgb[sky] = sky_color(dirs[sky])
        return hits.t, rgb

    return trace


def render_erp(
    scene: Room, world_from_cam: np.ndarray, height: int, width: int, supersample: int = 2
) -> tuple[np.ndarray, np.ndarray]:
    """ERP render of the room: (rgb (H, W, 3) uint8, ray depth (H, W) float32 metres)."""
    return erp_render(room_tracer(scene), world_from_cam, height, width, supersample)


def render_pinhole(
    scene: Room, cam_from_world: np.ndarray, K: np.ndarray, height: int, width: int, supersample: int = 2
) -> tuple[np.ndarray, np.ndarray]:
    """Pinhole render: (rgb (H, W, 3) uint8, z-depth (H, W) float32 metres); K (3, 3)."""
    return pinhole_render(room_tracer(scene), cam_from_world, K, height, width, supersample)


def render_scene_erp(scene: object, world_from_cam: np.ndarray, height: int, width: int,
                     supersample: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """ERP render of whatever ``SceneCapture.scene`` holds (a Room or a mesh_scene.MeshScene)."""
    return erp_render(scene_tracer(scene), world_from_cam, height, width, supersample)


def render_scene_pinhole(scene: object, cam_from_world: np.ndarray, K: np.ndarray, height: int, width: int,
                         supersample: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """Pinhole render (z-depth) of a Room or a mesh_scene.MeshScene; K (3, 3)."""
    return pinhole_render(scene_tracer(scene), cam_from_world, K, height, width, supersample)


def scene_tracer(scene: object) -> Tracer:
    """The tracer of a Room or a mesh_scene.MeshScene."""
    if isinstance(scene, Room):
        return room_tracer(scene)
    tracer = getattr(scene, "tracer", None)  # a mesh_scene.MeshScene makes its own (it imports this module)
    if callable(tracer):
        out: Tracer = tracer()
        return out
    raise InputError("scene", f"expected a Room or a MeshScene, got {type(scene).__name__}")


@dataclass
class SceneCapture:
    """A rendered capture with ground truth: panoramas, novel-view targets and the scene."""

    name: str  # e.g. "room_orbit"
    panoramas: list[Panorama]  # world_from_cam_gt and depth_gt set, stamps STAMP_STEP apart
    held_out: list[np.ndarray] = field(default_factory=list)  # world_from_cam (4, 4) novel-view targets
    scene: object = None  # the Room (or MeshScene) that rendered it
    odometry: OdometryTrack | None = None  # the robot's odometry, if simulated (synthetic/odometry.py)


def panoramas_from_poses(
    render: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]], poses: list[np.ndarray]
) -> list[Panorama]:
    """Render one Panorama per world_from_cam pose, stamps STAMP_START + i * STAMP_STEP."""
    out = []
    for i, pose in enumerate(poses):
        rgb, depth = render(pose)
        out.append(Panorama(image=rgb, stamp=STAMP_START + i * STAMP_STEP, index=i, frame_id=FRAME_ID,
                            world_from_cam_gt=pose.copy(), depth_gt=depth))
    return out


def make_capture(kind: TrajectoryKind, num_panos: int = 4, height: int = 256, seed: int = 0,
                 jitter: float | None = None, outdoor: bool = False, radius: float = 0.5) -> SceneCapture:
    """Render ``num_panos`` ERP panoramas (2H x H) of the default room along a trajectory.

    ``jitter`` (metres) sets the centre wobble of a ROTATION scan (see make_trajectory);
    ``outdoor`` renders :func:`outdoor_scene` (open sky) instead of the room; ``radius`` is the
    trajectory's size (ORBIT radius; LINE spans 0.6 x radius).
    """
    if height < 8:
        raise InputError("height", f"expected at least 8 rows, got {height}")
    if num_panos < 1:
        raise InputError("num_panos", f"expected at least one panorama, got {num_panos}")
    room = outdoor_scene(seed) if outdoor else default_room(seed)
    poses = make_trajectory(kind, num=num_panos, seed=seed, radius=radius, jitter=jitter)
    panos = panoramas_from_poses(lambda p: render_erp(room, p, height, 2 * height), poses)
    held = held_out_poses(poses, num=4, seed=seed, is_free=lambda x: room.clearance(x) > 0.3)
    name = f"{'outdoor' if outdoor else 'room'}_{kind.name.lower()}"
    if jitter is not None:
        name += f"_j{round(jitter * 100):g}cm"
    return SceneCapture(name=name, panoramas=panos, held_out=held, scene=room)
