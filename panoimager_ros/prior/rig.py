"""Rigid-rig snapping and scale / gauge alignment for learned prior backends.

The ``N_v`` charts of one panorama share one optical centre and have known
relative rotations ``pano_from_chart`` (see :mod:`panoimager_ros.geometry.charts`).
A learned multi-view model (DA3, VGGT) predicts every chart's pose on its own;
:func:`snap_to_rig` projects those predictions back onto the rigid rig:

* the panorama centre is the (weighted) mean of the predicted chart centres;
* the panorama rotation is the chordal mean of ``R_world_from_chart @ pano_from_chart^T``
  (each chart's vote for ``R_world_from_pano``), optionally re-weighted (Cauchy)
  so that a few wild charts do not drag the mean;
* every chart pose is rebuilt as ``world_from_pano @ [pano_from_chart | 0]``.

Poses: 4x4 float64; ``cam_from_world`` maps world -> camera (OpenCV optical).

The gauge helpers re-express a whole prior in a new world frame by a
similarity ``x_new = s R x + t`` (:func:`apply_world_sim3`), e.g. to put
panorama 0 at the origin with the first baseline of length 1
(:func:`gauge_first_pano`) or to align to reference centres
(:func:`align_scale`, Umeyama).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from panoimager_ros.core.errors import InputError
from panoimager_ros.core.types import Chart, ChartGeometry, PriorDiagnostics, PriorResult, ScaleKind
from panoimager_ros.geometry.se3 import (
    average_rotations,
    camera_center,
    invert_pose,
    make_pose,
    rotation_error_deg,
    umeyama,
)

_CAUCHY_DEG = 5.0  # Cauchy scale (deg) of the robust rotation re-weighting


@dataclass(eq=False)  # holds arrays: == is identity
class RigResiduals:
    """How far each independent chart prediction was from the snapped rig (parallel to the charts)."""

    rotation_deg: np.ndarray  # (n_charts,) angle between predicted and snapped chart rotation (deg)
    centre_offset: np.ndarray  # (n_charts,) distance of the predicted chart centre from the rig centre (world units)

    def per_pano_summary(self, charts: list[Chart]) -> list[str]:
        """One line per panorama: median rotation / centre residual."""
        out = []
        for p in sorted({c.pano_index for c in charts}):
            idx = [i for i, c in enumerate(charts) if c.pano_index == p]
            out.append(f"pano {p}: median rot {np.median(self.rotation_deg[idx]):.2f} deg, "
                       f"median centre offset {np.median(self.centre_offset[idx]):.3g}")
        return out


@dataclass(eq=False)  # holds arrays: == is identity
class Sim3:
    """World similarity ``x_new = scale * rotation @ x + translation``."""

    scale: float  # > 0
    rotation: np.ndarray  # (3, 3)
    translation: np.ndarray  # (3,)

    @staticmethod
    def identity() -> Sim3:
        """The identity Sim(3)."""
        return Sim3(1.0, np.eye(3), np.zeros(3))


def pano_groups(charts: list[Chart]) -> list[list[int]]:
    """Chart indices per panorama; ``pano_index`` values must be exactly 0 .. P-1."""
    if not charts:
        raise InputError("charts", "expected at least one chart")
    indices = sorted({int(c.pano_index) for c in charts})
    if indices != list(range(len(indices))):
        raise InputError("charts", f"expected pano_index values 0..P-1 with no gap, got {indices}")
    groups: list[list[int]] = [[] for _ in indices]
    for i, c in enumerate(charts):
        groups[int(c.pano_index)].append(i)
    return groups


def check_pano_count(panoramas: list, charts: list[Chart]) -> list[list[int]]:
    """:func:`pano_groups`, checked against the number of panoramas."""
    groups = pano_groups(charts)
    if len(groups) != len(panoramas):
        raise InputError("charts", f"expected charts of {len(panoramas)} panoramas, got charts of {len(groups)}")
    return groups


def _check_poses(cam_from_worlds: list[np.ndarray], charts: list[Chart]) -> list[np.ndarray]:
    if len(cam_from_worlds) != len(charts):
        raise InputError("cam_from_worlds", f"expected one pose per chart ({len(charts)}), got {len(cam_from_worlds)}")
    out = []
    for i, p in enumerate(cam_from_worlds):
        p = np.asarray(p, dtype=np.float64)
        if p.shape != (4, 4) or not np.all(np.isfinite(p)):
            raise InputError(f"cam_from_world of chart {i}", f"expected a finite (4, 4) pose, got shape {p.shape}")
        out.append(p)
    return out


def _robust_rotation_mean(votes: np.ndarray, weights: np.ndarray, iters: int) -> np.ndarray:
    """Chordal mean of (n, 3, 3) rotation votes with Cauchy re-weighting."""
    r = average_rotations(votes, weights)
    for _ in range(iters):
        err = np.array([rotation_error_deg(r, v) for v in votes])
        w = weights / (1.0 + (err / _CAUCHY_DEG) ** 2)
        if w.sum() <= 0:
            break
        r = average_rotations(votes, w)
    return r


def snap_to_rig(
    cam_from_worlds: list[np.ndarray],  # per chart (4, 4) predicted cam_from_world
    charts: list[Chart],  # parallel; pano_index 0..P-1, pano_from_chart known
    weights: np.ndarray | None = None,  # (n_charts,) >= 0, e.g. mean depth confidence; None = uniform
    robust_iters: int = 3,  # Cauchy re-weighting rounds of the rotation mean (0 = plain chordal mean)
) -> tuple[list[np.ndarray], list[np.ndarray], RigResiduals]:
    """Snap independent chart poses onto each panorama's rigid rig.

    Returns ``(pano_world_from_cam, snapped cam_from_worlds, residuals)``:
    ``pano_world_from_cam[p]`` (4, 4) is world_from_cam of panorama ``p``'s optical frame and
    each snapped chart pose is ``inverse(pano_world_from_cam[p] @ [pano_from_chart | 0])``.
    """
    poses = _check_poses(cam_from_worlds, charts)
    w_all = np.ones(len(charts)) if weights is None else np.asarray(weights, dtype=np.float64).reshape(-1)
    if w_all.shape != (len(charts),) or np.any(~np.isfinite(w_all)) or np.any(w_all < 0):
        raise InputError("weights", f"expected {len(charts)} finite non-negative weights, got shape {w_all.shape}")
    pano_poses: list[np.ndarray] = []
    snapped: list[np.ndarray] = [np.eye(4)] * len(charts)
    rot_res = np.zeros(len(charts))
    ctr_res = np.zeros(len(charts))
    for group in pano_groups(charts):
        w = w_all[group] if w_all[group].sum() > 0 else np.ones(len(group))
        world_from_chart = [invert_pose(poses[i]) for i in group]
        votes = np.stack([wc[:3, :3] @ charts[i].pano_from_chart.T for wc, i in zip(world_from_chart, group)])
        r_world_from_pano = _robust_rotation_mean(votes, w, robust_iters)
        centres = np.stack([wc[:3, 3] for wc in world_from_chart])
        centre = (w[:, None] * centres).sum(0) / w.sum()
        world_from_pano = make_pose(r_world_from_pano, centre)
        pano_poses.append(world_from_pano)
        for k, i in enumerate(group):
            wc = make_pose(r_world_from_pano @ charts[i].pano_from_chart, centre)
            snapped[i] = invert_pose(wc)
            rot_res[i] = rotation_error_deg(world_from_chart[k][:3, :3], wc[:3, :3])
            ctr_res[i] = float(np.linalg.norm(centres[k] - centre))
    return pano_poses, snapped, RigResiduals(rot_res, ctr_res)


def chart_cam_from_world(world_from_pano: np.ndarray, pano_from_chart: np.ndarray) -> np.ndarray:
    """(4, 4) cam_from_world of a chart: ``inverse(world_from_pano @ [pano_from_chart | 0])``."""
    return invert_pose(np.asarray(world_from_pano, dtype=np.float64) @ make_pose(pano_from_chart, np.zeros(3)))


# ------------------------------------------------------------ scale / gauge

def apply_world_sim3(sim: Sim3, cam_from_world: np.ndarray) -> np.ndarray:
    """cam_from_world in the old world -> in the new world ``x_new = s R x + t`` (same camera, scaled units)."""
    world_from_cam = invert_pose(np.asarray(cam_from_world, dtype=np.float64))
    new = make_pose(sim.rotation @ world_from_cam[:3, :3],
                    sim.scale * sim.rotation @ world_from_cam[:3, 3] + sim.translation)
    return invert_pose(new)


def apply_world_sim3_to_world_from_cam(sim: Sim3, world_from_cam: np.ndarray) -> np.ndarray:
    """world_from_cam in the old world -> in the new world ``x_new = s R x + t``."""
    return invert_pose(apply_world_sim3(sim, invert_pose(np.asarray(world_from_cam, dtype=np.float64))))


def gauge_first_pano(pano_world_from_cam: list[np.ndarray], unit_baseline: bool) -> tuple[Sim3, bool]:
    """Similarity that puts panorama 0 at the origin (identity pose) and, if asked, ``|c_1 - c_0| = 1``.

    Returns ``(sim, scaled)``; ``scaled`` is False when the scale was left alone (one panorama,
    a zero first baseline, or ``unit_baseline`` False).
    """
    w0 = np.asarray(pano_world_from_cam[0], dtype=np.float64)
    r = w0[:3, :3].T
    s = 1.0
    scaled = False
    if unit_baseline and len(pano_world_from_cam) > 1:
        baseline = float(np.linalg.norm(pano_world_from_cam[1][:3, 3] - w0[:3, 3]))
        if baseline > 1e-9:
            s, scaled = 1.0 / baseline, True
    return Sim3(s, r, -s * r @ w0[:3, 3]), scaled


def align_scale(
    src_centres: np.ndarray,  # (N, 3) camera centres in the prior's world
    dst_centres: np.ndarray,  # (N, 3) the same centres in the reference world
    with_rotation: bool = True,  # full Sim(3) (Umeyama); False: scale + translation only
) -> Sim3:
    """Least-squares world similarity with ``dst ~= s R src + t``.

    N >= 3 non-collinear centres pin down a Sim(3); with N == 2 (or ``with_rotation`` False)
    only scale and translation are estimated (R = I). One centre gives a translation only.
    """
    src = np.asarray(src_centres, dtype=np.float64).reshape(-1, 3)
    dst = np.asarray(dst_centres, dtype=np.float64).reshape(-1, 3)
    if src.shape != dst.shape or len(src) == 0:
        raise InputError("align_scale", f"expected two equal non-empty (N, 3) arrays, got {src.shape}, {dst.shape}")
    if with_rotation and len(src) >= 3:
        s, r, t = umeyama(src, dst, with_scale=True)
        return Sim3(float(s), r, t)
    mu_s, mu_d = src.mean(0), dst.mean(0)
    var = float(((src - mu_s) ** 2).sum())
    s = float(np.sqrt(((dst - mu_d) ** 2).sum() / var)) if var > 1e-18 else 1.0
    return Sim3(s, np.eye(3), mu_d - s * mu_s)


def depth_scale(
    pred_depth: np.ndarray,  # (...,) predicted depth, 0 = unknown
    ref_depth: np.ndarray,  # (...,) reference depth (same shape), 0 = unknown
) -> float:
    """Robust scale ``s`` with ``ref ~= s * pred``: median of the per-pixel ratios where both are valid."""
    p = np.asarray(pred_depth, dtype=np.float64)
    r = np.asarray(ref_depth, dtype=np.float64)
    if p.shape != r.shape:
        raise InputError("depth_scale", f"expected equal shapes, got {p.shape} and {r.shape}")
    ok = np.isfinite(p) & np.isfinite(r) & (p > 0) & (r > 0)
    if not ok.any():
        raise InputError("depth_scale", "expected at least one pixel valid in both depth maps")
    return float(np.median(r[ok] / p[ok]))


def centres_of(cam_from_worlds: list[np.ndarray]) -> np.ndarray:
    """(N, 3) camera centres of a list of cam_from_world poses."""
    return np.stack([camera_center(np.asarray(p, dtype=np.float64)) for p in cam_from_worlds])


# ------------------------------------------------- learned-backend assembly

_RIG_WARN_DEG = 10.0  # warn when a panorama's median rig rotation residual exceeds this (deg)


def _check_maps(name: str, maps: list[np.ndarray], charts: list[Chart]) -> list[np.ndarray]:
    if len(maps) != len(charts):
        raise InputError(name, f"expected one map per chart ({len(charts)}), got {len(maps)}")
    out = []
    for i, (m, c) in enumerate(zip(maps, charts)):
        m = np.asarray(m, dtype=np.float32)
        if m.shape != c.image.shape[:2]:
            raise InputError(f"{name} of chart {i}", f"expected shape {c.image.shape[:2]}, got {m.shape}")
        out.append(m)
    return out


def assemble_learned_result(
    charts: list[Chart],
    cam_from_worlds: list[np.ndarray],  # per chart (4, 4) predicted cam_from_world (any world frame)
    depths: list[np.ndarray],  # per chart (h, w) z-depth in the predicted world's units, 0 = unknown
    confidences: list[np.ndarray],  # per chart (h, w) in [0, 1]
    scale: ScaleKind,  # METRIC keeps the units; UP_TO_SCALE fixes the first baseline to 1
    backend: str,  # backend name, for diagnostics
) -> PriorResult:
    """Snap per-chart predictions to the rigs, fix the gauge (panorama 0 = world origin) and pack a PriorResult."""
    depths = _check_maps("depth", depths, charts)
    confs = [np.clip(np.nan_to_num(c, nan=0.0), 0.0, 1.0) for c in _check_maps("confidence", confidences, charts)]
    weights = np.array([float(c[d > 0].mean()) if (d > 0).any() else 0.0 for c, d in zip(confs, depths)])
    panos, snapped, res = snap_to_rig(cam_from_worlds, charts, weights=weights)
    sim, scaled = gauge_first_pano(panos, unit_baseline=scale is ScaleKind.UP_TO_SCALE)
    geoms = [
        ChartGeometry(
            cam_from_world=apply_world_sim3(sim, p),
            K=np.asarray(c.K, dtype=np.float64).copy(),
            depth=(np.where(d > 0, d, 0.0) * sim.scale).astype(np.float32),
            confidence=np.where(d > 0, cf, 0.0).astype(np.float32),
        )
        for p, c, d, cf in zip(snapped, charts, depths, confs)
    ]
    diag = PriorDiagnostics()
    diag.extra.update(backend=backend, rig_rotation_deg=res.rotation_deg.tolist(),
                      rig_centre_offset=res.centre_offset.tolist(), world_scale=sim.scale,
                      rig_summary=res.per_pano_summary(charts))
    for p, group in enumerate(pano_groups(charts)):
        med = float(np.median(res.rotation_deg[group]))
        if med > _RIG_WARN_DEG:
            diag.warnings.append(f"{backend}: pano {p} charts disagree with the rig (median {med:.1f} deg)")
    if scale is ScaleKind.UP_TO_SCALE and not scaled:
        diag.warnings.append(f"{backend}: scale left in model units (no usable first baseline)")
    return PriorResult(
        charts=geoms,
        pano_world_from_cam=[apply_world_sim3_to_world_from_cam(sim, w) for w in panos],
        scale=scale,
        diagnostics=diag,
    )
