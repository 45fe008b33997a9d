"""PLY exporters of the Ω4 stage: 3D Gaussians (INRIA 3DGS layout) and coloured point clouds.

Gaussian PLY (binary little endian, one ``vertex`` element, float32 properties in this order):
``x y z nx ny nz f_dc_0..2 f_rest_0..(R-1) opacity scale_0..2 rot_0..3`` where

* ``nx ny nz`` are zeros (the INRIA files carry them, viewers ignore them);
* ``f_dc`` is the degree-0 SH coefficient per channel; an RGB colour ``c`` in [0, 1] is
  stored as ``(c - 0.5) / C0`` with ``C0 = 0.28209479177387814``;
* ``f_rest`` are the higher SH coefficients, CHANNEL-MAJOR as in INRIA's files
  (``f_rest_0..M-1`` = red coefficients 1..M, then green, then blue). Without ``sh_rest``
  ``pad_sh_degree`` zeros are written (default degree 3 -> 45 zeros, the layout the INRIA
  SIBR viewer requires); ``pad_sh_degree=0`` writes no f_rest at all;
* ``opacity`` is the logit, ``scale_*`` the natural log of the scales, ``rot_*`` the
  quaternion (w, x, y, z) (not necessarily normalised, as INRIA stores it).

Every write is atomic (temporary file in the target directory + ``os.replace``) and
non-finite values are refused with NumericalError before anything is written.
"""

from __future__ import annotations

import enum
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from plyfile import PlyData, PlyElement

from panoimager_ros.core.errors import InputError, NumericalError
from panoimager_ros.io.atomic import atomic_path

SH_C0 = 0.28209479177387814  # degree-0 real spherical harmonic
ArrayLike = Any  # numpy array or torch tensor (detached and copied to CPU)


class ColorKind(enum.Enum):
    """What the colours passed to the Gaussian PLY writer are."""

    RGB = "rgb"  # colours in [0, 1], converted to f_dc = (c - 0.5) / C0
    SH_DC = "sh_dc"  # already degree-0 SH coefficients, written as they are


@dataclass
class GaussianPly:
    """Gaussians read back from an INRIA-layout PLY (all float32 numpy)."""

    means: np.ndarray  # (N, 3)
    quats_wxyz: np.ndarray  # (N, 4)
    log_scales: np.ndarray  # (N, 3)
    opacity_logits: np.ndarray  # (N,)
    sh_dc: np.ndarray  # (N, 3)
    sh_rest: np.ndarray | None  # (N, M, 3) coefficient-major like INRIA's _features_rest, None if absent

    @property
    def colors(self) -> np.ndarray:  # (N, 3)
        """RGB of the degree-0 term, 0.5 + C0 * f_dc (not clipped)."""
        return self.sh_dc * SH_C0 + 0.5


def _as_numpy(x: ArrayLike, name: str, shape: tuple[int, ...]) -> np.ndarray:
    """float32 numpy copy of a numpy array / torch tensor, shape checked (-1 = any)."""
    if hasattr(x, "detach"):
        x = x.detach().cpu().numpy()
    a = np.asarray(x, dtype=np.float32)
    if a.ndim != len(shape) or any(s not in (-1, d) for s, d in zip(shape, a.shape)):
        raise InputError(name, f"expected shape {shape} (-1 = any), got {a.shape}")
    return a


def _check_finite(arrays: dict[str, np.ndarray], path: Path) -> None:
    for name, a in arrays.items():
        bad = ~np.isfinite(a)
        if bad.any():
            raise NumericalError(f"write_gaussians_ply({path.name})",
                                 f"{int(bad.sum())} non-finite values in '{name}'")


def _atomic_write_ply(path: str | Path, element: PlyElement) -> Path:
    """Write one element as binary little-endian PLY through a temp file + os.replace."""
    path = Path(path)
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            PlyData([element], text=False, byte_order="<").write(f)
            f.flush()
            os.fsync(f.fileno())
    return path


def _sh_rest_columns(sh_rest: ArrayLike | None, n: int, pad_sh_degree: int) -> np.ndarray:
    """(N, 3 M) channel-major f_rest columns."""
    if sh_rest is None:
        if pad_sh_degree < 0:
            raise InputError("pad_sh_degree", f"expected >= 0, got {pad_sh_degree}")
        return np.zeros((n, 3 * ((pad_sh_degree + 1) ** 2 - 1)), dtype=np.float32)
    rest = _as_numpy(sh_rest, "sh_rest", (n, -1, 3))
    return rest.transpose(0, 2, 1).reshape(n, -1)


