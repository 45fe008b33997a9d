"""SE(3) / Sim(3) tools with every convention named.

Poses are 4x4 float64 matrices. ``cam_from_world`` maps a world point into the
camera frame: ``X_cam = cam_from_world @ X_world``. ``world_from_cam`` is its
inverse (the camera centre is ``world_from_cam[:3, 3]``).

Quaternions: ``quat_wxyz`` (scalar first) is used inside the core; ROS messages
and TUM files use ``quat_xyzw`` (scalar last). Every function names the order.

Frames: the optical frame (OpenCV: x right, y down, z forward) is used for
cameras everywhere in the core. ROS REP-103 body frames are x forward, y left,
z up; convert explicitly with :data:`BODY_FROM_OPTICAL`.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from panoimager_ros.core.errors import InputError

Mat = NDArray[np.float64]

# Rotation taking optical-frame coordinates (x right, y down, z forward) into
# REP-103 body coordinates (x forward, y left, z up): X_body = R @ X_optical.
BODY_FROM_OPTICAL: Mat = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
OPTICAL_FROM_BODY: Mat = BODY_FROM_OPTICAL.T.copy()


def make_pose(rotation: Mat, translation: Mat) -> Mat:
    """(3, 3) rotation and (3,) translation -> (4, 4) homogeneous transform."""
    t = np.eye(4)
    t[:3, :3] = rotation
    t[:3, 3] = np.asarray(translation, dtype=np.float64).reshape(3)
    return t


def invert_pose(pose: Mat) -> Mat:
    """Inverse of a rigid (4, 4) transform, e.g. cam_from_world -> world_from_cam."""
    r = pose[:3, :3]
    t = pose[:3, 3]
    return make_pose(r.T, -r.T @ t)


def compose(*poses: Mat) -> Mat:
    """Product a @ b @ c ... of (4, 4) transforms (``a_from_b @ b_from_c = a_from_c``)."""
    out = np.eye(4)
    for p in poses:
        out = out @ p
    return out


def transform_points(pose: Mat, points: Mat) -> Mat:
    """Apply a (4, 4) transform to points of shape (..., 3)."""
    pts = np.asarray(points, dtype=np.float64)
    return pts @ pose[:3, :3].T + pose[:3, 3]


def camera_center(cam_from_world: Mat) -> Mat:
    """Camera centre (3,) in world coordinates from a cam_from_world pose."""
    return -cam_from_world[:3, :3].T @ cam_from_world[:3, 3]


# ---------------------------------------------------------------- rotations

def project_to_so3(m: Mat) -> Mat:
    """Nearest rotation (Frobenius) to a (3, 3) matrix."""
    u, _, vt = np.linalg.svd(m)
    d = np.sign(np.linalg.det(u @ vt))
    return u @ np.diag([1.0, 1.0, d]) @ vt


def rotation_angle_deg(r: Mat) -> float:
    """Geodesic angle of a rotation matrix, in degrees."""
    c = (np.trace(r) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def rotation_error_deg(r_a: Mat, r_b: Mat) -> float:
    """Geodesic angle between two rotations, in degrees."""
    return rotation_angle_deg(r_a.T @ r_b)


def axis_angle_to_matrix(rotvec: Mat) -> Mat:
    """Rodrigues: rotation vector (3,) (axis * angle, rad) -> (3, 3)."""
    rv = np.asarray(rotvec, dtype=np.float64)
    theta = np.linalg.norm(rv)
    if theta < 1e-12:
        return np.eye(3)
    k = rv / theta
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(theta) * kx + (1 - np.cos(theta)) * kx @ kx


def matrix_to_axis_angle(r: Mat) -> Mat:
    """(3, 3) rotation -> rotation vector (3,)."""
    return quat_wxyz_to_axis_angle(matrix_to_quat_wxyz(r))


def quat_wxyz_to_axis_angle(q_wxyz: Mat) -> Mat:
    """Unit quaternion (w, x, y, z) -> rotation vector (3,), radians."""
    q = np.asarray(q_wxyz, dtype=np.float64)
    q = q / np.linalg.norm(q)
    if q[0] < 0:
        q = -q
    s = np.linalg.norm(q[1:])
    if s < 1e-12:
        return 2.0 * q[1:]
    return q[1:] / s * 2.0 * np.arctan2(s, q[0])


def quat_wxyz_to_matrix(q_wxyz: Mat) -> Mat:
    """Unit quaternion, scalar first (w, x, y, z) -> (3, 3) rotation."""
    w, x, y, z = np.asarray(q_wxyz, dtype=np.float64) / np.linalg.norm(q_wxyz)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def matrix_to_quat_wxyz(r: Mat) -> Mat:
    """(3, 3) rotation -> unit quaternion (w, x, y, z) with w >= 0."""
    m = np.asarray(r, dtype=np.float64)
    tr = np.trace(m)
    if tr > 0:
        s = np.sqrt(tr + 1.0) * 2
        q = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        q = [(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s]
    elif m[1, 1] > m[2, 2]:
        s = np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        q = [(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s]
    else:
        s = np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        q = [(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s]
    q_wxyz = np.array(q)
    q_wxyz /= np.linalg.norm(q_wxyz)
    return -q_wxyz if q_wxyz[0] < 0 else q_wxyz


def quat_wxyz_to_xyzw(q_wxyz: Mat) -> Mat:
    """Scalar-first (w, x, y, z) -> scalar-last (x, y, z, w), the ROS/TUM order."""
    q = np.asarray(q_wxyz, dtype=np.float64)
    return np.concatenate([q[..., 1:], q[..., :1]], axis=-1)


def quat_xyzw_to_wxyz(q_xyzw: Mat) -> Mat:
    """Scalar-last (x, y, z, w) (ROS/TUM) -> scalar-first (w, x, y, z)."""
    q = np.asarray(q_xyzw, dtype=np.float64)
    return np.concatenate([q[..., 3:], q[..., :3]], axis=-1)


def slerp_quat_wxyz(q0_wxyz: Mat, q1_wxyz: Mat, t: float) -> Mat:
    """Spherical linear interpolation between unit quaternions (shortest arc)."""
    q0 = np.asarray(q0_wxyz, dtype=np.float64) / np.linalg.norm(q0_wxyz)
    q1 = np.asarray(q1_wxyz, dtype=np.float64) / np.linalg.norm(q1_wxyz)
    d = float(np.dot(q0, q1))
    if d < 0:
        q1, d = -q1, -d
    if d > 0.9995:
        q = q0 + t * (q1 - q0)
        return q / np.linalg.norm(q)
    theta = np.arccos(d)
    return (np.sin((1 - t) * theta) * q0 + np.sin(t * theta) * q1) / np.sin(theta)


def slerp_matrix(r0: Mat, r1: Mat, t: float) -> Mat:
    """Slerp between two (3, 3) rotations at fraction t in [0, 1]."""
    return quat_wxyz_to_matrix(slerp_quat_wxyz(matrix_to_quat_wxyz(r0), matrix_to_quat_wxyz(r1), t))


def average_rotations(rotations: list[Mat] | Mat, weights: Mat | None = None) -> Mat:
    """Chordal L2 mean of a few rotations (N, 3, 3): SVD projection of the weighted sum."""
    rs = np.asarray(rotations, dtype=np.float64)
    w = np.ones(len(rs)) if weights is None else np.asarray(weights, dtype=np.float64)
    return project_to_so3(np.einsum("n,nij->ij", w, rs))


# ------------------------------------------------------------- alignment

def umeyama(src: Mat, dst: Mat, with_scale: bool = True) -> tuple[float, Mat, Mat]:
    """Least-squares Sim(3) (or SE(3)) with ``dst ~= s * R @ src + t``.

    Args:
        src, dst: (N, 3) corresponding points, N >= 3 (N >= 2 pins down scale only).
        with_scale: estimate s; otherwise s = 1.

    Returns:
        (s, R (3, 3), t (3,)).
    """
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    if src.shape != dst.shape or src.ndim != 2 or src.shape[1] != 3:
        raise InputError("umeyama src/dst", f"expected two (N, 3) arrays, got {src.shape} and {dst.shape}")
    mu_s = src.mean(0)
    mu_d = dst.mean(0)
    xs = src - mu_s
    xd = dst - mu_d
    cov = xd.T @ xs / len(src)
    u, d, vt = np.linalg.svd(cov)
    sgn = np.eye(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        sgn[2, 2] = -1
    r = u @ sgn @ vt
    var_s = (xs ** 2).sum() / len(src)
    s = float(np.trace(np.diag(d) @ sgn) / var_s) if with_scale and var_s > 0 else 1.0
    t = mu_d - s * r @ mu_s
    return s, r, t


def sim3_matrix(s: float, r: Mat, t: Mat) -> Mat:
    """(4, 4) similarity ``x -> s R x + t``."""
    m = np.eye(4)
    m[:3, :3] = s * r
    m[:3, 3] = t
    return m


def apply_sim3_to_world_from_cam(s: float, r: Mat, t: Mat, world_from_cam: Mat) -> Mat:
    """Map a world_from_cam pose through the world similarity ``x -> s R x + t``."""
    out = np.eye(4)
    out[:3, :3] = r @ world_from_cam[:3, :3]
    out[:3, 3] = s * r @ world_from_cam[:3, 3] + t
    return out


# ------------------------------------------------------------- REP-103

def optical_to_body_pose(world_from_optical: Mat) -> Mat:
    """world_from_optical (camera optical frame) -> world_from_body (REP-103 x fwd, y left, z up)."""
    return world_from_optical @ make_pose(OPTICAL_FROM_BODY, np.zeros(3))


def body_to_optical_pose(world_from_body: Mat) -> Mat:
    """world_from_body (REP-103) -> world_from_optical (OpenCV camera frame)."""
    return world_from_body @ make_pose(BODY_FROM_OPTICAL, np.zeros(3))
