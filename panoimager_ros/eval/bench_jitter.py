"""The jitter sweep: turning-in-place scans with 0-10 cm of wobble, plus line, orbit, mesh and open sky.

    python -m panoimager_ros.eval.bench_jitter [--presets fast default] [--rows j0 j1 j2 j5 j10 line orbit
        mesh outdoor] [--height 512] [--prior classical] [--seed 0] [--set KEY=VALUE ...] [--gt-depth]
        [-o jitter.json]

Rows: ``jN`` = the procedural room scanned by 4 panoramas ~90 deg apart in yaw whose centres
wobble by up to N cm (TrajectoryKind.ROTATION with ``jitter``); ``line`` / ``orbit`` = the
room's other trajectories; ``mesh`` = the Bitterli living room on an orbit (only when
../shared/data holds it); ``outdoor`` = an open yard under a sky dome on a line of 0.4 m steps;
``ojN`` = that yard scanned in place like ``jN`` (4 panoramas, N cm of wobble).

Columns (all ERP renders 512 x 256, the model in its own frame, GT poses mapped in with the
alignment of :func:`panoimager_ros.eval.evaluate.trajectory_metrics`):
``captured`` — PSNR at the estimated input poses against the inputs (min / mean over
panoramas), ``cov`` — the least fraction of directions with alpha >= 0.5 at those poses
(SelfCheckConfig.covered_alpha); both over the directions ``prior.mask`` keeps (as the self-check);
``yaw`` — novel yaws (input yaws + 45 deg) from the GT capture centre against GT renders;
``trans`` — 2 poses 20-30 cm from the nearest input centre against GT renders; ``ATE``;
``regime`` (estimated) and ``gt regime`` (the same rule on GT poses and depth); ``time`` — the
pipeline's wall seconds; for ``outdoor`` and ``ojN``, ``sky`` — PSNR on the GT sky pixels at the input poses
and the fraction of them rendered black (luminance < 0.05).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

ROWS = ("j0", "j1", "j2", "j5", "j10", "line", "orbit", "mesh", "outdoor")
EVAL_HEIGHT = 256  # ERP height of every comparison (512 x 256)


def make_row_capture(row: str, height: int, seed: int, gt_depth: bool = False) -> tuple[Any | None, str | None]:
    """(SceneCapture, None) for a row name, or (None, why) when its data is absent.

    ``gt_depth``: every panorama carries its GT depth as ``Panorama.depth`` (the supplied depth the
    classical prior uses instead of its sweep): what the pipeline gives with exact geometry.
    """
    cap, why = _row_capture(row, height, seed)
    if cap is not None and gt_depth:
        for p in cap.panoramas:
            p.depth = p.depth_gt
    return cap, why


def _row_capture(row: str, height: int, seed: int) -> tuple[Any | None, str | None]:
    from panoimager_ros.core.errors import InputError
    from panoimager_ros.synthetic.scenes import make_capture
    from panoimager_ros.synthetic.trajectories import TrajectoryKind

    if row.startswith("j") and row[1:].isdigit():
        return make_capture(TrajectoryKind.ROTATION, 4, height, seed, jitter=int(row[1:]) / 100.0), None
    if row.startswith("oj") and row[2:].isdigit():  # the open yard, turned in place with a wobble
        return make_capture(TrajectoryKind.ROTATION, 4, height, seed, jitter=int(row[2:]) / 100.0, outdoor=True), None
    if row in ("line", "orbit"):
        return make_capture(TrajectoryKind(row), 4, height, seed), None
    if row == "outdoor":
        return make_capture(TrajectoryKind.LINE, 4, height, seed, outdoor=True, radius=2.0), None  # 0.4 m steps
    if row == "mesh":
        from panoimager_ros.synthetic.mesh_scene import DEFAULT_ROOT, make_mesh_capture, mesh_scene_available

        if not mesh_scene_available():
            return None, f"mesh skipped: {DEFAULT_ROOT} (or trimesh/embreex) not available"
        return make_mesh_capture(TrajectoryKind.ORBIT, 4, height, seed), None
    raise InputError("--rows", f"expected j<cm>, oj<cm>, line, orbit, mesh or outdoor, got {row!r}")


def novel_poses(capture: Any, seed: int) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """(novel yaws from the GT capture centre, poses 20-30 cm from the nearest input), world_from_cam (4, 4)."""
    from panoimager_ros.synthetic.trajectories import held_out_poses, rot_z

    gt = [p.world_from_cam_gt for p in capture.panoramas]
    centre = np.mean([g[:3, 3] for g in gt], axis=0)
    yaw_poses = []
    for g in gt[:2]:
        pose = g.copy()
        pose[:3, :3] = rot_z(math.radians(45.0)) @ g[:3, :3]
        pose[:3, 3] = centre
        yaw_poses.append(pose)
    is_free = getattr(capture.scene, "clearance", None)
    free = (lambda x: is_free(x) > 0.3) if is_free is not None else None
    trans = held_out_poses(gt, num=2, seed=seed, min_dist=0.2, max_dist=0.3, is_free=free) if free else \
        list(capture.held_out[:2])
    return yaw_poses, trans


def _psnr(a: np.ndarray, b: np.ndarray, mask: np.ndarray | None = None) -> float | None:
    m = np.ones(a.shape[:2], bool) if mask is None else mask
    if not m.any():
        return None
    mse = float(np.mean((a[m] - b[m]) ** 2))
    return 99.0 if mse <= 1e-10 else min(99.0, -10.0 * math.log10(mse))


def _novel_psnr(capture: Any, model: Any, align: Any, poses: list[np.ndarray], bg: Any,
                eval_height: int) -> float | None:
    from panoimager_ros.eval.eval_views import GaussianRenderer
    from panoimager_ros.synthetic.scenes import render_scene_erp

    if not poses:
        return None
    renderer = GaussianRenderer(model, bg)
    vals = []
    for pose in poses:
        gt, _ = render_scene_erp(capture.scene, pose, eval_height, 2 * eval_height, 2)
        rgb, _, _ = renderer.erp(align.est_pose(pose), eval_height)
        vals.append(_psnr(gt.astype(np.float64) / 255.0, np.clip(rgb, 0, 1)))
    return float(np.mean(vals))


def _sky_metrics(capture: Any, result: Any, bg: Any, h: int) -> dict[str, Any]:
    """PSNR on the GT sky pixels (depth 0) at the input poses, and the fraction of them rendered black."""
    import cv2

    from panoimager_ros.eval.eval_views import GaussianRenderer

    renderer = GaussianRenderer(result.fit.model, bg)
    ps, black = [], []
    for pano, pose in zip(capture.panoramas, result.prior.pano_world_from_cam):
        sky = cv2.resize((pano.depth_gt <= 0).astype(np.uint8), (2 * h, h), interpolation=cv2.INTER_NEAREST) > 0
        if not sky.any():
            continue
        src = cv2.resize(pano.image, (2 * h, h), interpolation=cv2.INTER_AREA) / 255.0
        rgb, _, _ = renderer.erp(pose, h)
        ps.append(_psnr(src, np.clip(rgb, 0, 1), sky))
        black.append(float(np.mean(np.clip(rgb, 0, 1)[sky].mean(axis=1) < 0.05)))
    return {"sky_psnr": float(np.mean(ps)) if ps else None, "sky_black": float(np.mean(black)) if black else None}


@dataclass
class RowFit:
    """One pipeline run of a row with its ground truth alignment."""

    capture: Any  # SceneCapture of the row
    cfg: Any  # the PipelineConfig it ran with
    result: Any  # PipelineResult
    est: list[np.ndarray]  # estimated world_from_cam (4, 4) of the registered panoramas
    traj: dict[str, Any]  # trajectory_metrics figures
    align: Any  # eval_views.Alignment, gt_from_est
    t_pipe: float  # pipeline wall seconds


def fit_row(row: str, preset: str, height: int, prior: str, seed: int, overrides: list[str],
            gt_depth: bool = False) -> RowFit | str:
    """The row's capture, pipeline run and alignment to GT, or why the row is skipped."""
    from panoimager_ros.core.config import make_config
    from panoimager_ros.core.types import ScaleKind
    from panoimager_ros.eval import eval_geometry as eg
    from panoimager_ros.eval.evaluate import ROTATION_SPREAD_M, _depth_ratio, _spread, trajectory_metrics
    from panoimager_ros.pipeline.run import run_pipeline

    capture, why = make_row_capture(row, height, seed, gt_depth)
    if capture is None:
        return str(why)
    cfg = make_config(preset, None, [f"seed={seed}", *overrides], prior, None)
    t0 = time.perf_counter()
    result = run_pipeline(capture.panoramas, cfg)
    t_pipe = time.perf_counter() - t0
    est = [np.asarray(p, np.float64) for p in result.prior.pano_world_from_cam]
    gt = [np.asarray(p.world_from_cam_gt, np.float64) for p in result.panoramas]
    rot_only = _spread(np.array([g[:3, 3] for g in gt])) < ROTATION_SPREAD_M
    gt_depths = eg.chart_gt_depths(result.panoramas, result.charts, capture.scene)
    scale = _depth_ratio(result.prior, gt_depths, cfg.splat.loss.depth_conf_threshold) \
        if result.prior.scale is ScaleKind.UP_TO_SCALE else None
    traj, align = trajectory_metrics(est, gt, rot_only, scale)
    return RowFit(capture, cfg, result, est, traj, align, t_pipe)


