"""The ``panoimager`` command: ``refine``, ``batch``, ``render``, ``bench`` and ``replay``.

Every bad input ends with a one-line ``panoimager: error: ...`` naming the input
and a non-zero exit code (2 for input/config errors, 3 for a cancelled job).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from panoimager_ros.cli_checks import (
    EXIT_TERMINATED,
    OneLineParser,
    Terminated,
    install_termination_handler,
    parse_pose,
    print_error,
)
from panoimager_ros.cli_refine import cmd_refine
from panoimager_ros.completion.config import CompletionKind
from panoimager_ros.core.errors import CancelledError, InputError, PanoImagerError
from panoimager_ros.core.presets import Preset
from panoimager_ros.core.versions import check_versions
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
    p.add_argument("--odom-topic", help="bag topic of the robot's nav_msgs/Odometry: metric scale and gravity "
                                        "for the map (see frames.* config keys)")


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
    p.add_argument("--blend", default="auto", choices=["auto", "gaussian", "photos"],
                   help="photos: the captured photos (RESULT/inputs) blended by the map's depth; gaussian: the "
                        "Gaussians alone; auto: photos when RESULT holds them")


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


def cmd_batch(args: argparse.Namespace) -> int:
    """``panoimager batch``: many inputs, each a ``refine`` into ROOT/<name>/ (batch/command.py)."""
    from panoimager_ros.batch.command import cmd_batch as run_batch

    return run_batch(args)


def cmd_render(args: argparse.Namespace) -> int:
    """``panoimager render``: ERP renders of a refinement output at given poses; returns the exit code."""
    from panoimager_ros.cli_checks import check_output_file, check_render_folder, load_model_checked, parse_render_size
    from panoimager_ros.io.atomic import atomic_path, atomic_write_png
    from panoimager_ros.io.blend_inputs import Blend, photo_renderer
    from panoimager_ros.io.tum import read_tum

    height = parse_render_size(args.size)  # every argument is checked before the model is read
    if args.pose:
        pose = parse_pose(args.pose)
        draw, what = photo_renderer(Path(args.result), load_model_checked(args.result), Blend(args.blend))
        check_output_file(args.output, "-o", args.force)  # last: it may create the parent folder
        if args.depth:
            check_output_file(args.depth, "--depth", args.force)
        rgb, depth = draw(pose, height)
        atomic_write_png(args.output, rgb)
        if args.depth:
            with atomic_path(args.depth) as tmp:
                with open(tmp, "wb") as fh:
                    np.save(fh, depth.astype(np.float32))
        print(f"wrote {args.output} ({what})")
        return 0
    if args.depth:
        raise InputError("--depth", "is for --pose only; expected no --depth with --poses")
    _stamps, poses = read_tum(args.poses)
    draw, what = photo_renderer(Path(args.result), load_model_checked(args.result), Blend(args.blend))
    folder = check_render_folder(args.output, args.force)  # last: it creates the folder
    for i, pose in enumerate(poses):
        rgb, _ = draw(pose, height)
        atomic_write_png(folder / f"render_{i:03d}.png", rgb)
    print(f"wrote {len(poses)} renders to {args.output} ({what})")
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
        check_versions()  # an unsupported NumPy/OpenCV/SciPy/PyTorch: one line, exit 2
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
