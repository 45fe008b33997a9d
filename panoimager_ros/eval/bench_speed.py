"""End-to-end speed and memory of the pipeline: presets, panorama count N_p, chart resolution.

    python -m panoimager_ros.eval.bench_speed [--presets fast default] [--num-panos 3 4 5 6]
        [--chart-sizes 96 160 256] [--height 512] [--prior classical] [-o speed.json]

Each configuration runs in its own subprocess (``--one``) on a procedural ORBIT capture, so
that peak RSS (ru_maxrss) belongs to that run alone. Capture rendering is excluded from the
timings; every stage of ``run_pipeline`` plus writing the outputs is included.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from panoimager_ros.synthetic.trajectories import TrajectoryKind


def run_one(preset: str, num_panos: int, height: int, prior: str, overrides: list[str],
            kind: TrajectoryKind = TrajectoryKind.ORBIT) -> dict:
    """Time one pipeline run in this process; returns timings (s), registered panoramas and peak RSS (MB)."""
    from panoimager_ros.core.config import make_config
    from panoimager_ros.io.outputs import write_outputs
    from panoimager_ros.pipeline.run import run_pipeline
    from panoimager_ros.synthetic.scenes import make_capture

    capture = make_capture(kind, num_panos=num_panos, height=height, seed=0)
    cfg = make_config(preset, overrides=[f"num_panoramas={num_panos}", *overrides], prior=prior)
    t0 = time.perf_counter()
    result = run_pipeline(capture.panoramas, cfg)
    t1 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        write_outputs(result, cfg, Path(tmp) / "out")
    result.timings["outputs"] = time.perf_counter() - t1
    total = time.perf_counter() - t0
    return {"preset": preset, "num_panos": num_panos, "height": height, "prior": prior, "overrides": overrides,
            "total_s": total, "stages_s": result.timings, "gaussians": result.fit.model.num_gaussians,
            "registered": len(result.panoramas),
            "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0}


def _subprocess(preset: str, num_panos: int, height: int, prior: str, overrides: list[str]) -> dict:
    cmd = [sys.executable, "-m", "panoimager_ros.eval.bench_speed", "--one", "--presets", preset,
           "--num-panos", str(num_panos), "--height", str(height), "--prior", prior]
    for o in overrides:
        cmd += ["--set", o]
    out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def _row(r: dict) -> str:
    st = r["stages_s"]
    extra = " ".join(r["overrides"]) or "-"
    return (f"| {r['preset']} | {r['num_panos']} | {extra} | {r['total_s']:.1f} | {st.get('prior', 0):.1f} | "
            f"{st.get('completion', 0):.1f} | {st.get('splat', 0):.1f} | {st.get('outputs', 0):.1f} | "
            f"{r['gaussians']} | "
            f"{r['peak_rss_mb']:.0f} |")


def main(argv: list[str] | None = None) -> int:
    """Time the pipeline per preset and panorama count and print the table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--presets", nargs="+", default=["fast", "default"])
    ap.add_argument("--num-panos", type=int, nargs="+", default=[4])
    ap.add_argument("--chart-sizes", type=int, nargs="*", default=[])
    ap.add_argument("--height", type=int, default=512, help="panorama height (1024x512 by default)")
    ap.add_argument("--prior", default="classical")
    ap.add_argument("--set", dest="overrides", action="append", default=[])
    ap.add_argument("--one", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("-o", "--output", help="also write the rows as JSON")
    args = ap.parse_args(argv)
    if args.one:
        print(json.dumps(run_one(args.presets[0], args.num_panos[0], args.height, args.prior, args.overrides)))
        return 0
    jobs = [(p, n, list(args.overrides)) for p in args.presets for n in args.num_panos]
    jobs += [(args.presets[0], args.num_panos[0], [*args.overrides, f"charts.size={s}"]) for s in args.chart_sizes]
    print("| preset | N_p | overrides | total (s) | prior (s) | completion (s) | splat (s) | outputs (s) | Gaussians "
          "| peak RSS (MB) |")
    print("|---|---:|---|---:|---:|---:|---:|---:|---:|---:|")
    rows = []
    for preset, n, ov in jobs:
        rows.append(_subprocess(preset, n, args.height, args.prior, ov))
        print(_row(rows[-1]), flush=True)
    if args.output:
        Path(args.output).write_text(json.dumps(rows, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