def run_row(row: str, preset: str, height: int, prior: str, seed: int, overrides: list[str],
            eval_height: int = EVAL_HEIGHT, gt_depth: bool = False) -> dict[str, Any]:
    """One pipeline run and its figures (see the module docstring); comparisons at ERP height ``eval_height``;
    ``gt_depth``: the panoramas supply their GT depth (:func:`make_row_capture`).
    """
    from panoimager_ros.core.selfcheck_config import SelfCheckConfig
    from panoimager_ros.pipeline.selfcheck import run_self_check
    from panoimager_ros.prior.mask import kept_masks
    from panoimager_ros.prior.regime import ground_truth_regime

    fit = fit_row(row, preset, height, prior, seed, overrides, gt_depth)
    if isinstance(fit, str):
        return {"row": row, "preset": preset, "skipped": fit}
    capture, cfg, result, est, traj, align, t_pipe = (fit.capture, fit.cfg, fit.result, fit.est, fit.traj,
                                                      fit.align, fit.t_pipe)
    bg = cfg.splat.background
    images = [p.image for p in result.panoramas]
    check = run_self_check(images, est, result.fit.model, [eval_height], SelfCheckConfig(), bg,
                           masks=kept_masks((result.config or cfg).prior.mask, images))
    per = check.per_panorama()
    yaw, trans = novel_poses(capture, seed)
    gt_regime = ground_truth_regime(capture.panoramas, cfg.regime)
    out = {"row": row, "scene": capture.name, "preset": preset, "prior": prior, "seed": seed,
           "captured_min": min(p["psnr_db"] for p in per), "captured_mean": float(np.mean([p["psnr_db"] for p in per])),
           "coverage_min": min(p["coverage"] for p in per),
           "yaw_psnr": _novel_psnr(capture, result.fit.model, align, yaw, bg, eval_height),
           "trans_psnr": _novel_psnr(capture, result.fit.model, align, trans, bg, eval_height),
           "ate_m": traj.get("ate_rmse_m"), "rot_err_deg": traj.get("rot_err_deg"),
           "regime": result.regime.label.value if result.regime else None,
           "regime_observable": result.regime.mean_observable if result.regime else None,
           "gt_regime": gt_regime.label.value, "gt_observable": gt_regime.mean_observable,
           "t_pipeline_s": t_pipe, "selfcheck_s": result.selfcheck.time_s if result.selfcheck else None,
           "selfcheck_passed": result.selfcheck.passed if result.selfcheck else None,
           "fallback": result.fit.diagnostics.get("init_info", {}).get("fallback"),
           "warnings": list(result.warnings), "degenerate": result.prior.diagnostics.degenerate}
    if row == "outdoor" or row.startswith("oj"):
        out.update(_sky_metrics(capture, result, bg, eval_height))
    return out


