"""TUM trajectory files: one pose per line, ``timestamp tx ty tz qx qy qz qw``.

The pose on each line is ``world_from_cam`` (the camera centre and orientation
in the world); the quaternion is in ``quat_xyzw`` order (scalar last), as TUM
and ROS use. Lines starting with ``#`` and blank lines are comments.

Which camera frame a pose describes is said by a header line ``# camera_frame: NAME``
(:class:`TumCameraFrame`): ``optical`` (OpenCV x right, y down, z forward: the core's
convention, and what a file without that line holds) or ``body_rep103`` (x forward, y left,
z up: what ``panoimager refine`` writes, in its z-up map frame). :func:`read_tum` always
returns optical poses, converting body ones, so a refine output's poses render as they are.
"""

from __future__ import annotations

import enum
import os
import re
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from panoimager_ros.core.errors import InputError
from panoimager_ros.geometry.se3 import (
    body_to_optical_pose,
    make_pose,
    matrix_to_quat_wxyz,
    project_to_so3,
    quat_wxyz_to_matrix,
    quat_wxyz_to_xyzw,
    quat_xyzw_to_wxyz,
)
from panoimager_ros.io.atomic import atomic_write_text

HEADER = "# timestamp tx ty tz qx qy qz qw  (world_from_cam, quat_xyzw)"
FRAME_LINE = re.compile(r"^#\s*camera_frame:\s*(\S+)")


class TumCameraFrame(enum.Enum):
    """Which camera frame the poses of a TUM file describe (its ``# camera_frame:`` line)."""

    OPTICAL = "optical"  # OpenCV optical frame: x right, y down, z forward
    BODY_REP103 = "body_rep103"  # REP-103 body frame: x forward, y left, z up


def header_lines(camera_frame: TumCameraFrame, world: str = "world") -> list[str]:
    """The comment lines a file of ``camera_frame`` poses in frame ``world`` starts with."""
    what = {TumCameraFrame.OPTICAL: "x right, y down, z forward", TumCameraFrame.BODY_REP103: "x forward, y left, z up"}
    return [HEADER.replace("world_from_cam", f"{world}_from_cam"),
            f"# camera_frame: {camera_frame.value}  ({what[camera_frame]})"]


def format_tum_line(stamp: float, world_from_cam: np.ndarray) -> str:
    """One TUM line for a (4, 4) world_from_cam pose at ``stamp`` seconds."""
    pose = np.asarray(world_from_cam, dtype=np.float64)
    if pose.shape != (4, 4) or not np.all(np.isfinite(pose)):
        raise InputError("world_from_cam", f"expected a finite (4, 4) pose, got shape {pose.shape}")
    q_xyzw = quat_wxyz_to_xyzw(matrix_to_quat_wxyz(project_to_so3(pose[:3, :3])))
    vals = [*pose[:3, 3], *q_xyzw]
    return f"{float(stamp):.9f} " + " ".join(f"{v:.9f}" for v in vals)


def write_tum(path: str | os.PathLike[str], stamps: Sequence[float], world_from_cams: Sequence[np.ndarray],
              camera_frame: TumCameraFrame = TumCameraFrame.OPTICAL, world: str = "world") -> Path:
    """Write poses (of ``camera_frame``, in frame ``world``) atomically (temp file, then ``os.replace``)."""
    if len(stamps) != len(world_from_cams):
        raise InputError("stamps", f"expected one stamp per pose, got {len(stamps)} for {len(world_from_cams)}")
    lines = header_lines(camera_frame, world) + [format_tum_line(s, p) for s, p in zip(stamps, world_from_cams)]
    return atomic_write_text(path, "\n".join(lines) + "\n")


def parse_tum_line(line: str, where: str) -> tuple[float, np.ndarray]:
    """Parse one non-comment TUM line into (stamp, world_from_cam (4, 4))."""
    parts = line.split()
    if len(parts) != 8:
        raise InputError(where, f"expected 8 numbers 'timestamp tx ty tz qx qy qz qw', got {len(parts)} fields")
    try:
        vals = np.array([float(p) for p in parts])
    except ValueError as exc:
        raise InputError(where, f"expected numbers only ({exc})") from exc
    if not np.all(np.isfinite(vals)):
        raise InputError(where, "expected finite numbers")
    q_xyzw = vals[4:8]
    if np.linalg.norm(q_xyzw) < 1e-9:
        raise InputError(where, "expected a non-zero quaternion (qx qy qz qw)")
    rot = quat_wxyz_to_matrix(quat_xyzw_to_wxyz(q_xyzw))
    return float(vals[0]), make_pose(rot, vals[1:4])


def _frame_of(line: str, where: str) -> TumCameraFrame | None:
    m = FRAME_LINE.match(line)
    if m is None:
        return None
    try:
        return TumCameraFrame(m.group(1))
    except ValueError as exc:
        raise InputError(where, f"expected camera_frame {' or '.join(f.value for f in TumCameraFrame)}, "
                                f"got {m.group(1)!r}") from exc


def read_tum(path: str | os.PathLike[str]) -> tuple[np.ndarray, list[np.ndarray]]:
    """Read a TUM file -> (stamps (N,) float64 seconds, list of N world_from_cam (4, 4) OPTICAL).

    Poses of a ``# camera_frame: body_rep103`` file are converted to the optical frame.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"TUM file {p}", f"expected a readable text file ({exc})") from exc
    stamps: list[float] = []
    poses: list[np.ndarray] = []
    frame = TumCameraFrame.OPTICAL
    for no, line in enumerate(text.splitlines(), start=1):
        body = line.strip()
        if body.startswith("#"):
            frame = _frame_of(body, f"{p}:{no}") or frame
            continue
        if not body:
            continue
        stamp, pose = parse_tum_line(body, f"{p}:{no}")
        stamps.append(stamp)
        poses.append(body_to_optical_pose(pose) if frame is TumCameraFrame.BODY_REP103 else pose)
    return np.array(stamps, dtype=np.float64), poses
