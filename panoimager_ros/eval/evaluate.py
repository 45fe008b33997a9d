"""All metrics of one reconstruction of a ground-truth capture (:func:`evaluate_result`).

Metric keys of the returned row (None = not applicable / not computable here):

* trajectory — ``rot_err_deg`` (mean angle between estimated and GT relative rotations over all
  panorama pairs, gauge free), ``ate_rmse_m`` / ``ate_scale`` (after the Sim(3) of
  :func:`~panoimager_ros.eval.eval_views.align_trajectory`), ``rpe_trans_m`` / ``rpe_rot_deg``
  (consecutive pairs, estimate scaled by s), ``align`` (how it was aligned);
* depth — see :mod:`panoimager_ros.eval.eval_geometry` (``depth_*``, ``render_depth_*``);
* appearance — ``vis_*``: the model rendered at every captured chart view vs the input chart
  (pixels cut from the panorama); ``ho_*``: pinhole views at the SceneCapture.held_out poses
  (20-40 cm from the inputs, every chart direction) vs GT renders; ``nv_*``: the paper's
  non-visible protocol, the held-out views whose warp coverage from every single input is
  < 35 % (``nv_count`` of ``ho_count``); PSNR is the mean per-view PSNR (capped at
  PSNR_CAP_DB), SSIM the mean SSIM, LPIPS (AlexNet) when eval/lpips.py is usable;
* geometry proxies — ``e_reproj_m`` / ``nv_e_reproj_m`` and ``free_iou`` (definitions in
  eval_geometry).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from panoimager_ros.core.types import ScaleKind
from panoimager_ros.eval import eval_geometry as eg
from panoimager_ros.eval.eval_views import (
    Alignment,
    EvalView,
    LpipsFn,
    RenderedView,
    ViewRenderer,
    align_trajectory,
    held_out_views,
    render_eval_views,
)
from panoimager_ros.eval.metrics import psnr, rotation_error_deg, rpe, ssim
from panoimager_ros.synthetic.scenes import render_scene_erp

PSNR_CAP_DB = 100.0  # a (near-)perfect view scores this instead of inf
ROTATION_SPREAD_M = 0.05  # GT centres with an RMS spread below this count as a pure rotation


@dataclass
class EvalOptions:
    """Knobs of the evaluation (not of the pipeline)."""

    free_space_height: int = 32  # ERP height of the free-space rays at each held-out viewpoint
    voxel: float = 0.1  # free-space voxel edge, metres
    reproj_pairs: int = 48  # at most this many view pairs for E_reproj
    held_out_directions: tuple[int, ...] | None = None  # chart directions per held-out pose (None: all)
    plots: bool = True  # write the trajectory / error-map PNGs


def _spread(points: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum((points - points.mean(0)) ** 2, axis=1))))


def _depth_ratio(prior: Any, gt_depths: Sequence[np.ndarray], conf_threshold: float) -> float | None:
    """Median GT / prior depth on confident pixels (the scale of an up-to-scale prior), or None."""
    ratios = [gt[m] / geo.depth[m] for geo, gt in zip(prior.charts, gt_depths)
              for m in [(gt > 0) & (geo.depth > 0) & (geo.confidence >= conf_threshold)] if m.any()]
    return float(np.median(np.concatenate(ratios))) if ratios else None


def trajectory_metrics(est: Sequence[np.ndarray], gt: Sequence[np.ndarray], rotation_only: bool,
                       depth_scale: float | None = None) -> tuple[dict[str, Any], Alignment]:
    """Rotation error, ATE and RPE of world_from_cam lists (see module doc) and the alignment."""
    al = align_trajectory(est, gt, rotation_only, depth_scale)
    s, r, t = al.gt_from_est.scale, al.gt_from_est.rotation, al.gt_from_est.translation
    ce = np.array([p[:3, 3] for p in est])
    cg = np.array([p[:3, 3] for p in gt])
    err = np.linalg.norm(s * ce @ np.asarray(r).T + t - cg, axis=1)
    row: dict[str, Any] = {
        "rot_err_deg": float(np.mean(rotation_error_deg(est, gt))) if len(est) > 1 else None,
        "ate_rmse_m": float(np.sqrt(np.mean(err ** 2))), "ate_scale": float(s),
        "align": al.note or "sim3",
    }
    if len(est) > 1:
        rp = rpe(est, gt, delta=1, scale=s)
        row.update(rpe_trans_m=rp.trans_rmse, rpe_rot_deg=rp.rot_rmse_deg)
    return row, al


def image_scores(gts: Sequence[np.ndarray], renders: Sequence[np.ndarray], masks: Sequence[np.ndarray | None],
                 lpips_fn: LpipsFn | None, prefix: str) -> dict[str, float | None]:
    """Mean PSNR (capped) / SSIM / LPIPS of GT uint8 (h, w, 3) vs renders float [0, 1] (h, w, 3)."""
    if not gts:
        return {f"{prefix}_psnr": None, f"{prefix}_ssim": None, f"{prefix}_lpips": None}
    ps, ss, ls = [], [], []
    for g, r, m in zip(gts, renders, masks):
        gf = g.astype(np.float64) / 255.0
        use = None if m is None or m.all() else m
        if use is not None and not use.any():
            continue
        ps.append(min(psnr(gf, r, mask=use, data_range=1.0), PSNR_CAP_DB))
        ss.append(ssim(gf, r, data_range=1.0, mask=use))
        if lpips_fn is not None:
            ls.append(lpips_fn(gf.astype(np.float32), np.clip(np.asarray(r, np.float32), 0.0, 1.0)))
    lp = float(np.mean(ls)) if ls else None
    return {f"{prefix}_psnr": float(np.mean(ps)) if ps else None, f"{prefix}_ssim": float(np.mean(ss)) if ss else None,
            f"{prefix}_lpips": lp if lp is not None and np.isfinite(lp) else None}


def visible_metrics(result: Any, renderer: ViewRenderer, align: Alignment, gt_depths: Sequence[np.ndarray],
                    lpips_fn: LpipsFn | None) -> tuple[dict[str, Any], list[tuple[Any, ...]]]:
    """Renders at the captured chart views (est frame) vs the input charts, and their depth vs GT."""
    renders = []
    for chart, geo in zip(result.charts, result.prior.charts):
        h, w = chart.image.shape[:2]
        rgb, depth, alpha = renderer.pinhole(geo.cam_from_world, geo.K, w, h)
        renders.append((np.clip(rgb, 0, 1), depth * align.gt_from_est.scale, alpha))
    row: dict[str, Any] = image_scores([c.image for c in result.charts], [r[0] for r in renders],
                                       [c.valid for c in result.charts], lpips_fn, "vis")
    row.update(eg.rendered_depth_metrics([r[1] for r in renders], [r[2] for r in renders], gt_depths))
    return row, renders


def held_out_metrics(rendered: Sequence[RenderedView], opts: EvalOptions, lpips_fn: LpipsFn | None,
                     seed: int = 0) -> dict[str, Any]:
    """ho_* over all held-out views, nv_* over the non-visible ones, E_reproj on both."""
    nv = [i for i, r in enumerate(rendered) if r.view.nonvisible]
    cov = [r.view.coverage for r in rendered]
    row: dict[str, Any] = {"ho_count": len(rendered), "nv_count": len(nv),
                           "ho_coverage_mean": float(np.mean(cov)) if cov else None,
                           "ho_coverage_min": float(np.min(cov)) if cov else None}
    for prefix, idx in (("ho", range(len(rendered))), ("nv", nv)):
        sel = [rendered[i] for i in idx]
        row.update(image_scores([r.view.rgb_gt for r in sel], [r.rgb for r in sel], [None] * len(sel), lpips_fn,
                                prefix))
    dviews = eg.as_depth_views(rendered)
    for key, subset in (("e_reproj_m", None), ("nv_e_reproj_m", nv)):
        if subset is not None and not subset:
            row[key] = None
            continue
        pairs = eg.overlapping_pairs(dviews, subset, max_pairs=opts.reproj_pairs, seed=seed)
        row[key], _ = eg.reprojection_error(dviews, pairs)
    return row


def free_space_metric(capture: Any, renderer: ViewRenderer, align: Alignment, opts: EvalOptions) -> float | None:
    """Free-space IoU at the held-out viewpoints (ERP rays, height ``opts.free_space_height``)."""
    h = opts.free_space_height
    origins, dirs, gts, preds = [], [], [], []
    for pose in capture.held_out:
        _, d_gt = render_scene_erp(capture.scene, pose, h, 2 * h, 1)
        _, d, a = renderer.erp(align.est_pose(pose), h)
        origins.append(np.asarray(pose)[:3, 3])
        dirs.append(eg.erp_world_rays(pose, h))
        gts.append(d_gt.reshape(-1).astype(np.float64))
        preds.append(np.where(a >= eg.MIN_ALPHA, d * align.gt_from_est.scale, 0.0).reshape(-1))
    return eg.free_space_iou(origins, dirs, gts, preds, opts.voxel) if origins else None


def evaluate_result(capture: Any, result: Any, cfg: Any, renderer: ViewRenderer,
                    views: Sequence[EvalView] | None = None, opts: EvalOptions | None = None,
                    lpips_fn: LpipsFn | None = None, out_dir: Path | None = None,
                    tag: str = "run") -> dict[str, Any]:
    """Every metric of one reconstruction (``result``: its panoramas, charts, prior) seen by ``renderer``.

    ``views``: precomputed held_out_views of the capture (built from cfg.charts when None).
    With ``out_dir``, writes traj/<tag>_{est,gt}.tum and plots/<tag>_*.png.
    """
    opts = opts or EvalOptions()
    prior = result.prior
    conf_thr = cfg.splat.loss.depth_conf_threshold
    gt_depths = eg.chart_gt_depths(result.panoramas, result.charts, capture.scene)
    est = [np.asarray(p, np.float64) for p in prior.pano_world_from_cam]
    gt = [np.asarray(p.world_from_cam_gt, np.float64) for p in result.panoramas]
    rot_only = _spread(np.array([p[:3, 3] for p in gt])) < ROTATION_SPREAD_M
    scale = _depth_ratio(prior, gt_depths, conf_thr) if prior.scale is ScaleKind.UP_TO_SCALE else None
    row, align = trajectory_metrics(est, gt, rot_only, scale)
    row.update(eg.prior_depth_metrics(prior, gt_depths, align.gt_from_est.scale, conf_thr))
    vis_row, vis_renders = visible_metrics(result, renderer, align, gt_depths, lpips_fn)
    row.update(vis_row)
    if views is None:
        views = held_out_views(capture, cfg.charts, directions=opts.held_out_directions)
    rendered = render_eval_views(renderer, views, align)
    row.update(held_out_metrics(rendered, opts, lpips_fn, cfg.seed))
    row["free_iou"] = free_space_metric(capture, renderer, align, opts)
    if out_dir is not None:
        write_run_files(Path(out_dir), tag, result, align, est, gt, capture, rendered, vis_renders, gt_depths, opts)
    return row


def write_run_files(out: Path, tag: str, result: Any, align: Alignment, est: Sequence[np.ndarray],
                    gt: Sequence[np.ndarray], capture: Any, rendered: Sequence[RenderedView],
                    vis_renders: Sequence[tuple[np.ndarray, ...]], gt_depths: Sequence[np.ndarray],
                    opts: EvalOptions) -> None:
    """TUM files of estimate (its own frame) and GT, for evo; trajectory and error-map PNGs."""
    from panoimager_ros.eval import plots
    from panoimager_ros.io.atomic import atomic_write_png
    from panoimager_ros.io.tum import write_tum

    stamps = [p.stamp for p in result.panoramas]
    write_tum(out / "traj" / f"{tag}_est.tum", stamps, est)
    write_tum(out / "traj" / f"{tag}_gt.tum", stamps, gt)
    if not opts.plots:
        return
    est_gt = np.array([align.gt_pose(p)[:3, 3] for p in est])
    held = np.array([np.asarray(p)[:2, 3] for p in capture.held_out]) if capture.held_out else None
    traj = plots.trajectory_plot(est_gt[:, :2], np.array([p[:3, 3] for p in gt])[:, :2], held, title=tag)
    atomic_write_png(out / "plots" / f"{tag}_traj.png", traj)
    if rendered:
        r = rendered[0]
        panel = _stack(plots.error_map_panel(r.view.rgb_gt, r.rgb, "held-out 0"),
                       plots.depth_error_panel(r.view.depth_gt, np.where(r.alpha >= eg.MIN_ALPHA, r.depth, 0.0)))
        atomic_write_png(out / "plots" / f"{tag}_heldout_err.png", panel)
    if vis_renders:
        rgb, depth, alpha = vis_renders[0]
        panel = _stack(plots.error_map_panel(result.charts[0].image, rgb, "chart 0"),
                       plots.depth_error_panel(gt_depths[0], np.where(alpha >= eg.MIN_ALPHA, depth, 0.0)))
        atomic_write_png(out / "plots" / f"{tag}_visible_err.png", panel)


def _stack(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    w = max(a.shape[1], b.shape[1])

    def pad(x: np.ndarray) -> np.ndarray:
        return np.pad(x, ((0, 0), (0, w - x.shape[1]), (0, 0)), constant_values=255)

    return np.concatenate([pad(a), pad(b)], axis=0)


__all__ = ["EvalOptions", "evaluate_result", "trajectory_metrics", "image_scores", "PSNR_CAP_DB"]
