"""Geometry metrics of the benchmark: prior / rendered depth error, E_reproj and free-space IoU.

Definitions (the lead copies these into BENCHMARKS.md):

* **Depth error** — AbsRel = mean |d - d_gt| / d_gt and delta<1.25 = fraction with
  max(d / d_gt, d_gt / d) < 1.25, over the *confident* pixels of every chart (prior confidence
  >= ``splat.loss.depth_conf_threshold``, prior depth > 0, GT depth > 0); the estimate is
  multiplied by the alignment scale s first. *Confident fraction* = confident pixels / pixels
  with GT depth. The same AbsRel / delta are reported for the final model's rendered depth at the
  chart views (pixels with rendered alpha >= 0.5).
* **E_reproj** (after the paper's "multi-view depth reprojection error") — over ordered pairs
  (i, j) of evaluation views rendered at their ground-truth poses (after alignment, depth in
  metres): each pixel p of view i is back-projected with the rendered depth of i to a point X,
  X is projected into view j at the sub-pixel q with depth z_j(X), and the error is
  |z_j(X) - D_j(q)|, D_j the rendered depth of j sampled bilinearly in inverse depth (exact on
  planes) from 4 neighbours that hold a rendered depth (alpha >= 0.5) and lie within ``rel_tol``
  of each other (no depth edge). Only pixels that are mutually visible in the ground truth count
  (the GT surface point of p reprojects into j within ``rel_tol`` = 5 % of j's GT depth).
  E_reproj is the mean over all such pixels of all pairs, in metres; 0 for a multi-view
  consistent depth field.
* **Free-space IoU** — a voxel grid (``voxel`` = 0.1 m) over the bounds of the GT surface points
  seen from the evaluation viewpoints. A voxel is *observed empty* when a ray from a viewpoint
  passes through it before reaching its depth minus one voxel (samples every voxel / 2). The GT
  free space uses the GT ray depths (rays that hit nothing are free to the grid's edge); the
  reconstruction's uses the model's rendered ERP ray depths at the same (aligned) viewpoints
  (rays with alpha < 0.5 claim nothing). IoU = |F_gt ∩ F_rec| / |F_gt ∪ F_rec|; 1 = the same
  free space, floaters and holes lower it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from panoimager_ros.core.errors import InputError
from panoimager_ros.core.types import Chart, Panorama, PriorResult
from panoimager_ros.eval.metrics import depth_metrics
from panoimager_ros.geometry.pinhole import pixel_rays
from panoimager_ros.geometry.se3 import invert_pose, transform_points
from panoimager_ros.prior.rig import chart_cam_from_world
from panoimager_ros.synthetic.scenes import render_scene_pinhole

MIN_ALPHA = 0.5  # rendered pixels below this accumulated opacity carry no depth


def chart_gt_depths(panoramas: Sequence[Panorama], charts: Sequence[Chart], scene: object) -> list[np.ndarray]:
    """Ray-traced GT z-depth (h, w) float32 of every chart, at the GT pose of its panorama."""
    out = []
    for c in charts:
        pose = panoramas[c.pano_index].world_from_cam_gt
        if pose is None:
            raise InputError(f"panorama {c.pano_index}", "expected world_from_cam_gt for the depth metrics")
        h, w = c.image.shape[:2]
        _, z = render_scene_pinhole(scene, chart_cam_from_world(pose, c.pano_from_chart), c.K, h, w, 1)
        out.append(z)
    return out


def prior_depth_metrics(prior: PriorResult, gt_depths: Sequence[np.ndarray], scale: float,
                        conf_threshold: float) -> dict[str, float | None]:
    """AbsRel / delta<1.25 on confident prior pixels (depth x ``scale``) and the confident fraction."""
    preds, gts, conf_n, gt_n = [], [], 0, 0
    for geo, gt in zip(prior.charts, gt_depths):
        has_gt = gt > 0
        conf = has_gt & (geo.depth > 0) & (geo.confidence >= conf_threshold) & np.isfinite(geo.depth)
        gt_n += int(has_gt.sum())
        conf_n += int(conf.sum())
        preds.append(geo.depth[conf] * scale)
        gts.append(gt[conf])
    frac = conf_n / gt_n if gt_n else None
    if conf_n == 0:
        return {"depth_abs_rel": None, "depth_delta1": None, "depth_conf_frac": frac}
    m = depth_metrics(np.concatenate(preds), np.concatenate(gts))
    return {"depth_abs_rel": m.abs_rel, "depth_delta1": m.delta_1, "depth_conf_frac": frac}


def rendered_depth_metrics(depths: Sequence[np.ndarray], alphas: Sequence[np.ndarray],
                           gt_depths: Sequence[np.ndarray]) -> dict[str, float | None]:
    """AbsRel / delta<1.25 of rendered depths (GT metres) where alpha >= MIN_ALPHA, pooled over views."""
    p = np.concatenate([np.where(a >= MIN_ALPHA, d, 0.0).ravel() for d, a in zip(depths, alphas)])
    g = np.concatenate([np.asarray(x).ravel() for x in gt_depths])
    if not np.any((p > 0) & (g > 0)):
        return {"render_depth_abs_rel": None, "render_depth_delta1": None}
    m = depth_metrics(p, g)
    return {"render_depth_abs_rel": m.abs_rel, "render_depth_delta1": m.delta_1}


@dataclass
class DepthView:
    """What E_reproj needs of one view: its GT pose and intrinsics, GT and rendered z-depth (metres)."""

    cam_from_world: np.ndarray  # (4, 4) ground-truth world
    K: np.ndarray  # (3, 3)
    depth_gt: np.ndarray  # (h, w) z-depth, 0 = none
    depth: np.ndarray  # (h, w) rendered z-depth in GT metres, 0 = none
    alpha: np.ndarray  # (h, w) rendered opacity


def _project(points: np.ndarray, v: DepthView) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World points (M, 3) -> (sub-pixel u, v, z) in view v; u = v = -1 behind the camera."""
    cam = transform_points(v.cam_from_world, points)
    z = cam[:, 2]
    front = z > 1e-6
    zs = np.where(front, z, 1.0)
    u = np.where(front, v.K[0, 0] * cam[:, 0] / zs + v.K[0, 1] * cam[:, 1] / zs + v.K[0, 2], -1.0)
    r = np.where(front, v.K[1, 1] * cam[:, 1] / zs + v.K[1, 2], -1.0)
    return u, r, z


