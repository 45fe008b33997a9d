"""Similarity transforms (Sim(3)) and the alignment of one camera trajectory onto another.

A :class:`Sim3` maps points ``x -> s R x + t``; applied to a ``world_from_cam`` pose it maps the
camera centre that way and rotates the camera's axes by ``R`` (a pose stays rigid).

:func:`align_trajectories` finds ``dst_from_src`` with ``dst ~= s R src + t`` for two lists of
``world_from_cam`` poses of the same cameras (one per camera, any camera frame as long as it is
the same in both lists):

* 3 or more centres spanning a plane: Umeyama (1991) on the camera centres alone;
* fewer, or collinear centres (a line scan, 2-3 keyframes): the rotation is the chordal mean of
  the per-camera rotations ``R_dst_i R_src_i^T`` (the cameras' orientations pin what the line of
  centres cannot: the roll about it), the scale and translation then by least squares on the
  centres;
* centres that all coincide (a pure rotation scan) or disagree in count: :class:`AlignmentError`.

``method="rotations"`` takes the second way whatever the centres: the rotation then rests on the
cameras' orientations, which a short, noisy baseline does not blur (core/map_frame.py aligns a
map to odometry so; a 4 cm scan with 5 mm odometry noise tilts Umeyama's rotation by degrees).

The residual is the RMS distance between the mapped and the target centres, and ``relative`` is
that over the target trajectory's extent (the largest distance of a centre from their mean).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from panoimager_ros.core.errors import InputError
from panoimager_ros.geometry.se3 import average_rotations, project_to_so3, umeyama

Mat = NDArray[np.float64]

MIN_PLANAR_RATIO = 0.05  # second / first singular value of the centred centres below this = collinear
MIN_EXTENT_RATIO = 1e-6  # a source extent below this x the target's (or 0) = all centres coincide


class AlignmentError(InputError):
    """Two trajectories cannot be aligned (too few cameras, no baseline, mismatched lengths)."""


@dataclass(frozen=True)
class Sim3:
    """The similarity ``x -> scale * rotation @ x + translation``."""

    scale: float  # s > 0
    rotation: Mat  # (3, 3) R, det +1
    translation: Mat  # (3,) t

    @classmethod
    def identity(cls) -> Sim3:
        """The identity similarity."""
        return cls(1.0, np.eye(3), np.zeros(3))

    @classmethod
    def from_rigid(cls, pose: Mat, scale: float = 1.0) -> Sim3:
        """The similarity of a rigid (4, 4) ``a_from_b`` pose, with an optional scale."""
        p = np.asarray(pose, dtype=np.float64)
        return cls(float(scale), p[:3, :3].copy(), p[:3, 3].copy())

    @property
    def matrix(self) -> Mat:
        """(4, 4) homogeneous matrix ``[[s R, t], [0, 1]]``."""
        m = np.eye(4)
        m[:3, :3] = self.scale * self.rotation
        m[:3, 3] = self.translation
        return m

    def rigid_matrix(self) -> Mat:
        """(4, 4) ``[[R, t], [0, 1]]`` (the scale dropped), e.g. a TF transform when s = 1."""
        m = np.eye(4)
        m[:3, :3] = self.rotation
        m[:3, 3] = self.translation
        return m

    def apply_points(self, points: Mat) -> Mat:
        """Map points (..., 3)."""
        pts = np.asarray(points, dtype=np.float64)
        out: Mat = self.scale * pts @ self.rotation.T + self.translation
        return out

    def apply_pose(self, world_from_cam: Mat) -> Mat:
        """Map a (4, 4) ``src_from_cam`` pose to ``dst_from_cam`` (rigid: the centre scaled, the axes rotated)."""
        p = np.asarray(world_from_cam, dtype=np.float64)
        out = np.eye(4)
        out[:3, :3] = self.rotation @ p[:3, :3]
        out[:3, 3] = self.apply_points(p[:3, 3])
        return out

    def compose(self, other: Sim3) -> Sim3:
        """``self o other`` (``a_from_b.compose(b_from_c) = a_from_c``)."""
        return Sim3(self.scale * other.scale, self.rotation @ other.rotation,
                    self.scale * self.rotation @ other.translation + self.translation)

    def inverse(self) -> Sim3:
        """The inverse similarity."""
        r_inv = self.rotation.T
        return Sim3(1.0 / self.scale, r_inv, -(r_inv @ self.translation) / self.scale)


@dataclass(frozen=True)
class Alignment:
    """The result of :func:`align_trajectories`."""

    dst_from_src: Sim3  # the similarity found
    method: str  # "umeyama" (centres) or "rotations" (orientations + centres, collinear / 2-3 cameras)
    rms: float  # RMS centre residual after alignment, in target units
    relative: float  # rms / the target trajectory's extent (0 when the extent is 0)
    rotation_rms_deg: float  # RMS angle between the mapped and the target camera orientations


def _centres(poses: Sequence[Mat], name: str) -> Mat:
    arr = np.asarray([np.asarray(p, dtype=np.float64) for p in poses])
    if arr.ndim != 3 or arr.shape[1:] != (4, 4) or not np.all(np.isfinite(arr)):
        raise AlignmentError(name, f"expected finite (4, 4) world_from_cam poses, got shape {arr.shape}")
    out: Mat = arr[:, :3, 3]
    return out


def _extent(centres: Mat) -> float:
    return float(np.max(np.linalg.norm(centres - centres.mean(0), axis=1))) if len(centres) else 0.0


def _is_planar(centres: Mat) -> bool:
    if len(centres) < 3:
        return False
    sv = np.linalg.svd(centres - centres.mean(0), compute_uv=False)
    return bool(sv[0] > 0 and sv[1] / sv[0] >= MIN_PLANAR_RATIO)


def _from_rotations(src: Sequence[Mat], dst: Sequence[Mat], c_src: Mat, c_dst: Mat, with_scale: bool) -> Sim3:
    """Rotation from the orientations, then scale / translation by least squares on the centres."""
    r = average_rotations([np.asarray(d)[:3, :3] @ np.asarray(s)[:3, :3].T for s, d in zip(src, dst)])
    xs = (c_src - c_src.mean(0)) @ r.T
    xd = c_dst - c_dst.mean(0)
    s = float((xs * xd).sum() / (xs * xs).sum()) if with_scale else 1.0
    if s <= 0:
        raise AlignmentError("trajectory alignment", "the two trajectories run in opposite directions "
                                                     "(negative scale): expected the same cameras in both")
    return Sim3(s, r, c_dst.mean(0) - s * r @ c_src.mean(0))


def align_trajectories(src: Sequence[Mat], dst: Sequence[Mat], with_scale: bool = True,
                       method: str = "auto") -> Alignment:
    """``dst_from_src`` (Sim(3), or SE(3) without scale) of two lists of world_from_cam (4, 4) poses.

    ``method``: ``auto`` (Umeyama for spread centres, else the rotations) or ``rotations`` (always).

    Raises:
        AlignmentError: different lengths, fewer than 2 cameras, or no baseline in either list.
    """
    if len(src) != len(dst):
        raise AlignmentError("trajectory alignment", f"expected one target pose per source pose, got "
                                                     f"{len(dst)} for {len(src)}")
    if len(src) < 2:
        raise AlignmentError("trajectory alignment", f"expected at least 2 cameras, got {len(src)}")
    c_src, c_dst = _centres(src, "source poses"), _centres(dst, "target poses")
    ext_src, ext_dst = _extent(c_src), _extent(c_dst)
    if ext_dst <= 0 or ext_src <= MIN_EXTENT_RATIO * ext_dst:
        raise AlignmentError("trajectory alignment", f"expected cameras that move (baselines: source extent "
                                                     f"{ext_src:.3g}, target extent {ext_dst:.3g}); a pure "
                                                     "rotation has no scale")
    if method not in ("auto", "rotations"):
        raise AlignmentError("trajectory alignment method", f"expected auto or rotations, got {method!r}")
    if method == "auto" and _is_planar(c_src) and _is_planar(c_dst):
        s, r, t = umeyama(c_src, c_dst, with_scale=with_scale)
        sim, method = Sim3(float(s), project_to_so3(r), t), "umeyama"
    else:
        sim, method = _from_rotations(src, dst, c_src, c_dst, with_scale), "rotations"
    mapped = sim.apply_points(c_src)
    rms = float(np.sqrt(np.mean(np.sum((mapped - c_dst) ** 2, axis=1))))
    rot = [_angle_deg(sim.rotation @ np.asarray(s)[:3, :3], np.asarray(d)[:3, :3]) for s, d in zip(src, dst)]
    return Alignment(sim, method, rms, rms / ext_dst, float(np.sqrt(np.mean(np.square(rot)))))


def _angle_deg(r_a: Mat, r_b: Mat) -> float:
    c = (np.trace(r_a.T @ r_b) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))
