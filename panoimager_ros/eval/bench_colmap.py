"""The pycolmap SfM baseline on the procedural scenes, in every mode.

    python -m panoimager_ros.eval.bench_colmap [--height 256] [--num-panos 4]

Prints, per trajectory and mode: registered fraction, registered images, 3D points, models,
ATE after Sim(3) alignment, the largest relative-rotation error, and the time.
"""

from __future__ import annotations

import argparse
import sys

from panoimager_ros.eval.colmap_baseline import ColmapConfig, ColmapMode, result_ate, run_colmap_baseline
from panoimager_ros.eval.metrics import rotation_error_deg
from panoimager_ros.synthetic.scenes import make_capture
from panoimager_ros.synthetic.trajectories import TrajectoryKind


def _variants() -> list[tuple[ColmapMode, ColmapConfig]]:
    return [(m, ColmapConfig()) for m in ColmapMode] + [(ColmapMode.CHARTS, ColmapConfig(use_rig=False))]


def main(argv: list[str] | None = None) -> int:
    """Run the SfM baseline on every trajectory and mode and print the table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--height", type=int, default=256)
    ap.add_argument("--num-panos", type=int, default=4)
    args = ap.parse_args(argv)
    print("| trajectory | mode | rig | registered | images | points | models | ATE (m) | max rel. rot (deg) "
          "| time (s) |")
    print("|---|---|---|---:|---:|---:|---:|---:|---:|---:|")
    for kind in TrajectoryKind:
        panos = make_capture(kind, num_panos=args.num_panos, height=args.height).panoramas
        for mode, cfg in _variants():
            r = run_colmap_baseline(panos, mode, cfg=cfg)
            a = result_ate(r, panos)
            reg = [i for i, p in enumerate(r.world_from_cam) if p is not None]
            rel = rotation_error_deg([r.world_from_cam[i] for i in reg],
                                     [panos[i].world_from_cam_gt for i in reg]) if len(reg) > 1 else []
            ate = f"{a.rmse:.4f}" if a else "n/a"
            rot = f"{max(rel):.2f}" if len(rel) else "n/a"
            print(f"| {kind.name.lower()} | {mode.name.lower()} | {cfg.use_rig} | {r.registered_fraction:.2f} | "
                  f"{r.num_registered_images}/{r.num_images} | {r.num_points3d} | {r.num_models} | {ate} | {rot} | "
                  f"{r.time_s:.1f} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
