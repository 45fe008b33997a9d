"""``panoimager refine``: one input (bag or image folder) -> keyframes -> pipeline -> output folder.

Its own module below :mod:`panoimager_ros.cli` (which parses the arguments) and
:mod:`panoimager_ros.batch` (whose tasks each run it), so neither imports the other for it.
"""

from __future__ import annotations

import argparse
import sys

from panoimager_ros.core.errors import InputError


def cmd_refine(args: argparse.Namespace) -> int:
    """``panoimager refine``: input -> keyframes -> pipeline -> output folder; returns the exit code."""
    from panoimager_ros.core.config import make_config
    from panoimager_ros.core.keyframes import select_keyframes
    from panoimager_ros.core.progress import ProgressPrinter
    from panoimager_ros.core.types import Panorama
    from panoimager_ros.io.atomic import ensure_writable_dir
    from panoimager_ros.io.inputs import read_frames
    from panoimager_ros.io.output_contract import check_refine_output
    from panoimager_ros.io.outputs import write_outputs
    from panoimager_ros.pipeline.run import run_pipeline

    overrides = list(args.overrides)
    if args.num_panoramas is not None:
        overrides.append(f"num_panoramas={args.num_panoramas}")
    if args.write_bag:
        overrides.append("output.write_bag=true")
    cfg = make_config(args.preset, args.config, overrides, args.prior, args.completion)
    out = check_refine_output(args.output, [args.input], args.force)  # before any work: never lose a user's files
    ensure_writable_dir(out.parent, "output directory")
    frames = read_frames(args.input, args.image_topic)
    odometry = None
    if args.odom_topic:
        from panoimager_ros.io.odometry import read_odometry

        odometry = read_odometry(args.input, args.odom_topic)  # before the pipeline: a bad topic fails at once
    if len(frames) < 2:
        raise InputError(args.input, f"need at least 2 usable 2:1 frames, found {len(frames)}")
    picked = select_keyframes([f.image for f in frames], cfg.num_panoramas)
    panos = [Panorama(frames[i].image, frames[i].stamp, k) for k, i in enumerate(picked)]
    print(f"panoimager: {len(frames)} frames, keyframes {picked}", file=sys.stderr)
    from panoimager_ros.prior.failure_report import RegistrationError, write_failure_report

    try:
        result = run_pipeline(panos, cfg, progress=ProgressPrinter())
    except RegistrationError as exc:  # the reasons go to report.json, then the one-line error
        path = write_failure_report(out, exc, {"input": str(args.input), "keyframe_indices": picked})
        print(f"panoimager: failure report in {path}", file=sys.stderr)
        raise
    paths = write_outputs(result, cfg, out, {"input": str(args.input), "keyframe_indices": picked}, force=args.force,
                          odometry=odometry)
    if cfg.output.write_bag:
        from panoimager_ros.io.results_bag import write_results_bag

        write_results_bag(result, cfg, out / "results.mcap", odometry=odometry)
    n = result.fit.model.num_gaussians
    total = sum(result.timings.values())
    print(f"outputs in {paths.root}")
    print(f"summary: {len(result.panoramas)} of {len(panos)} panoramas registered, {n} Gaussians, "
          f"prior={cfg.prior.kind.value}, "
          f"{total:.1f}s, warnings={len(result.warnings)}")
    for line in (result.regime, result.selfcheck):
        if line is not None:
            print(f"summary: {line.summary_line()}")
    return 0
