"""The ``panoimager`` command: ``refine``, ``render``, ``bench`` and ``replay``.

Every bad input ends with a one-line ``panoimager: error: ...`` naming the input
and a non-zero exit code (2 for input/config errors, 3 for a cancelled job).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Optional, Sequence

import numpy as np

from panoimager_ros.errors import CancelledError, InputError, PanoImagerError

EXIT_INPUT = 2
EXIT_CANCELLED = 3


def _refine_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("refine", help="refine a recorded run: bag or ERP image folder -> map")
    p.add_argument("input", help="rosbag2 bag (directory, .mcap or .db3) or a folder of ERP jpg/png images")
    p.add_argument("-o", "--output", required=True, help="output folder (created; replaced atomically)")
    p.add_argument("--preset", default="default", choices=["fast", "default", "quality"])
    p.add_argument("--config", help="YAML file of config keys (nested or dotted)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override one config key (repeatable), e.g. --set splat.iterations=500")
    p.add_argument("--image-topic", help="bag topic of the panoramas (default: the first 2:1 image topic)")
    p.add_argument("--prior", choices=["classical", "da3", "vggt", "oracle"])
    p.add_argument("--completion", choices=["warp_inpaint", "diffusion", "none"])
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


def _bench_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="run the ground-truth benchmark scenes and write a metrics table")
    p.add_argument("-o", "--output", required=True, help="folder for metrics.md, metrics.json and plots")
    p.add_argument("--scenes", nargs="+", default=["rotation", "line", "orbit", "mesh"],
                   help="rotation line orbit mesh (mesh only when ../shared/data is present)")
    p.add_argument("--preset", default="fast", choices=["fast", "default", "quality"])
    p.add_argument("--prior", nargs="+", default=["oracle", "classical"], help="prior backends to evaluate")
    p.add_argument("--height", type=int, default=512, help="panorama height of the generated scenes")
    p.add_argument("--ablation", action="store_true", help="also run the paper's ablation columns")
    p.add_argument("--colmap", action="store_true", help="also run the pycolmap SfM baseline")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="panoimager", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    _refine_parser(sub)
    _render_parser(sub)
    _bench_parser(sub)
    rp = sub.add_parser("replay", help="replay a bag onto ROS 2 topics (see panoimager_replay --help)", add_help=False)
    rp.add_argument("rest", nargs=argparse.REMAINDER)
    return parser


def cmd_refine(args: argparse.Namespace) -> int:
    from panoimager_ros.config import make_config
    from panoimager_ros.inputs import read_frames
    from panoimager_ros.io_utils import ensure_writable_dir
    from panoimager_ros.keyframes import select_keyframes
    from panoimager_ros.outputs import write_outputs
    from panoimager_ros.pipeline import run_pipeline
    from panoimager_ros.progress import ProgressPrinter
    from panoimager_ros.types import Panorama

    overrides = list(args.overrides)
    if args.num_panoramas is not None:
        overrides.append(f"num_panoramas={args.num_panoramas}")
    if args.write_bag:
        overrides.append("output.write_bag=true")
    cfg = make_config(args.preset, args.config, overrides, args.prior, args.completion)
    out = Path(args.output)
    ensure_writable_dir(out.parent if str(out.parent) else Path("."), "output directory")
    frames = read_frames(args.input, args.image_topic)
    if len(frames) < 2:
        raise InputError(args.input, f"need at least 2 usable 2:1 frames, found {len(frames)}")
    picked = select_keyframes([f.image for f in frames], cfg.num_panoramas)
    panos = [Panorama(frames[i].image, frames[i].stamp, k) for k, i in enumerate(picked)]
    print(f"panoimager: {len(frames)} frames, keyframes {picked}", file=sys.stderr)
    result = run_pipeline(panos, cfg, progress=ProgressPrinter())
    paths = write_outputs(result, cfg, out, {"input": str(args.input), "keyframe_indices": picked})
    if cfg.output.write_bag:
        from panoimager_ros.results_bag import write_results_bag

        write_results_bag(result, cfg, out / "results.mcap")
    n = result.fit.model.num_gaussians
    total = sum(result.timings.values())
    print(f"outputs in {paths.root}")
    print(f"summary: {len(panos)} panoramas, {n} Gaussians, prior={cfg.prior.kind.value}, "
          f"{total:.1f}s, warnings={len(result.warnings)}")
    for line in (result.regime, result.selfcheck):
        if line is not None:
            print(f"summary: {line.summary_line()}")
    return 0


def parse_pose(text: str) -> np.ndarray:
    """"tx ty tz qx qy qz qw" (quat xyzw) -> world_from_cam (4, 4)."""
    from panoimager_ros.geometry.se3 import make_pose, quat_wxyz_to_matrix, quat_xyzw_to_wxyz

    try:
        vals = [float(x) for x in text.replace(",", " ").split()]
    except ValueError:
        vals = []
    if len(vals) != 7:
        raise InputError("--pose", f'expected 7 numbers "tx ty tz qx qy qz qw", got {text!r}')
    return make_pose(quat_wxyz_to_matrix(quat_xyzw_to_wxyz(np.array(vals[3:]))), np.array(vals[:3]))


def _parse_size(text: str) -> int:
    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise InputError("--size", f"expected WxH, got {text!r}") from None
    if w != 2 * h or h < 8:
        raise InputError("--size", f"expected a 2:1 size such as 1024x512, got {text}")
    return h


def cmd_render(args: argparse.Namespace) -> int:
    from panoimager_ros.io_utils import atomic_path, atomic_write_png
    from panoimager_ros.splat.model_io import load_model

    height = _parse_size(args.size)
    model = load_model(Path(args.result) / "gaussians.ply")
    from panoimager_ros.outputs import render_panorama

    if args.pose:
        rgb, depth = render_panorama(model, parse_pose(args.pose), height)
        atomic_write_png(args.output, rgb)
        if args.depth:
            with atomic_path(args.depth) as tmp:
                with open(tmp, "wb") as fh:
                    np.save(fh, depth.astype(np.float32))
        print(f"wrote {args.output}")
        return 0
    from panoimager_ros.tum import read_tum

    stamps, poses = read_tum(args.poses)
    for i, pose in enumerate(poses):
        rgb, _ = render_panorama(model, pose, height)
        atomic_write_png(Path(args.output) / f"render_{i:03d}.png", rgb)
    print(f"wrote {len(poses)} renders to {args.output}")
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    from panoimager_ros.bench.harness import run_bench

    run_bench(args)
    return 0


def main(argv: Optional[Sequence[str]] = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["replay"]:
        from panoimager_ros.replay import main as replay_main

        return int(replay_main(argv[1:]) or 0)
    args = build_parser().parse_args(argv)
    handlers = {"refine": cmd_refine, "render": cmd_render, "bench": cmd_bench}
    try:
        return handlers[args.command](args)
    except CancelledError as exc:
        print(f"panoimager: cancelled: {exc}", file=sys.stderr)
        return EXIT_CANCELLED
    except PanoImagerError as exc:
        print(f"panoimager: error: {exc}", file=sys.stderr)
        return EXIT_INPUT
    except KeyboardInterrupt:
        print("panoimager: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
