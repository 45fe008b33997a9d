"""Benchmark of the classical prior on the procedural ground-truth scenes.

``python -m panoimager_ros.eval.bench_prior --scene orbit --height 512`` prints the
relative rotation error (deg), the ATE after Sim(3) alignment (absolute and as a
fraction of the trajectory extent), depth AbsRel / delta1 on confident pixels
(depth scaled by the alignment scale), the confident fraction, the model selected
per pair, the degenerate flag and per-stage times.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence

import numpy as np

from panoimager_ros.core.types import Panorama, PriorResult
from panoimager_ros.eval.metrics import ate, depth_metrics, rotation_error_deg
from panoimager_ros.geometry.charts import ChartConfig, decompose
from panoimager_ros.prior.classical import ClassicalConfig, ClassicalPrior
from panoimager_ros.prior.features import Detector
from panoimager_ros.synthetic.scenes import TrajectoryKind, make_capture


def downsample_depth(depth_gt: np.ndarray, height: int) -> np.ndarray:
    """Nearest ground-truth ray depth at the pixel centres of a (height, 2 height) ERP grid."""
    f = depth_gt.shape[0] / height
    rows = np.minimum(((np.arange(height) + 0.5) * f).astype(int), depth_gt.shape[0] - 1)
    cols = np.minimum(((np.arange(2 * height) + 0.5) * f).astype(int), depth_gt.shape[1] - 1)
    return depth_gt[np.ix_(rows, cols)]


def evaluate(result: PriorResult, panoramas: Sequence[Panorama]) -> dict[str, float | str | None]:
    """Metrics of a PriorResult against the ground truth carried by ``panoramas``."""
    gt = [p.world_from_cam_gt for p in panoramas]
    rot = rotation_error_deg(result.pano_world_from_cam, gt)
    out: dict[str, float | str | None] = {"rot_err_max_deg": float(rot.max()), "rot_err_mean_deg": float(rot.mean()),
                                          "degenerate": result.diagnostics.degenerate}
    centres = np.array([g[:3, 3] for g in gt])
    extent = float(max(np.linalg.norm(a - b) for a in centres for b in centres))
    a = ate(result.pano_world_from_cam, gt)
    out.update(ate_rmse=a.rmse, extent=extent, ate_frac=a.rmse / max(extent, 1e-12))
    if result.diagnostics.degenerate is None and result.pano_depth is not None:
        abs_rel, d1, frac = [], [], []
        for p, d, c in zip(panoramas, result.pano_depth, result.pano_confidence):
            g = downsample_depth(p.depth_gt, d.shape[0])
            m = depth_metrics(d * a.scale, g, c >= 0.5)
            abs_rel.append(m.abs_rel)
            d1.append(m.delta_1)
            frac.append(float(np.mean(c >= 0.5)))
        out.update(depth_absrel=float(np.mean(abs_rel)), depth_delta1=float(np.mean(d1)),
                   confident_frac=float(np.mean(frac)))
        m_all = [depth_metrics(d * a.scale, downsample_depth(p.depth_gt, d.shape[0]))
                 for p, d in zip(panoramas, result.pano_depth)]
        out["depth_absrel_all"] = float(np.mean([m.abs_rel for m in m_all]))
    return out


def main(argv: list[str] | None = None) -> None:
    """Run the classical prior on a procedural scene and print its metrics."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", choices=[k.value for k in TrajectoryKind], default="orbit")
    ap.add_argument("--height", type=int, default=512, help="panorama height (width = 2 height)")
    ap.add_argument("--num-panos", type=int, default=4)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--chart-size", type=int, default=256)
    ap.add_argument("--depth-height", type=int, default=128)
    ap.add_argument("--detector", choices=[d.value for d in Detector], default=Detector.SIFT.value)
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    cap = make_capture(TrajectoryKind(args.scene), num_panos=args.num_panos, height=args.height, seed=args.seed)
    t_render = time.perf_counter() - t0
    ccfg = ChartConfig(size=args.chart_size)
    t0 = time.perf_counter()
    charts = [c for p in cap.panoramas for c in decompose(p.image, p.index, ccfg)]
    t_charts = time.perf_counter() - t0
    prior = ClassicalPrior(ClassicalConfig(detector=Detector(args.detector), depth_height=args.depth_height,
                                           seed=args.seed))
    t0 = time.perf_counter()
    res = prior.estimate(cap.panoramas, charts)
    t_total = time.perf_counter() - t0
    print(f"scene={args.scene} height={args.height} panos={args.num_panos} seed={args.seed}")
    for k, v in evaluate(res, cap.panoramas).items():
        print(f"  {k}: {v:.4f}" if isinstance(v, float) else f"  {k}: {v}")
    d = res.diagnostics
    print(f"  pairs: {d.extra.get('pairs')}  models: {d.model_selection}")
    print(f"  inliers: {d.inlier_counts}  residual_deg: {[round(r, 3) for r in d.residuals]}")
    print(f"  parallax_deg: {[round(r, 2) for r in d.extra.get('parallax_deg', [])]}")
    times = {"render": t_render, "charts": t_charts, **d.extra.get("times_s", {}), "prior_total": t_total}
    print("  times_s: " + ", ".join(f"{k}={v:.2f}" for k, v in times.items()))


if __name__ == "__main__":
    main()