def init_accuracy(row: str, preset: str, height: int, prior: str, seed: int, overrides: list[str]) -> dict[str, Any]:
    """Without fitting: the regime labels (estimated, GT) and where the fallback init puts each kind of point.

    Per FallbackKind: the number of candidate points and the median distance (m) to the nearest
    GT surface (``Room.clearances``, GT metres via the alignment scale), and the same for the confident
    points. Procedural rows only.
    """
    from panoimager_ros.core.config import make_config
    from panoimager_ros.core.types import ScaleKind
    from panoimager_ros.eval import eval_geometry as eg
    from panoimager_ros.eval.evaluate import ROTATION_SPREAD_M, _depth_ratio, _spread, trajectory_metrics
    from panoimager_ros.geometry.charts import decompose
    from panoimager_ros.pipeline.run import prepare_panoramas
    from panoimager_ros.pipeline.stages import prior_stage, train_views
    from panoimager_ros.splat.init_fallback import FallbackKind, fallback_points
    from panoimager_ros.splat.model import _lift_confident

    capture, why = make_row_capture(row, height, seed)
    if capture is None or not hasattr(capture.scene, "clearances"):
        return {"row": row, "skipped": why or "not a procedural room"}
    cfg = make_config(preset, None, [f"seed={seed}", *overrides], prior, None)
    panos = prepare_panoramas(capture.panoramas, cfg.max_pano_height)
    charts = [c for p in panos for c in decompose(p.image, p.index, cfg.charts)]
    panos, charts, pr = prior_stage(panos, charts, cfg, lambda *a: None, {}, [])
    views = [v for v in train_views(charts, pr, None)]
    thr = cfg.splat.loss.depth_conf_threshold
    gt = [np.asarray(p.world_from_cam_gt, np.float64) for p in panos]
    rot_only = _spread(np.array([g[:3, 3] for g in gt])) < ROTATION_SPREAD_M
    scale = _depth_ratio(pr, eg.chart_gt_depths(panos, charts, capture.scene), thr) \
        if pr.scale is ScaleKind.UP_TO_SCALE else None
    _, align = trajectory_metrics(list(pr.pano_world_from_cam), gt, rot_only, scale)
    sim = align.gt_from_est

    def off_surface(pts: np.ndarray) -> float | None:
        if not len(pts):
            return None
        world = sim.scale * pts @ np.asarray(sim.rotation).T + np.asarray(sim.translation)
        return float(np.median(np.abs(capture.scene.clearances(world))))

    conf_pts, _, _ = _lift_confident(views, thr)
    pts, _, kinds = fallback_points(views, thr, cfg.splat.fallback, np.random.default_rng(seed))
    from panoimager_ros.prior.regime import ground_truth_regime, prior_regime

    est, gt_regime = prior_regime(pr, cfg.regime), ground_truth_regime(capture.panoramas, cfg.regime)
    out: dict[str, Any] = {"row": row, "preset": preset, "seed": seed,
                           "regime": est.label.value, "regime_observable": est.mean_observable,
                           "gt_regime": gt_regime.label.value, "gt_observable": gt_regime.mean_observable,
                           "confident": (len(conf_pts), off_surface(conf_pts))}
    for k in FallbackKind:
        if k is not FallbackKind.CONFIDENT:
            sel = pts[kinds == int(k)]
            out[k.name.lower()] = (len(sel), off_surface(sel))
    return out