def sample_depth(depth: np.ndarray, valid: np.ndarray, u: np.ndarray, v: np.ndarray,
                 rel_tol: float) -> tuple[np.ndarray, np.ndarray]:
    """z-depth at sub-pixel (u, v): bilinear in inverse depth (exact on planes), (M,) values and ok mask.

    ``ok`` needs the 4 neighbours inside, ``valid`` and within ``rel_tol`` of each other (no depth edge).
    """
    h, w = depth.shape
    u0, v0 = np.floor(u).astype(np.int64), np.floor(v).astype(np.int64)
    ok = (u0 >= 0) & (v0 >= 0) & (u0 + 1 < w) & (v0 + 1 < h)
    uc, vc = np.where(ok, u0, 0), np.where(ok, v0, 0)
    corners = [(vc, uc), (vc, uc + 1), (vc + 1, uc), (vc + 1, uc + 1)]
    d = np.stack([depth[a, b] for a, b in corners], 1).astype(np.float64)  # (M, 4)
    ok &= np.all(np.stack([valid[a, b] for a, b in corners], 1), 1) & np.all(d > 0, 1)
    ok &= d.max(1) <= (1.0 + rel_tol) * np.where(ok, d.min(1), 1.0)
    fu, fv = u - u0, v - v0
    wts = np.stack([(1 - fu) * (1 - fv), fu * (1 - fv), (1 - fu) * fv, fu * fv], 1)
    inv = np.sum(wts / np.where(d > 0, d, 1.0), 1)
    return np.where(ok, 1.0 / np.maximum(inv, 1e-12), 0.0), ok


