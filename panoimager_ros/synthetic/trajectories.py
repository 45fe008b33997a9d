"""Camera trajectories for the ground-truth scenes (world frame z up, poses world_from_cam of optical frames).

* ``ROTATION`` — an in-place scan: yaw spread over 360 deg, centimetre jitter of the centre
  (translation and depth are nearly unobservable: the degenerate case a prior must detect);
* ``LINE`` — near-collinear centres a few tens of cm apart (small, one-dimensional baseline);
* ``ORBIT`` — centres on a ~0.5 m radius circle with height changes (~1 m baseline): the
  well-conditioned control.
"""

from __future__ import annotations

import enum
from collections.abc import Callable

import numpy as np

from panoimager_ros.core.errors import InputError
from panoimager_ros.geometry.se3 import BODY_FROM_OPTICAL, make_pose

CAMERA_HEIGHT = 1.4  # metres above the floor (z = 0)
DEFAULT_CENTER = (0.1, -0.1, CAMERA_HEIGHT)  # a free point of the default room


class TrajectoryKind(enum.Enum):
    """Camera trajectory of a ground-truth scene."""

    ROTATION = "rotation"  # in-place scan, near-zero baseline
    LINE = "line"  # near-collinear, tens of cm
    ORBIT = "orbit"  # ~1 m baseline, well conditioned


def rot_z(yaw: float) -> np.ndarray:
    """Rotation (3, 3) about world +z by ``yaw`` radians."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def level_pose(position: np.ndarray, yaw: float) -> np.ndarray:
    """world_from_cam (4, 4) of a level optical camera at ``position`` (3,) looking along yaw (from +x)."""
    return make_pose(rot_z(yaw) @ BODY_FROM_OPTICAL, np.asarray(position, dtype=np.float64))


def make_trajectory(
    kind: TrajectoryKind,
    num: int = 4,
    seed: int = 0,
    center: tuple[float, float, float] = DEFAULT_CENTER,
    radius: float = 0.5,
    jitter: float | None = None,
) -> list[np.ndarray]:
    """``num`` world_from_cam (4, 4) poses of a trajectory kind around ``center`` (metres).

    ``radius`` is the ORBIT circle radius; LINE spans 0.6 * radius in all. ``jitter`` (metres,
    ROTATION only) replaces the default centimetre wobble: each centre lies 0.4-1.0 x ``jitter``
    from ``center`` in a random direction (vertical part x 0.3); 0 is an exact rotation.
    """
    if num < 1:
        raise InputError("num", f"expected at least one pose, got {num}")
    if not isinstance(kind, TrajectoryKind):
        raise InputError("kind", f"expected a TrajectoryKind, got {kind!r}")
    rng = np.random.default_rng(seed)
    c = np.asarray(center, dtype=np.float64)
    i = np.arange(num)
    if kind is TrajectoryKind.ROTATION:
        yaws = rng.uniform(0, 2 * np.pi) + 2 * np.pi * i / num + rng.uniform(-0.1, 0.1, num)
        pos = c + (np.clip(rng.normal(0.0, 0.01, (num, 3)), -0.025, 0.025) if jitter is None
                   else _wobble(rng, num, float(jitter)))
    elif kind is TrajectoryKind.LINE:
        heading = rng.uniform(0, 2 * np.pi)
        axis = np.array([np.cos(heading), np.sin(heading), 0.0])
        s = np.linspace(-0.3 * radius, 0.3 * radius, num)
        pos = c + s[:, None] * axis + np.clip(rng.normal(0.0, 0.004, (num, 3)), -0.01, 0.01)
        yaws = rng.uniform(0, 2 * np.pi) + rng.uniform(-0.4, 0.4, num)
    else:
        ang = rng.uniform(0, 2 * np.pi) + 2 * np.pi * i / num + rng.uniform(-0.2, 0.2, num)
        pos = c + np.stack([radius * np.cos(ang), radius * np.sin(ang), rng.uniform(-0.08, 0.08, num)], -1)
        yaws = rng.uniform(0, 2 * np.pi, num)
    return [level_pose(p, float(y)) for p, y in zip(pos, yaws)]


def _wobble(rng: np.random.Generator, num: int, jitter: float) -> np.ndarray:  # -> (num, 3) metres
    """Centre offsets 0.4-1.0 x ``jitter`` long in random, mostly horizontal directions."""
    if not (np.isfinite(jitter) and jitter >= 0.0):
        raise InputError("jitter", f"expected a distance >= 0 in metres, got {jitter}")
    d = rng.normal(size=(num, 3)) * np.array([1.0, 1.0, 0.3])
    d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
    return d * (jitter * rng.uniform(0.4, 1.0, (num, 1)))


def held_out_poses(
    poses: list[np.ndarray],
    num: int = 4,
    seed: int = 0,
    min_dist: float = 0.2,
    max_dist: float = 0.4,
    *,
    is_free: Callable[[np.ndarray], bool],
    max_tries: int = 20000,
) -> list[np.ndarray]:
    """Novel-view targets: level world_from_cam poses whose centre lies ``min_dist``..``max_dist``
    metres from the nearest input centre and in free space.

    ``is_free(point (3,)) -> bool`` says which centres the scene leaves free (the scenes pass their
    clearance test, e.g. ``room.clearance(p) > 0.3``).
    """
    if not poses:
        raise InputError("poses", "expected at least one input pose")
    if not 0.0 <= min_dist <= max_dist:
        raise InputError("min_dist/max_dist", f"expected 0 <= min_dist <= max_dist, got {min_dist}, {max_dist}")
    centres = np.array([np.asarray(p)[:3, 3] for p in poses])
    rng = np.random.default_rng(seed + 7919)
    out: list[np.ndarray] = []
    for _ in range(max_tries):
        if len(out) == num:
            return out
        d = rng.normal(size=3) * np.array([1.0, 1.0, 0.3])
        p = centres[rng.integers(len(centres))] + d / np.linalg.norm(d) * rng.uniform(min_dist, max_dist)
        nearest = np.min(np.linalg.norm(centres - p, axis=1))
        if min_dist <= nearest <= max_dist and is_free(p):
            out.append(level_pose(p, float(rng.uniform(0, 2 * np.pi))))
    if len(out) == num:
        return out
    raise InputError("poses", f"found only {len(out)} of {num} free targets {min_dist}-{max_dist} m away")
