"""How right the pose pass's wall facets are: facet depth against GT, and the pass's baselines against GT.

    python -m panoimager_ros.eval.bench_walls [--rows j6] [--preset default] [--seed 0] [--set KEY=VALUE ...]

Runs a ``bench_jitter`` row up to the end of the pose pass (prior, pass, re-measure, wall sweep; no
completion, no fit) and prints, per row, the facets accepted and the sweep's seconds, and:
``facet_gt`` — per accepted sector, the median over the panoramas' wall band (within 30 deg of the
horizon) of facet depth / GT depth along the rays that meet the facet (furniture in front of a wall
pulls GT nearer, so > 1 there); ``baseline_gt`` — per pair of panoramas, the pass's baseline / the GT
baseline. Both in GT units through one scale: the median GT / prior depth over the confident pixels.
BENCHMARKS §8.8.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import sys
from typing import Any

import cv2
import numpy as np

from panoimager_ros.geometry.erp import erp_directions

BAND_DEG = 30.0  # the walls' band the facets are judged on


def depth_scale(pano_depth: list[np.ndarray], confidence: list[np.ndarray], gt: list[np.ndarray],
                threshold: float = 0.5) -> float:
    """Median GT / estimated ray depth over the confident pixels (each GT map resized to its estimate's grid)."""
    ratios = []
    for d, c, g in zip(pano_depth, confidence, gt):
        gg = cv2.resize(np.asarray(g, np.float32), d.shape[::-1], interpolation=cv2.INTER_NEAREST)
        ok = (c >= threshold) & (d > 0) & (gg > 0) & np.isfinite(gg)
        ratios.append(gg[ok] / d[ok])
    vals = np.concatenate(ratios) if ratios else np.zeros(0)
    return float(np.median(vals)) if vals.size else float("nan")


def facet_gt_ratios(walls: Any, world_from_cams: list[np.ndarray], gt: list[np.ndarray], scale: float,
                    height: int = 64) -> dict[int, float]:
    """{sector: median facet depth x scale / GT depth} over every panorama's wall-band rays that meet a facet."""
    per: dict[int, list[np.ndarray]] = {}
    for pose, g in zip(world_from_cams, gt):
        p = np.asarray(pose, np.float64)
        gg = cv2.resize(np.asarray(g, np.float32), (2 * height, height), interpolation=cv2.INTER_NEAREST).ravel()
        dirs = (erp_directions(height, 2 * height).astype(np.float64) @ p[:3, :3].T).reshape(-1, 3)
        t, met = walls.ray_depth(p[:3, 3], dirs)
        use = met & (np.abs(dirs @ walls.up) < math.sin(math.radians(BAND_DEG))) & (gg > 0) & np.isfinite(gg)
        sector = walls.sector_of(dirs)
        for k in np.unique(sector[use]):
            sel = use & (sector == k)
            per.setdefault(int(k), []).append(t[sel] * scale / gg[sel])
    return {k: round(float(np.median(np.concatenate(v))), 3) for k, v in sorted(per.items())}


def baseline_ratios(est: list[np.ndarray], gt: list[np.ndarray], scale: float) -> dict[str, float]:
    """{"i-j": estimated baseline x scale / GT baseline} for every pair."""
    out = {}
    for i, j in itertools.combinations(range(len(est)), 2):
        b_gt = float(np.linalg.norm(np.asarray(gt[i])[:3, 3] - np.asarray(gt[j])[:3, 3]))
        b_est = float(np.linalg.norm(np.asarray(est[i])[:3, 3] - np.asarray(est[j])[:3, 3]))
        out[f"{i}-{j}"] = round(b_est * scale / b_gt, 3) if b_gt > 0 else float("nan")
    return out


def run_row(row: str, preset: str, seed: int, overrides: list[str], height: int = 512) -> dict[str, Any]:
    """The row's pass and wall sweep, and the two comparisons (module docstring)."""
    from panoimager_ros.core.config import make_config
    from panoimager_ros.eval.bench_jitter import make_row_capture
    from panoimager_ros.geometry.charts import decompose
    from panoimager_ros.pipeline import run as pipeline
    from panoimager_ros.pipeline import stages
    from panoimager_ros.pipeline.pose_pass import run_pose_pass

    cap, why = make_row_capture(row, height, seed)
    if cap is None:
        return {"row": row, "skipped": why}
    cfg = make_config(preset, None, [f"seed={seed}", *overrides], "classical", None)
    panos = pipeline.prepare_panoramas(cap.panoramas, cfg.max_pano_height)
    charts = [c for p in panos for c in decompose(p.image, p.index, cfg.charts)]
    panos, charts, prior = stages.prior_stage(panos, charts, cfg, lambda *a: None, {}, [])
    regime = pipeline._motion_regime(prior, cfg, [])
    res = run_pose_pass(panos, charts, prior, stages.with_pose_refine_resolved(cfg, regime, prior),
                        lambda *a: None, None, {})
    walls_info = res.info.get("layout_walls", {})
    out: dict[str, Any] = {"row": row, "preset": preset, "seed": seed, "layout_walls": walls_info.get("accepted"),
                           "sweep_s": walls_info.get("time_s")}
    pr = res.prior
    gt_depth = [p.depth_gt for p in cap.panoramas]
    if pr.pano_depth is None or pr.pano_confidence is None:
        return {**out, "why": "no panorama depth"}
    scale = depth_scale(pr.pano_depth, pr.pano_confidence, gt_depth, cfg.splat.loss.depth_conf_threshold)
    out["depth_scale"] = round(scale, 5)
    out["baseline_gt"] = baseline_ratios(list(pr.pano_world_from_cam), [p.world_from_cam_gt for p in cap.panoramas],
                                         scale)
    out["facet_gt"] = None if res.walls is None else facet_gt_ratios(res.walls, list(pr.pano_world_from_cam),
                                                                       gt_depth, scale)
    return out


def main(argv: list[str] | None = None) -> int:
    """Print one JSON line per row."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", nargs="+", default=["j6"])
    ap.add_argument("--preset", default="default")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    args = ap.parse_args(argv)
    for row in args.rows:
        print(json.dumps(run_row(row, args.preset, args.seed, list(args.overrides))), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