def _points(v: DepthView, depth: np.ndarray, keep: np.ndarray) -> np.ndarray:
    h, w = depth.shape
    cam = pixel_rays(v.K, h, w)[keep] * depth[keep][:, None]
    return transform_points(invert_pose(v.cam_from_world), cam)


def mutual_visibility(vi: DepthView, vj: DepthView, keep: np.ndarray, rel_tol: float) -> np.ndarray:
    """Of the pixels ``keep`` of vi, those whose GT surface point is seen by vj (GT depth within rel_tol)."""
    u, r, z = _project(_points(vi, vi.depth_gt, keep), vj)
    dj, ok = sample_depth(vj.depth_gt, vj.depth_gt > 0, u, r, rel_tol)
    return ok & (np.abs(z - dj) < rel_tol * dj)


def pair_reprojection_errors(vi: DepthView, vj: DepthView, rel_tol: float = 0.05) -> np.ndarray:
    """Per-pixel |z_j(X_i) - D_j(q)| (metres) of the pixels of vi counted by E_reproj (see module doc)."""
    keep = (vi.depth_gt > 0) & (vi.depth > 0) & (vi.alpha >= MIN_ALPHA)
    if not keep.any():
        return np.zeros(0)
    seen = mutual_visibility(vi, vj, keep, rel_tol)
    u, r, z = _project(_points(vi, vi.depth, keep), vj)
    dj, ok = sample_depth(vj.depth, (vj.depth > 0) & (vj.alpha >= MIN_ALPHA), u, r, rel_tol)
    ok &= seen
    return np.abs(z[ok] - dj[ok])


def overlapping_pairs(views: Sequence[DepthView], subset: Sequence[int] | None = None, max_pairs: int = 48,
                      min_overlap: float = 0.05, seed: int = 0, probe: int = 200) -> list[tuple[int, int]]:
    """Ordered pairs (i, j), i in ``subset`` (default all), whose GT mutual visibility exceeds ``min_overlap``.

    Overlap is estimated on ``probe`` random pixels of i; at most ``max_pairs`` pairs are drawn (seeded).
    """
    rng = np.random.default_rng(seed)
    cand = []
    for i in (range(len(views)) if subset is None else subset):
        gt = views[i].depth_gt
        valid = np.flatnonzero(gt.ravel() > 0)
        if valid.size == 0:
            continue
        pick = np.zeros(gt.size, bool)
        pick[rng.choice(valid, min(probe, valid.size), replace=False)] = True
        keep = pick.reshape(gt.shape)
        for j in range(len(views)):
            if j != i and mutual_visibility(views[i], views[j], keep, 0.05).mean() >= min_overlap:
                cand.append((i, j))
    if len(cand) > max_pairs:
        cand = [cand[k] for k in sorted(rng.choice(len(cand), max_pairs, replace=False))]
    return cand


def reprojection_error(views: Sequence[DepthView], pairs: Sequence[tuple[int, int]],
                       rel_tol: float = 0.05) -> tuple[float | None, int]:
    """(E_reproj in metres or None when no pixel counts, number of pixels counted) over ``pairs``."""
    errs = [pair_reprojection_errors(views[i], views[j], rel_tol) for i, j in pairs]
    allerr = np.concatenate(errs) if errs else np.zeros(0)
    return (float(allerr.mean()) if allerr.size else None), int(allerr.size)