def write_gaussians_ply(
    path: str | Path,
    means: ArrayLike,  # (N, 3) world
    quats_wxyz: ArrayLike,  # (N, 4)
    log_scales: ArrayLike,  # (N, 3) natural log of the scales
    opacity_logits: ArrayLike,  # (N,) logit of the opacity
    colors_or_sh_dc: ArrayLike,  # (N, 3) RGB in [0, 1] or SH DC, see color_kind
    sh_rest: ArrayLike | None = None,  # (N, M, 3) higher SH coefficients (coefficient, channel)
    color_kind: ColorKind = ColorKind.RGB,
    pad_sh_degree: int = 3,  # zeros written for f_rest when sh_rest is None (0 = no f_rest)
) -> Path:
    """Write Gaussians in the INRIA 3DGS PLY layout (see the module docstring); returns the path."""
    path = Path(path)
    xyz = _as_numpy(means, "means", (-1, 3))
    n = xyz.shape[0]
    cols = _as_numpy(colors_or_sh_dc, "colors_or_sh_dc", (n, 3))
    arrays = {
        "means": xyz,
        "f_dc": (cols - 0.5) / SH_C0 if color_kind is ColorKind.RGB else cols,
        "f_rest": _sh_rest_columns(sh_rest, n, pad_sh_degree),
        "opacity_logits": _as_numpy(opacity_logits, "opacity_logits", (n,)),
        "log_scales": _as_numpy(log_scales, "log_scales", (n, 3)),
        "quats_wxyz": _as_numpy(quats_wxyz, "quats_wxyz", (n, 4)),
    }
    _check_finite(arrays, path)
    names = ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"]
    names += [f"f_rest_{i}" for i in range(arrays["f_rest"].shape[1])]
    names += ["opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"]
    columns = np.concatenate([xyz, np.zeros((n, 3), np.float32), arrays["f_dc"], arrays["f_rest"],
                              arrays["opacity_logits"][:, None], arrays["log_scales"], arrays["quats_wxyz"]], axis=1)
    data = np.empty(n, dtype=[(name, "<f4") for name in names])
    for i, name in enumerate(names):
        data[name] = columns[:, i]
    return _atomic_write_ply(path, PlyElement.describe(data, "vertex"))


def read_gaussians_ply(path: str | Path) -> GaussianPly:
    """Read an INRIA-layout Gaussian PLY (ours or another tool's)."""
    v = PlyData.read(str(path))["vertex"]
    props = [p.name for p in v.properties]
    need = ["x", "y", "z", "f_dc_0", "f_dc_1", "f_dc_2", "opacity"] + [f"scale_{i}" for i in range(3)]
    missing = [p for p in need + [f"rot_{i}" for i in range(4)] if p not in props]
    if missing:
        raise InputError(str(path), f"expected an INRIA Gaussian PLY, missing properties {missing}")

    def cols(names: list[str]) -> np.ndarray:
        return np.stack([np.asarray(v[nm], dtype=np.float32) for nm in names], axis=1)

    n_rest = sum(1 for p in props if p.startswith("f_rest_"))
    rest = None
    if n_rest:
        flat = cols([f"f_rest_{i}" for i in range(n_rest)])
        rest = flat.reshape(len(flat), 3, n_rest // 3).transpose(0, 2, 1).copy()
    return GaussianPly(
        means=cols(["x", "y", "z"]),
        quats_wxyz=cols([f"rot_{i}" for i in range(4)]),
        log_scales=cols([f"scale_{i}" for i in range(3)]),
        opacity_logits=np.asarray(v["opacity"], dtype=np.float32),
        sh_dc=cols(["f_dc_0", "f_dc_1", "f_dc_2"]),
        sh_rest=rest,
    )


def write_cloud_ply(path: str | Path, xyz: ArrayLike, rgb: ArrayLike) -> Path:  # (N, 3), (N, 3) uint8
    """Coloured point cloud: float32 x y z + uint8 red green blue, binary little endian, atomic."""
    path = Path(path)
    pts = _as_numpy(xyz, "xyz", (-1, 3))
    if hasattr(rgb, "detach"):
        rgb = rgb.detach().cpu().numpy()
    col = np.asarray(rgb)
    if col.shape != pts.shape or col.dtype != np.uint8:
        raise InputError("rgb", f"expected uint8 of shape {pts.shape}, got {col.dtype} {col.shape}")
    if not np.isfinite(pts).all():
        raise NumericalError(f"write_cloud_ply({path.name})", f"{int((~np.isfinite(pts)).sum())} non-finite xyz")
    data = np.empty(len(pts), dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"),
                                     ("red", "u1"), ("green", "u1"), ("blue", "u1")])
    for i, name in enumerate(("x", "y", "z")):
        data[name] = pts[:, i]
    for i, name in enumerate(("red", "green", "blue")):
        data[name] = col[:, i]
    return _atomic_write_ply(path, PlyElement.describe(data, "vertex"))


def read_cloud_ply(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """(xyz (N, 3) float32, rgb (N, 3) uint8) of a coloured point-cloud PLY."""
    v = PlyData.read(str(path))["vertex"]
    xyz = np.stack([np.asarray(v[c], dtype=np.float32) for c in ("x", "y", "z")], axis=1)
    rgb = np.stack([np.asarray(v[c], dtype=np.uint8) for c in ("red", "green", "blue")], axis=1)
    return xyz, rgb
