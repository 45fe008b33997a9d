"""Benchmark of the view-completion stage on the procedural ground-truth scenes.

``python -m panoimager_ros.eval.bench_completion --scene orbit``

An oracle prior (ground-truth poses and ERP depth, :mod:`panoimager_ros.prior.oracle`)
feeds the stage; every target is compared with a ground-truth render at its pose
(:func:`panoimager_ros.synthetic.scenes.render_pinhole`). Reported per hole filler:
PSNR / SSIM over all targets, PSNR on hole pixels only (what the filler made up),
and the same over the *non-visible* targets of the paper's protocol (warp coverage
from every single input < 35 %); plus mean ω_t, coverage and time per target
(conditions + completion, one full ``run_completion`` run).
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # (N, 3) @ (3, 3) products crawl when BLAS oversubscribes
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse
import dataclasses
import time
from collections.abc import Callable, Sequence

import numpy as np

from panoimager_ros.completion.conditions import (
    build_conditions,
    build_reference_clouds,
    fill_from_coincident_reference,
)
from panoimager_ros.completion.config import CompletionConfig, InpaintMethod
from panoimager_ros.completion.stage import run_completion
from panoimager_ros.completion.targets import sample_targets
from panoimager_ros.completion.warp_inpaint import WarpInpaintBackend
from panoimager_ros.core.types import Chart, PriorResult
from panoimager_ros.eval.metrics import psnr, ssim
from panoimager_ros.geometry.charts import ChartConfig, decompose
from panoimager_ros.prior.oracle import OraclePrior
from panoimager_ros.synthetic.scenes import SceneCapture, TrajectoryKind, make_capture, render_pinhole

NON_VISIBLE_COVERAGE = 0.35  # the paper's non-visible protocol threshold


def _prior(cap: SceneCapture, charts: list[Chart], depth_noise: float, chart_depth: bool, seed: int = 0,
           kind: str = "oracle") -> PriorResult:
    if kind == "classical":
        from panoimager_ros.prior.classical import ClassicalPrior

        return ClassicalPrior().estimate(cap.panoramas, charts)
    prior = OraclePrior().estimate(cap.panoramas, charts)
    if depth_noise > 0:
        rng = np.random.default_rng(seed)
        prior = dataclasses.replace(prior, pano_depth=[
            d * np.exp(rng.normal(0.0, depth_noise, d.shape)).astype(np.float32) for d in prior.pano_depth])
    if chart_depth:
        prior = dataclasses.replace(prior, pano_depth=None, pano_confidence=None)
    return prior


def _score(images: Sequence[np.ndarray], gts: Sequence[np.ndarray],
           masks: Sequence[np.ndarray | None] | None = None) -> tuple[float, float]:
    ps = [psnr(i, g, m) for i, g, m in zip(images, gts, masks or [None] * len(images)) if m is None or m.any()]
    ss = [ssim(i, g) for i, g in zip(images, gts)] if masks is None else []
    return (float(np.mean(ps)) if ps else float("nan")), (float(np.mean(ss)) if ss else float("nan"))


def _gt_cam_from_world(prior: PriorResult, cap: SceneCapture, kind: str) -> Callable[[np.ndarray], np.ndarray]:
    """Map est-frame target poses to the GT frame (identity for the oracle; Sim(3) for classical)."""
    if kind == "oracle":
        return lambda cam_from_world: cam_from_world
    from panoimager_ros.eval.eval_views import align_trajectory
    from panoimager_ros.geometry.se3 import invert_pose

    gt = [p.world_from_cam_gt for p in cap.panoramas]
    rot_only = prior.diagnostics.pure_rotation
    align = align_trajectory(prior.pano_world_from_cam, gt, rotation_only=rot_only)
    return lambda cam_from_world: invert_pose(align.gt_pose(invert_pose(cam_from_world)))


def evaluate(scene: str, cfg: CompletionConfig, depth_noise: float = 0.0, chart_depth: bool = False,
             prior_kind: str = "oracle") -> list[str]:
    """Completion metrics of one scene and configuration against ground-truth renders."""
    cap = make_capture(TrajectoryKind[scene.upper()], num_panos=4, height=256)
    charts = [c for p in cap.panoramas for c in decompose(p.image, p.index,
                                                          ChartConfig(size=256))]  # as measured in BENCHMARKS.md
    prior = _prior(cap, charts, depth_noise, chart_depth, kind=prior_kind)
    targets = sample_targets(prior.pano_world_from_cam, cfg)
    clouds = build_reference_clouds(cap.panoramas, charts, prior, cfg)
    conds = [build_conditions(clouds, t, i, cfg) for i, t in enumerate(targets)]
    for c in conds:  # as run_completion does: same-centre targets are pure rotations of a panorama
        fill_from_coincident_reference(c, cap.panoramas, prior, cfg)
    to_gt = _gt_cam_from_world(prior, cap, prior_kind)
    gts = [render_pinhole(cap.scene, to_gt(t.cam_from_world), t.K, t.height, t.width)[0] for t in targets]
    nonvis = [i for i, c in enumerate(conds)
              if max(c.per_reference_coverage.values(), default=0.0) < NON_VISIBLE_COVERAGE]
    t0 = time.perf_counter()
    res = run_completion(cap.panoramas, charts, prior, cfg)
    per_target = (time.perf_counter() - t0) / len(targets)
    lines = [f"scene {scene} ({prior_kind} prior): {len(targets)} targets {cfg.size}px, depth noise {depth_noise}, "
             f"depth source {'charts' if chart_depth else 'ERP'}, mean coverage "
             f"{np.mean([c.coverage for c in conds]):.3f}, mean omega_t {res.diagnostics['mean_omega']:.3f}, "
             f"{per_target:.2f} s/target (full stage, {cfg.inpaint.name}), non-visible targets {len(nonvis)}",
             f"{'filler':<14}{'PSNR':>8}{'SSIM':>8}{'holePSNR':>10}{'nv PSNR':>9}{'nv SSIM':>9}{'fill ms':>9}"]
    for method in InpaintMethod:
        backend = WarpInpaintBackend(dataclasses.replace(cfg, inpaint=method))
        t1 = time.perf_counter()
        imgs = [backend.complete(c)[0] for c in conds]
        ms = (time.perf_counter() - t1) / len(conds) * 1e3
        p, s = _score(imgs, gts)
        hp, _ = _score(imgs, gts, [~c.mask for c in conds])
        nvp, nvs = _score([imgs[i] for i in nonvis], [gts[i] for i in nonvis])
        lines.append(f"{method.name:<14}{p:8.2f}{s:8.3f}{hp:10.2f}{nvp:9.2f}{nvs:9.3f}{ms:9.1f}")
    return lines


def main(argv: list[str] | None = None) -> int:
    """Run the completion benchmark and print the table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="orbit", choices=[k.name.lower() for k in TrajectoryKind])
    ap.add_argument("--num-targets", type=int, default=16)
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--views-per-position", type=int, default=4)
    ap.add_argument("--depth-noise", type=float, default=0.0, help="log-normal sigma on the oracle ERP depth")
    ap.add_argument("--chart-depth", action="store_true", help="warp per-chart depth instead of the ERP depth")
    ap.add_argument("--prior", default="oracle", choices=["oracle", "classical"],
                    help="geometry prior feeding the stage")
    args = ap.parse_args(argv)
    cfg = CompletionConfig(num_targets=args.num_targets, size=args.size, views_per_position=args.views_per_position)
    print("\n".join(evaluate(args.scene, cfg, args.depth_noise, args.chart_depth, args.prior)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
