"""Virtual target cameras along a spline through the input panorama centres.

Path. The input centres ``c_0 .. c_{n-1}`` (camera centres of the panoramas'
``world_from_cam``) are parametrised by cumulative chord length ``t_i`` and
interpolated by a natural cubic spline ``c(t)`` (``scipy.interpolate.CubicSpline``).
Its arc length is integrated on a dense grid and inverted, so that the ``P``
spline *positions* are at equal arc length ``s_k``:

* ``include_endpoints=False`` (default): ``s_k = L (k + 1/2) / P`` (cell centres, so
  no position duplicates an input panorama);
* ``include_endpoints=True``: ``s_k = L k / (P - 1)`` (first / last input centres
  included; ``P == 1`` gives the middle).

The rotation at a position is the slerp, at the chord parameter of that
position, between the rotations of the two input panoramas bracketing it. This
"path frame" ``world_from_position`` is an upright panorama frame (same axes
as the inputs' optical frames), used to blend completed panoramas.

Viewing directions. ``N`` targets are grouped ``V = views_per_position`` per
position (``P = ceil(N / V)``). With ``TargetLayout.FIBONACCI`` the ``P V``
directions of a Fibonacci sphere (the same construction as the chart layout,
:func:`panoimager_ros.geometry.charts.chart_rotations`, x axis horizontal) are
dealt out with a stride: view ``j`` of position ``k`` gets direction
``j P + k``. Fibonacci directions are ordered from the top to the bottom of
the sphere with golden-angle longitudes, so each position receives one
direction from each latitude band and the whole set covers the sphere
(N = 16 directions of 90 deg FoV overlap everywhere). ``TargetLayout.FORWARD``
uses one target per position looking along the path frame.

Degenerate trajectories (documented rules, tested):

* all centres within :data:`COINCIDENT_TOL` of their mean (pure rotation, or a
  single panorama): no new positions are invented; ``P = 1`` position at the
  common centre with the rotation of the first panorama, and all ``N`` targets
  are the ``N`` Fibonacci directions there (also for ``FORWARD``, whose views
  would otherwise all be identical);
* consecutive duplicate centres are merged (the first rotation is kept);
* two distinct centres: the straight segment (linear interpolation);
* collinear centres: chord-length parametrisation makes the spline exactly the
  polyline on the line, so targets stay on the segment.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.interpolate import CubicSpline

from panoimager_ros.completion.config import CompletionConfig, TargetLayout
from panoimager_ros.core.errors import InputError
from panoimager_ros.geometry.charts import ChartConfig, ChartSampling, chart_rotations
from panoimager_ros.geometry.pinhole import intrinsics_from_fov
from panoimager_ros.geometry.se3 import invert_pose, make_pose, project_to_so3, slerp_matrix

COINCIDENT_TOL = 1e-6  # world units: centres closer than this to their mean count as one centre
_DENSE_PER_SEGMENT = 256  # arc-length integration samples per spline segment


@dataclass
class TargetCamera:
    """One virtual pinhole target."""

    cam_from_world: np.ndarray  # (4, 4) OpenCV cam_from_world
    K: np.ndarray  # (3, 3) fixed pinhole intrinsics
    spline_index: int  # which spline position (0 .. P-1) this target belongs to
    height: int  # pixels
    width: int  # pixels
    world_from_position: np.ndarray  # (4, 4) upright path frame at the spline position
    arc_length: float = 0.0  # s of the position along the spline (world units)


@dataclass
class _Path:
    knots: np.ndarray  # (m,) chord-length parameters t_i, strictly increasing
    centres: np.ndarray  # (m, 3)
    rotations: np.ndarray  # (m, 3, 3) world_from_cam rotations of the inputs
    dense_t: np.ndarray  # (D,) dense parameters
    dense_s: np.ndarray  # (D,) arc length at dense_t
    spline: CubicSpline | None  # None for the straight two-point case


def _check_poses(poses: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    if len(poses) == 0:
        raise InputError("pano_world_from_cam", "expected at least one (4, 4) pose, got an empty list")
    arr = np.asarray([np.asarray(p, dtype=np.float64) for p in poses])
    if arr.ndim != 3 or arr.shape[1:] != (4, 4) or not np.all(np.isfinite(arr)):
        raise InputError("pano_world_from_cam", f"expected finite (4, 4) poses, got array of shape {arr.shape}")
    rots = np.asarray([project_to_so3(r) for r in arr[:, :3, :3]])
    return arr[:, :3, 3].copy(), rots


def _merge_duplicates(centres: np.ndarray, rots: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    keep = [0]
    for i in range(1, len(centres)):
        if np.linalg.norm(centres[i] - centres[keep[-1]]) > COINCIDENT_TOL:
            keep.append(i)
    return centres[keep], rots[keep]


def _fit_path(centres: np.ndarray, rots: np.ndarray) -> _Path:
    """Chord-length spline through >= 2 distinct consecutive centres, with a dense arc-length table."""
    knots = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(centres, axis=0), axis=1))])
    dense_t = np.linspace(0.0, knots[-1], _DENSE_PER_SEGMENT * (len(knots) - 1) + 1)
    if len(centres) == 2:
        spline = None
        dense_s = dense_t.copy()  # straight segment: arc length == chord parameter
    else:
        spline = CubicSpline(knots, centres, axis=0, bc_type="natural")
        pts = spline(dense_t)
        dense_s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    return _Path(knots, centres, rots, dense_t, dense_s, spline)


def _path_point(path: _Path, t: float) -> np.ndarray:
    if path.spline is None:
        f = t / path.knots[-1]
        return (1.0 - f) * path.centres[0] + f * path.centres[1]
    return np.asarray(path.spline(t), dtype=np.float64)


def _path_rotation(path: _Path, t: float) -> np.ndarray:
    """Slerp between the input rotations bracketing chord parameter t."""
    i = int(np.clip(np.searchsorted(path.knots, t, side="right") - 1, 0, len(path.knots) - 2))
    f = float(np.clip((t - path.knots[i]) / (path.knots[i + 1] - path.knots[i]), 0.0, 1.0))
    return slerp_matrix(path.rotations[i], path.rotations[i + 1], f)


def _arc_positions(length: float, count: int, include_endpoints: bool) -> np.ndarray:
    if include_endpoints and count > 1:
        return np.linspace(0.0, length, count)
    return (np.arange(count) + 0.5) / count * length


def position_frames(pano_world_from_cam: list[np.ndarray],
                    cfg: CompletionConfig) -> tuple[list[np.ndarray], list[float]]:
    """(P world_from_position (4, 4) frames at equal arc length, their arc lengths); P = 1 if coincident."""
    centres, rots = _check_poses(pano_world_from_cam)
    if np.max(np.linalg.norm(centres - centres.mean(0), axis=1)) <= COINCIDENT_TOL:
        return [make_pose(rots[0], centres.mean(0))], [0.0]
    centres, rots = _merge_duplicates(centres, rots)
    path = _fit_path(centres, rots)
    count = cfg.num_targets if cfg.layout is TargetLayout.FORWARD else cfg.num_positions
    s_values = _arc_positions(float(path.dense_s[-1]), count, cfg.include_endpoints)
    t_values = np.interp(s_values, path.dense_s, path.dense_t)
    frames = [make_pose(_path_rotation(path, t), _path_point(path, t)) for t in t_values]
    return frames, [float(s) for s in s_values]


def view_rotations(count: int) -> np.ndarray:
    """(count, 3, 3) position_from_cam rotations of ``count`` Fibonacci-sphere viewing directions."""
    return chart_rotations(ChartConfig(num_charts=count, sampling=ChartSampling.FIBONACCI))


def sample_targets(pano_world_from_cam: list[np.ndarray], cfg: CompletionConfig) -> list[TargetCamera]:
    """N virtual targets (see the module docstring for the layout and the degenerate rules).

    Args:
        pano_world_from_cam: per input panorama, (4, 4) world_from_cam of its optical frame.
        cfg: completion config (num_targets, views_per_position, layout, fov_deg, size).

    Returns:
        ``cfg.num_targets`` targets ordered by spline position, then by view.
    """
    frames, arcs = position_frames(pano_world_from_cam, cfg)
    n = cfg.num_targets
    K = intrinsics_from_fov(cfg.fov_deg, cfg.size, cfg.size)
    if len(frames) == 1 and n > 1:  # coincident centres: N directions at one position
        slots = [(0, j) for j in range(n)]
        offsets = view_rotations(n)
    elif cfg.layout is TargetLayout.FORWARD:
        slots = [(k, 0) for k in range(n)]
        offsets = np.repeat(np.eye(3)[None], n, axis=0)
    else:
        p, v = len(frames), cfg.views_per_position
        dirs = view_rotations(p * v)
        slots = [(i // v, i % v) for i in range(n)]
        offsets = np.asarray([dirs[j * p + k] for k, j in slots])
    targets = []
    for (k, _), r_off in zip(slots, offsets):
        world_from_cam = frames[k] @ make_pose(r_off, np.zeros(3))
        targets.append(TargetCamera(
            cam_from_world=invert_pose(world_from_cam), K=K.copy(), spline_index=k,
            height=cfg.size, width=cfg.size, world_from_position=frames[k].copy(), arc_length=arcs[k],
        ))
    return targets
