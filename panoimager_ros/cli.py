"""The ``panoimager`` command: ``refine``, ``batch``, ``render``, ``bench`` and ``replay``.

Every bad input ends with a one-line ``panoimager: error: ...`` naming the input
and a non-zero exit code (2 for input/config errors, 3 for a cancelled job).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

import numpy as np

from panoimager_ros.cli_checks import (
    EXIT_TERMINATED,
    OneLineParser,
    Terminated,
    install_termination_handler,
    parse_pose,
    print_error,
)
from panoimager_ros.completion.config import CompletionKind
from panoimager_ros.core.errors import CancelledError, InputError, PanoImagerError
from panoimager_ros.core.presets import Preset
from panoimager_ros.prior.kinds import PriorKind

EXIT_INPUT = 2
EXIT_CANCELLED = 3
PRESETS = [p.value for p in Preset]  # the choices derive from the enums
PRIORS = [k.value for k in PriorKind]
COMPLETIONS = [k.value for k in CompletionKind]


def _refine_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("refine", help="refine a recorded run: bag or ERP image folder -> map")
    p.add_argument("input", help="rosbag2 bag (directory, .mcap or .db3) or a folder of ERP jpg/png images")
    p.add_argument("-o", "--output", required=True,
                   help="output folder: new, empty, or a previous panoimager output (replaced atomically)")
    p.add_argument("--force", action="store_true",
                   help="also replace an older/incomplete output (only output files, never other files)")
    p.add_argument("--preset", default=Preset.DEFAULT.value, choices=PRESETS)
    p.add_argument("--config", help="YAML file of config keys (nested or dotted)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override one config key (repeatable), e.g. --set splat.iterations=500")
    p.add_argument("--image-topic", help="bag topic of the panoramas (default: the first 2:1 image topic)")
    p.add_argument("--prior", choices=PRIORS)
    p.add_argument("--completion", choices=COMPLETIONS)
    p.add_argument("--num-panoramas", type=int, help="keyframes to select (3-6, default 4)")
    p.add_argument("--write-bag", action="store_true", help="also write results.mcap (cloud, poses, renders)")


def _render_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("render", help="render ERP panoramas from a refinement output folder")
    p.add_argument("result", help="a `panoimager refine` output folder (holds gaussians.ply)")
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--pose", help='world_from_camera "tx ty tz qx qy qz qw" (optical frame, quat xyzw)')
    g.add_argument("--poses", help="TUM file of poses to render")
    p.add_argument("--size", default="1024x512", help="WxH of the ERP render (W = 2H)")
    p.add_argument("-o", "--output", required=True, help="PNG file (--pose) or folder (--poses)")
    p.add_argument("--depth", help="also write the ray depth as .npy (--pose only)")
    p.add_argument("--force", action="store_true", help="replace existing output files (never folders)")


def _bench_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="run the ground-truth benchmark scenes and write a metrics table")
    p.add_argument("-o", "--output", required=True, help="folder for metrics.md, metrics.json and plots")
    p.add_argument("--scenes", nargs="+", default=["rotation", "line", "orbit", "mesh"],
                   choices=["rotation", "line", "orbit", "mesh"],
                   help="rotation line orbit mesh (mesh only when ../shared/data is present)")
    p.add_argument("--preset", default=Preset.FAST.value, choices=PRESETS)
    p.add_argument("--prior", nargs="+", default=[PriorKind.ORACLE.value, PriorKind.CLASSICAL.value], choices=PRIORS,
                   help="prior backends to evaluate")
    p.add_argument("--height", type=int, default=512, help="panorama height of the generated scenes")
    p.add_argument("--ablation", action="store_true", help="also run the paper's ablation columns")
    p.add_argument("--colmap", action="store_true", help="also run the pycolmap SfM baseline")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")


def build_parser() -> argparse.ArgumentParser:
    """The ``panoimager`` argument parser with its five verbs."""
    parser = OneLineParser(prog="panoimager", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    _refine_parser(sub)
    from panoimager_ros.batch.command import add_batch_parser  # beside the CLI: its tasks call cmd_refine

    add_batch_parser(sub, sub.choices["refine"])
    _render_parser(sub)
    _bench_parser(sub)
    rp = sub.add_parser("replay", help="replay a bag onto ROS 2 topics (see panoimager_replay --help)", add_help=False)
    rp.add_argument("rest", nargs=argparse.REMAINDER)
    return parser


def cmd_refine(args: argparse.Namespace) -> int:
    """``panoimager refine``: input -> keyframes -> pipeline -> output folder; returns the exit code."""
    from panoimager_ros.core.config import make_config
    from panoimager_ros.core.keyframes import select_keyframes
    from panoimager_ros.core.pipeline import run_pipeline
    from panoimager_ros.core.progress import ProgressPrinter
    from panoimager_ros.core.types import Panorama
    from panoimager_ros.io.atomic import ensure_writable_dir
    from panoimager_ros.io.inputs import read_frames
    from panoimager_ros.io.output_contract import check_refine_output
    from panoimager_ros.io.outputs import write_outputs

    overrides = list(args.overrides)
    if args.num_panoramas is not None:
        overrides.append(f"num_panoramas={args.num_panoramas}")
    if args.write_bag:
        overrides.append("output.write_bag=true")
    cfg = make_config(args.preset, args.config, overrides, args.prior, args.completion)
    out = check_refine_output(args.output, [args.input], args.force)  # before any work: never lose a user's files
    ensure_writable_dir(out.parent, "output directory")
    frames = read_frames(args.input, args.image_topic)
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
    paths = write_outputs(result, cfg, out, {"input": str(args.input), "keyframe_indices": picked}, force=args.force)
    if cfg.output.write_bag:
        from panoimager_ros.io.results_bag import write_results_bag

        write_results_bag(result, cfg, out / "results.mcap")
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


def cmd_batch(args: argparse.Namespace) -> int:
    """``panoimager batch``: many inputs, each a ``refine`` into ROOT/<name>/ (batch/command.py)."""
    from panoimager_ros.batch.command import cmd_batch as run_batch

    return run_batch(args)


def cmd_render(args: argparse.Namespace) -> int:
    """``panoimager render``: ERP renders of a refinement output at given poses; returns the exit code."""
    from panoimager_ros.cli_checks import check_output_file, check_render_folder, load_model_checked, parse_render_size
    from panoimager_ros.io.atomic import atomic_path, atomic_write_png
    from panoimager_ros.io.outputs import render_panorama
    from panoimager_ros.io.tum import read_tum

    height = parse_render_size(args.size)  # every argument is checked before the model is read
    if args.pose:
        pose = parse_pose(args.pose)
        model = load_model_checked(args.result)
        check_output_file(args.output, "-o", args.force)  # last: it may create the parent folder
        if args.depth:
            check_output_file(args.depth, "--depth", args.force)
        rgb, depth = render_panorama(model, pose, height)
        atomic_write_png(args.output, rgb)
        if args.depth:
            with atomic_path(args.depth) as tmp:
                with open(tmp, "wb") as fh:
                    np.save(fh, depth.astype(np.float32))
        print(f"wrote {args.output}")
        return 0
    if args.depth:
        raise InputError("--depth", "is for --pose only; expected no --depth with --poses")
    _stamps, poses = read_tum(args.poses)
    model = load_model_checked(args.result)
    folder = check_render_folder(args.output, args.force)  # last: it creates the folder
    for i, pose in enumerate(poses):
        rgb, _ = render_panorama(model, pose, height)
        atomic_write_png(folder / f"render_{i:03d}.png", rgb)
    print(f"wrote {len(poses)} renders to {args.output}")
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    """``panoimager bench``: the ground-truth benchmark scenes; returns the exit code."""
    from panoimager_ros.cli_checks import check_bench_output
    from panoimager_ros.eval.harness import run_bench
    from panoimager_ros.io.inputs import MIN_PANO_HEIGHT, MIN_SIZE_REASON

    if args.height < MIN_PANO_HEIGHT:
        raise InputError("--height", f"expected at least {MIN_PANO_HEIGHT} ({MIN_SIZE_REASON}), got {args.height}")
    check_bench_output(args.output)
    run_bench(args)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``panoimager`` command: one line and a non-zero code on any bad input."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["replay"]:
        from panoimager_ros.ros.replay_cli import main as replay_main

        return int(replay_main(argv[1:]) or 0)
    args = build_parser().parse_args(argv)
    handlers = {"refine": cmd_refine, "batch": cmd_batch, "render": cmd_render, "bench": cmd_bench}
    restore_signals = install_termination_handler()
    try:
        return handlers[args.command](args)
    except CancelledError as exc:
        print(f"panoimager: cancelled: {exc}", file=sys.stderr)
        return EXIT_CANCELLED
    except PanoImagerError as exc:
        print_error("panoimager", exc)
        return EXIT_INPUT
    except KeyboardInterrupt:
        print("panoimager: interrupted", file=sys.stderr)
        return 130
    except Terminated:
        print("panoimager: terminated", file=sys.stderr)
        return EXIT_TERMINATED
    finally:
        restore_signals()


if __name__ == "__main__":
    sys.exit(main())