@dataclass
class VoxelGrid:
    """Axis-aligned voxels ``lo + voxel * index`` (GT world, metres)."""

    lo: np.ndarray  # (3,) min corner
    voxel: float  # edge length, metres
    shape: tuple[int, int, int]  # voxels along x, y, z

    @staticmethod
    def around(points: np.ndarray, voxel: float) -> VoxelGrid:
        """A grid covering points (M, 3) with one voxel of padding."""
        pts = np.asarray(points, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) == 0 or not voxel > 0:
            raise InputError("points/voxel", f"expected (M>0, 3) points and voxel > 0, got {pts.shape}, {voxel}")
        lo, hi = pts.min(0) - voxel, pts.max(0) + voxel
        shape = tuple(int(x) for x in np.ceil((hi - lo) / voxel).astype(int) + 1)
        return VoxelGrid(lo, float(voxel), shape)

    @property
    def diagonal(self) -> float:
        """Length of the grid's diagonal, scene units."""
        return float(np.linalg.norm(np.asarray(self.shape) * self.voxel))

    def indices(self, points: np.ndarray) -> np.ndarray:
        """Linear voxel indices of points (M, 3) inside the grid (others dropped)."""
        ijk = np.floor((points - self.lo) / self.voxel).astype(np.int64)
        ok = np.all((ijk >= 0) & (ijk < np.asarray(self.shape)), axis=1)
        ijk = ijk[ok]
        return (ijk[:, 0] * self.shape[1] + ijk[:, 1]) * self.shape[2] + ijk[:, 2]


def free_voxels(grid: VoxelGrid, origin: np.ndarray, dirs: np.ndarray, depth: np.ndarray) -> np.ndarray:
    """Unique voxel indices observed empty by unit rays dirs (N, 3) from origin (3,) up to depth (N,) - voxel.

    ``depth`` inf = free to the grid's edge; 0 / NaN = claims nothing.
    """
    d = np.nan_to_num(np.asarray(depth, dtype=np.float64), nan=0.0, posinf=grid.diagonal)
    d = np.minimum(d, grid.diagonal)
    stop = d - grid.voxel
    step = grid.voxel / 2
    n_steps = int(np.ceil(max(float(stop.max(initial=0.0)), 0.0) / step))
    if n_steps == 0:
        return np.zeros(0, np.int64)
    t = (np.arange(n_steps) + 0.5) * step  # (K,)
    ok = t[None, :] < stop[:, None]  # (N, K)
    rows, cols = np.nonzero(ok)
    pts = origin[None, :] + dirs[rows] * t[cols][:, None]
    return np.unique(grid.indices(pts))


def free_space_iou(origins: Sequence[np.ndarray], dirs: Sequence[np.ndarray], gt_depths: Sequence[np.ndarray],
                   pred_depths: Sequence[np.ndarray], voxel: float = 0.1) -> float | None:
    """Free-space IoU (see module doc) of viewpoints (3,) with unit world rays (N, 3) and ray depths (N,).

    ``pred_depths`` use 0 for rays without a rendered surface. None when the GT free space is empty.
    """
    hits = [o + dd[np.isfinite(g) & (g > 0)] * g[np.isfinite(g) & (g > 0), None]
            for o, dd, g in zip(origins, dirs, gt_depths)]
    grid = VoxelGrid.around(np.concatenate(hits + [np.asarray(origins)]), voxel)
    gt_free, pred_free = [], []
    for o, dd, g, p in zip(origins, dirs, gt_depths, pred_depths):
        g = np.where(np.isfinite(g) & (g > 0), g, np.inf)  # a GT miss is free to the edge
        gt_free.append(free_voxels(grid, np.asarray(o, np.float64), dd, g))
        pred_free.append(free_voxels(grid, np.asarray(o, np.float64), dd, p))
    a, b = np.unique(np.concatenate(gt_free)), np.unique(np.concatenate(pred_free))
    union = np.union1d(a, b).size
    return None if a.size == 0 else float(np.intersect1d(a, b).size / union)


def erp_world_rays(world_from_cam: np.ndarray, height: int) -> np.ndarray:
    """Unit world directions (H * 2H, 3) of an ERP camera's pixels (geometry/erp.py convention)."""
    from panoimager_ros.geometry.erp import erp_directions

    return erp_directions(height, 2 * height).reshape(-1, 3) @ np.asarray(world_from_cam)[:3, :3].T


def as_depth_views(rendered: Sequence[Any]) -> list[DepthView]:
    """eval_views.RenderedView list -> DepthView list."""
    return [DepthView(r.view.cam_from_world_gt, r.view.K, r.view.depth_gt, r.depth, r.alpha) for r in rendered]
