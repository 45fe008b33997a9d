"""How metric and how level the published map frame is: scale error, camera tilt and SE(3) ATE against GT.

    python -m panoimager_ros.eval.bench_frames [--scenes line orbit] [--seeds 0] [--preset fast]
        [--noise-m 0.005] [--noise-deg 0.2] [--camera-height 1.4]
    python -m panoimager_ros.eval.bench_frames --write-bag BAG [--scenes line] [--seeds 7]
    panoimager refine BAG -o OUT --odom-topic /odom --preset fast
    python -m panoimager_ros.eval.bench_frames --score OUT --gt-bag BAG   # a `panoimager refine` output

The first form renders each scene (4 panoramas, 256 rows, the held-out room), runs the pipeline
once with the classical prior, and writes its map frame three ways (pipeline/map_frame.py): aligned
to a synthetic odometry made from GT (synthetic/odometry.py, with noise), scaled by
``frames.camera_height`` (the GT camera height), and with neither. The second form scores the
poses.tum of an output folder against the ``/ground_truth/pose`` topic of the bag it came from;
``--write-bag`` writes that bag (the first scene and seed, raw panoramas, odometry on ``/odom``).

Figures, per camera set: ``scale`` = the Sim(3) scale that takes the map's camera centres onto
GT's (1 = metric); ``tilt_max`` = the largest angle between a camera's z axis (REP-103 body
frame) and the map's z (GT cameras are level, so this is the error); ``ate_se3`` = RMS centre
error after an SE(3) alignment (no scale), as a fraction of the GT extent (the largest distance
between two GT camera centres).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from panoimager_ros.geometry.se3 import OPTICAL_FROM_BODY, make_pose
from panoimager_ros.geometry.sim3 import align_trajectories


def frame_metrics(map_from_body: Sequence[np.ndarray], gt_world_from_optical: Sequence[np.ndarray]) -> dict[str, float]:
    """scale, tilt_max (deg), ate_se3 (fraction of the GT extent) of body poses against GT optical poses."""
    gt_body = [np.asarray(g, np.float64) @ make_pose(OPTICAL_FROM_BODY, np.zeros(3)) for g in gt_world_from_optical]
    est = [np.asarray(p, np.float64) for p in map_from_body]
    sim = align_trajectories(est, gt_body)
    rigid = align_trajectories(est, gt_body, with_scale=False)
    c = np.array([g[:3, 3] for g in gt_body])
    extent = float(max(np.linalg.norm(a - b) for a in c for b in c))
    tilts = [float(np.degrees(np.arccos(np.clip(p[2, 2], -1.0, 1.0)))) for p in est]
    return {"scale": sim.dst_from_src.scale, "tilt_max": max(tilts), "ate_se3": rigid.rms / extent,
            "extent_m": extent}


def _bench_scene(kind: str, seed: int, args: argparse.Namespace) -> list[dict[str, Any]]:
    from panoimager_ros.core.config import make_config
    from panoimager_ros.core.frames_config import FramesConfig
    from panoimager_ros.pipeline.map_product import MapProduct
    from panoimager_ros.pipeline.run import run_pipeline
    from panoimager_ros.synthetic.odometry import odometry_from_gt
    from panoimager_ros.synthetic.scenes import make_capture
    from panoimager_ros.synthetic.trajectories import TrajectoryKind

    cap = make_capture(TrajectoryKind(kind), num_panos=4, height=256, seed=seed)
    gt = [p.world_from_cam_gt for p in cap.panoramas]
    odom = odometry_from_gt(gt, [p.stamp for p in cap.panoramas], noise_m=args.noise_m, noise_deg=args.noise_deg,
                            seed=seed)
    cfg = make_config(args.preset, None, [f"seed={seed}"], "classical", None)
    result = run_pipeline(cap.panoramas, cfg)
    gt_reg = [gt[p.index] for p in result.panoramas]
    variants = {"odometry": (FramesConfig(), odom), "camera_height": (FramesConfig(camera_height=args.camera_height),
                                                                      None), "none": (FramesConfig(), None)}
    rows = []
    for name, (frames, odometry) in variants.items():
        product = MapProduct.from_result(result, cfg.output.cloud_min_opacity, 8, render_poses=[], frames=frames,
                                         odometry=odometry)
        row = {"scene": kind, "seed": seed, "variant": name, "scale_source": product.frame.scale_source.value,
               **frame_metrics(product.map_from_camera, gt_reg), "warnings": product.frame.warnings}
        if product.frame.odometry is not None:
            row["odom_relative_rms"] = product.frame.odometry["relative"]
        rows.append(row)
    return rows


def write_scene_bag(bag: Path, kind: str, seed: int, args: argparse.Namespace) -> Path:
    """A synthetic bag of one scene with the robot's odometry (GT with noise) on ``/odom``."""
    from dataclasses import replace

    from panoimager_ros.synthetic.odometry import odometry_from_gt
    from panoimager_ros.synthetic.scenes import make_capture
    from panoimager_ros.synthetic.trajectories import TrajectoryKind
    from panoimager_ros.synthetic.writer import write_bag

    cap = make_capture(TrajectoryKind(kind), num_panos=4, height=256, seed=seed)
    gt = [p.world_from_cam_gt for p in cap.panoramas if p.world_from_cam_gt is not None]
    odom = odometry_from_gt(gt, [p.stamp for p in cap.panoramas],
                            noise_m=args.noise_m, noise_deg=args.noise_deg, seed=seed)
    return write_bag(replace(cap, odometry=odom), bag)


