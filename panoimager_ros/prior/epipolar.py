"""Epipolar building blocks shared by the general and the upright relative-pose solvers.

Bearings are unit vectors (N, 3) in each panorama's optical frame; ``E`` maps bearings of
panorama i to epipolar-plane normals in panorama j (``f_j^T E f_i = 0``). Both
:mod:`.relpose` and :mod:`.upright` import from here, so neither imports the other for it.
"""

from __future__ import annotations

import numpy as np


def null_vectors(m: np.ndarray) -> np.ndarray:
    """Unit eigenvector of the smallest eigenvalue of PSD matrices (..., D, D) -> (..., D).

    A batch (RANSAC's minimal samples, exact null spaces) takes one step of inverse iteration
    (an LU solve, 3x faster than ``eigh``); a single matrix (a least-squares refit) uses ``eigh``.
    """
    if m.ndim == 2:
        return np.linalg.eigh(m)[1][:, 0]
    d = m.shape[-1]
    shift = 1e-9 * np.trace(m, axis1=-2, axis2=-1)[..., None, None] + 1e-300
    x = np.linalg.solve(m + shift * np.eye(d), np.ones(m.shape[:-1] + (1,)))[..., 0]
    return x / np.maximum(np.linalg.norm(x, axis=-1, keepdims=True), 1e-300)


def epipolar_error(e: np.ndarray, f_i: np.ndarray, f_j: np.ndarray) -> np.ndarray:
    """Symmetric angular distance (rad) of bearings to their epipolar planes.

    ``e`` (..., 3, 3), bearings (N, 3) -> (..., N): mean of the angles of ``f_j``
    to the plane with normal ``E f_i`` and of ``f_i`` to the plane ``E^T f_j``.
    """
    n_j = np.einsum("...ab,nb->...na", e, f_i)
    n_i = np.einsum("...ab,na->...nb", e, f_j)
    s_j = np.abs(np.sum(n_j * f_j, -1)) / np.maximum(np.linalg.norm(n_j, axis=-1), 1e-12)
    s_i = np.abs(np.sum(n_i * f_i, -1)) / np.maximum(np.linalg.norm(n_i, axis=-1), 1e-12)
    return 0.5 * (np.arcsin(np.clip(s_j, 0, 1)) + np.arcsin(np.clip(s_i, 0, 1)))


def skew(t: np.ndarray) -> np.ndarray:
    """Cross-product matrix [t]x (3, 3) of a 3-vector."""
    return np.array([[0.0, -t[2], t[1]], [t[2], 0.0, -t[0]], [-t[1], t[0], 0.0]])
