"""The upright (level-camera) essential model: a yaw about the vertical axis plus a translation.

Panoramas from a tripod, a robot or a levelled capture share their vertical axis: in the
OpenCV optical frame of an ERP (y down) the relative rotation is ``R = R_y(theta)``. Then

    E = [t]_x R_y(theta) = [[a, b, c], [d, 0, e], [-c, f, a]]

with six unknowns that enter ``f_j^T E f_i = 0`` linearly: 5 bearings fix E up to scale (the
linear 5-point upright solver), against 8 for the general model, so RANSAC needs far fewer
hypotheses at a low inlier ratio (0.4^5 vs 0.4^8). The fitted E is decomposed like any
essential matrix and refined on bearings with the yaw and the unit translation as parameters.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import least_squares

from panoimager_ros.prior.epipolar import epipolar_error, null_vectors, skew

UPRIGHT_SAMPLE = 5  # bearings per minimal upright hypothesis


def upright_design(f_i: np.ndarray, f_j: np.ndarray) -> np.ndarray:
    """(..., K, 6) rows of the linear upright constraint for bearings (..., K, 3)."""
    i0, i1, i2 = f_i[..., 0], f_i[..., 1], f_i[..., 2]
    j0, j1, j2 = f_j[..., 0], f_j[..., 1], f_j[..., 2]
    return np.stack([j0 * i0 + j2 * i2, j0 * i1, j0 * i2 - j2 * i0, j1 * i0, j1 * i2, j2 * i1], axis=-1)


def upright_essential(f_i: np.ndarray, f_j: np.ndarray) -> np.ndarray:
    """Least-squares upright E (..., 3, 3) from (..., K >= 5, 3) bearings with ``f_j^T E f_i = 0``."""
    a = upright_design(f_i, f_j)
    x = null_vectors(np.swapaxes(a, -1, -2) @ a)  # (..., 6) smallest-eigenvalue null vector
    e = np.zeros(x.shape[:-1] + (3, 3))
    e[..., 0, 0], e[..., 0, 1], e[..., 0, 2] = x[..., 0], x[..., 1], x[..., 2]
    e[..., 1, 0], e[..., 1, 2] = x[..., 3], x[..., 4]
    e[..., 2, 0], e[..., 2, 1], e[..., 2, 2] = -x[..., 2], x[..., 5], x[..., 0]
    return e


def yaw_matrix(theta: float) -> np.ndarray:
    """Rotation (3, 3) by ``theta`` about the optical y axis (the vertical of a level ERP)."""
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def yaw_of(r: np.ndarray) -> float:
    """Yaw (rad) of the nearest rotation about y to ``r`` (3, 3)."""
    return float(np.arctan2(r[0, 2] - r[2, 0], r[0, 0] + r[2, 2]))


def refine_upright(r: np.ndarray, t: np.ndarray, f_i: np.ndarray, f_j: np.ndarray,
                   threshold_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """Nonlinear (yaw, unit t) refinement of the symmetric epipolar angle (soft-L1 loss)."""
    def res(x: np.ndarray) -> np.ndarray:
        e = skew(x[1:] / np.linalg.norm(x[1:])) @ yaw_matrix(x[0])
        return np.concatenate([epipolar_error(e, f_i, f_j), [np.linalg.norm(x[1:]) - 1.0]])

    x0 = np.concatenate([[yaw_of(r)], t / np.linalg.norm(t)])
    sol = least_squares(res, x0, loss="soft_l1", f_scale=np.radians(threshold_deg), max_nfev=50)
    return yaw_matrix(sol.x[0]), sol.x[1:] / np.linalg.norm(sol.x[1:])