def score_output(out_dir: Path, gt_bag: Path) -> dict[str, Any]:
    """frame_metrics of a refine output's poses.tum against the bag's /ground_truth/pose at the same stamps."""
    from msg_adapters.poses import pose_msg_to_matrix
    from panoimager_ros.io.bag_io import open_bag
    from panoimager_ros.io.tum import read_tum

    stamps, optical = read_tum(out_dir / "poses.tum")
    body = [p @ make_pose(OPTICAL_FROM_BODY, np.zeros(3)) for p in optical]
    reader = open_bag(gt_bag)
    try:
        conns = [c for c in reader.connections if c.topic == "/ground_truth/pose"]
        gt = {}
        for conn, _t, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            gt[round(msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec, 3)] = pose_msg_to_matrix(msg)
    finally:
        reader.close()
    report = json.loads((out_dir / "report.json").read_text())
    return {"output": str(out_dir), "scale_source": report["frames"]["scale_source"],
            **frame_metrics(body, [gt[round(float(s), 3)] for s in stamps])}


def main(argv: list[str] | None = None) -> int:
    """Entry point: prints one JSON line per scene, seed and variant (or per scored output)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", nargs="+", default=["line", "orbit"], choices=["line", "orbit", "rotation"])
    ap.add_argument("--seeds", nargs="+", type=int, default=[0])
    ap.add_argument("--preset", default="fast")
    ap.add_argument("--noise-m", type=float, default=0.005, help="odometry position noise (m, per sample)")
    ap.add_argument("--noise-deg", type=float, default=0.2, help="odometry rotation noise (deg, per sample)")
    ap.add_argument("--camera-height", type=float, default=1.4, help="frames.camera_height of that variant (GT: 1.4)")
    ap.add_argument("--score", type=Path, help="score this refine output folder instead")
    ap.add_argument("--gt-bag", type=Path, help="the bag --score's output came from")
    ap.add_argument("--write-bag", type=Path, help="write a bag of the first scene and seed (with /odom) instead")
    args = ap.parse_args(argv)
    if args.write_bag is not None:
        print(write_scene_bag(args.write_bag, args.scenes[0], args.seeds[0], args))
        return 0
    if args.score is not None:
        print(json.dumps(score_output(args.score, args.gt_bag)))
        return 0
    for kind in args.scenes:
        for seed in args.seeds:
            for row in _bench_scene(kind, seed, args):
                print(json.dumps(row), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
