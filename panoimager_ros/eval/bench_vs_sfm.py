"""Time to a whole map against SfM's time to poses alone, paired in one run (issue 16's target).

    python -m panoimager_ros.eval.bench_vs_sfm [--preset fast] [--scene line] [--num-panos 4]
        [--height 512] [--runs 2] [--set KEY=VALUE ...] [-o vs_sfm.json]

Alternates, ``--runs`` times: our pipeline (every stage plus writing the outputs, as
``panoimager refine`` does after decoding) and pycolmap 4.2.1's incremental SfM on our 18 charts
of each panorama as a rig (:mod:`.colmap_baseline`, ``ColmapMode.CHARTS``), on the same
procedural panoramas. Each run is its own subprocess, so a run's CPU time (its children's
rusage) and peak RSS (its own ru_maxrss) are its own. Prints each run, the machine's load, and the ratio of the
mean wall times (ours / pycolmap).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from typing import Any

from panoimager_ros.synthetic.trajectories import TrajectoryKind


def run_colmap(scene: str, num_panos: int, height: int) -> dict[str, Any]:
    """Time pycolmap's chart-rig SfM in this process; returns its wall time and what registered."""
    from panoimager_ros.eval.colmap_baseline import ColmapConfig, ColmapMode, run_colmap_baseline
    from panoimager_ros.synthetic.scenes import make_capture

    capture = make_capture(TrajectoryKind(scene), num_panos=num_panos, height=height, seed=0)
    t0 = time.perf_counter()
    r = run_colmap_baseline(capture.panoramas, ColmapMode.CHARTS, cfg=ColmapConfig())
    return {"wall_s": time.perf_counter() - t0, "registered": sum(r.registered), "error": r.error,
            "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0}


def run_ours(preset: str, scene: str, num_panos: int, height: int, overrides: list[str]) -> dict[str, Any]:
    """Time our pipeline plus its outputs in this process (see :func:`.bench_speed.run_one`)."""
    from panoimager_ros.eval.bench_speed import run_one

    r = run_one(preset, num_panos, height, "classical", overrides, kind=TrajectoryKind(scene))
    return {"wall_s": r["total_s"], "stages_s": r["stages_s"], "registered": r.get("registered"),
            "peak_rss_mb": r["peak_rss_mb"]}


def _child(which: str, args: argparse.Namespace) -> dict[str, Any]:
    cmd = [sys.executable, "-m", "panoimager_ros.eval.bench_vs_sfm", "--one", which, "--preset", args.preset,
           "--scene", args.scene, "--num-panos", str(args.num_panos), "--height", str(args.height)]
    for o in args.overrides:
        cmd += ["--set", o]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    load = os.getloadavg()[0]
    out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    row = json.loads(out.strip().splitlines()[-1])
    row.update({"which": which, "cpu_s": (after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime),
                "load_before": load})  # peak_rss_mb: the child's own (RUSAGE_CHILDREN keeps the max of all)
    return row


def summary(rows: list[dict[str, Any]]) -> dict[str, float]:
    """Mean wall and CPU per side and the wall ratio ours / pycolmap."""
    def mean(which: str, key: str) -> float:
        vals = [r[key] for r in rows if r["which"] == which]
        return sum(vals) / len(vals)

    return {"ours_wall_s": mean("ours", "wall_s"), "colmap_wall_s": mean("colmap", "wall_s"),
            "ours_cpu_s": mean("ours", "cpu_s"), "colmap_cpu_s": mean("colmap", "cpu_s"),
            "ratio_wall": mean("ours", "wall_s") / mean("colmap", "wall_s")}


def main(argv: list[str] | None = None) -> int:
    """Alternate the two, print each run and the ratio."""
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--preset", default="fast")
    ap.add_argument("--scene", default=TrajectoryKind.LINE.value, choices=[k.value for k in TrajectoryKind])
    ap.add_argument("--num-panos", type=int, default=4)
    ap.add_argument("--height", type=int, default=512)
    ap.add_argument("--runs", type=int, default=2)
    ap.add_argument("--set", dest="overrides", action="append", default=[])
    ap.add_argument("--one", choices=["ours", "colmap"], help=argparse.SUPPRESS)
    ap.add_argument("-o", "--output")
    args = ap.parse_args(argv)
    if args.one == "ours":
        print(json.dumps(run_ours(args.preset, args.scene, args.num_panos, args.height, args.overrides)))
        return 0
    if args.one == "colmap":
        print(json.dumps(run_colmap(args.scene, args.num_panos, args.height)))
        return 0
    rows = []
    print("| run | what | wall (s) | CPU (s) | peak RSS (MB) | registered | load before |")
    print("|---:|---|---:|---:|---:|---:|---:|")
    for k in range(args.runs):
        for which in ("ours", "colmap"):
            r = _child(which, args)
            rows.append(r)
            print(f"| {k} | {which} | {r['wall_s']:.1f} | {r['cpu_s']:.1f} | {r['peak_rss_mb']:.0f} | "
                  f"{r.get('registered')} | {r['load_before']:.1f} |", flush=True)
    s = summary(rows)
    print(f"\nours {s['ours_wall_s']:.1f} s, pycolmap {s['colmap_wall_s']:.1f} s: ratio {s['ratio_wall']:.2f}x "
          f"(CPU {s['ours_cpu_s']:.1f} s vs {s['colmap_cpu_s']:.1f} s)")
    if args.output:
        with open(args.output, "w") as f:
            json.dump({"rows": rows, "summary": s, "args": vars(args)}, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