def _cell(v: Any, fmt: str) -> str:
    return "–" if v is None else format(v, fmt) if not isinstance(v, str) else v


def table(rows: list[dict[str, Any]]) -> str:
    """Markdown table of the rows."""
    head = ("| row | preset | captured min / mean dB | cov | novel yaw dB | novel trans dB | ATE m | regime | "
            "GT regime | sky dB / black | self-check s | time s |")
    lines = [head, "|---|---|---:|---:|---:|---:|---:|---|---|---:|---:|---:|"]
    for r in rows:
        if "skipped" in r:
            lines.append(f"| {r['row']} | {r['preset']} | {r['skipped']} |" + " |" * 10)
            continue
        sky = "–" if r.get("sky_psnr") is None else f"{r['sky_psnr']:.1f} / {r['sky_black']:.1%}"
        lines.append(f"| {r['row']} | {r['preset']} | {r['captured_min']:.2f} / {r['captured_mean']:.2f} | "
                     f"{r['coverage_min']:.3f} | {_cell(r['yaw_psnr'], '.2f')} | {_cell(r['trans_psnr'], '.2f')} | "
                     f"{_cell(r['ate_m'], '.3f')} | {_cell(r['regime'], 's')} | {r['gt_regime']} | {sky} | "
                     f"{_cell(r['selfcheck_s'], '.1f')} | {r['t_pipeline_s']:.1f} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Run the jitter sweep and print the table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--presets", nargs="+", default=["fast"])
    ap.add_argument("--rows", nargs="+", default=list(ROWS))
    ap.add_argument("--height", type=int, default=512, help="panorama height (width = 2 x height)")
    ap.add_argument("--prior", default="classical")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("-o", "--output", help="JSON file of the rows (rewritten after each row)")
    ap.add_argument("--gt-depth", action="store_true",
                    help="the panoramas supply their GT depth: the figures with exact geometry (a reference)")
    ap.add_argument("--init-only", action="store_true",
                    help="no fit: the regime labels and fractions, and where the fallback init puts its points")
    args = ap.parse_args(argv)
    if args.init_only:
        found = []
        for row in args.rows:
            found.append(init_accuracy(row, args.presets[0], args.height, args.prior, args.seed, list(args.overrides)))
            print(json.dumps(found[-1]), flush=True)
            if args.output:
                Path(args.output).write_text(json.dumps({"args": vars(args), "rows": found}, indent=1, default=str))
        return 0
    rows: list[dict[str, Any]] = []
    for preset in args.presets:
        for row in args.rows:
            rows.append(run_row(row, preset, args.height, args.prior, args.seed, list(args.overrides),
                                gt_depth=args.gt_depth))
            print(table(rows[-1:]).splitlines()[-1], file=sys.stderr, flush=True)
            if args.output:
                Path(args.output).write_text(json.dumps({"args": vars(args), "rows": rows}, indent=1, default=str))
    print(table(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
