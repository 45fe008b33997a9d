"""The C++ rasterizer's kernels alone, on the inputs of a real fit: compositing forward, backward, binning.

    python -m panoimager_ros.eval.bench_kernels --record DIR [--preset fast] [--scene line] [--steps 200 500 800]
        [--height 512] [--set KEY=VALUE ...]
    python -m panoimager_ros.eval.bench_kernels --inputs DIR [--rounds 15] [--threads 1] [-o kernels.json]

``--record`` runs the pipeline once (procedural capture, 4 panoramas of 1024x512) and saves the
kernels' arguments at the given fit steps (``step_S.pt``: the compositing backward's arguments,
which hold the forward's, and the binning's). ``--inputs`` times the kernel build of *this* tree
on them: each round runs every recorded step twice per kernel; it prints the minimum and the
median over the rounds (ms per step, summed over the recorded steps) and checks that the
forward's transmittance and stop positions are those that were recorded (a kernel that changes
results is not a speed-up; recordings hold the scalar walk, and the AVX2 walk of
csrc/composite_simd.cpp, timed unless ``--scalar``, must match them to float32 rounding). To
compare two trees, record once, then run ``--inputs`` from each tree in turn (``PYTHONPATH=TREE``)
in one sitting.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch

from panoimager_ros.splat import rasterize_cpp

PARTS = ("forward", "backward", "binning")  # the timed kernels


def record(out_dir: Path, preset: str, scene: str, steps: list[int], height: int = 512,
           overrides: list[str] | None = None) -> list[Path]:
    """Run one pipeline and save the kernels' arguments at ``steps`` (1-based counts of backward calls)."""
    from panoimager_ros.core.config import make_config
    from panoimager_ros.pipeline.run import run_pipeline
    from panoimager_ros.synthetic.scenes import make_capture
    from panoimager_ros.synthetic.trajectories import TrajectoryKind

    ext = rasterize_cpp._kernel()
    ext.composite_simd(False)  # recordings hold the scalar walk's results (check_same compares bitwise)
    out_dir.mkdir(parents=True, exist_ok=True)
    calls, pending, written = {"backward": 0}, {}, []

    def save(args: tuple[Any, ...]) -> list[Any]:
        return [a.clone() if isinstance(a, torch.Tensor) else a for a in args]

    class Recorder:
        def __getattr__(self, name: str) -> Any:
            fn = getattr(ext, name)
            if name == "bin_blocks":
                def bin_blocks(*args: Any) -> Any:
                    if calls["backward"] + 1 in steps:
                        pending["binning"] = save(args)
                    return fn(*args)
                return bin_blocks
            if name == "composite_backward":
                def backward(*args: Any) -> Any:
                    calls["backward"] += 1
                    if calls["backward"] in steps and "binning" in pending:
                        path = out_dir / f"step_{calls['backward']}.pt"
                        torch.save({"backward": save(args), "binning": pending.pop("binning")}, path)
                        written.append(path)
                    return fn(*args)
                return backward
            return fn

    capture = make_capture(TrajectoryKind(scene), num_panos=4, height=height, seed=0)
    cfg = make_config(preset, overrides=["num_panoramas=4", *(overrides or [])], prior="classical")
    original = rasterize_cpp._kernel
    rasterize_cpp._kernel = lambda: Recorder()  # type: ignore[assignment,return-value]
    try:
        run_pipeline(capture.panoramas, cfg)
    finally:
        rasterize_cpp._kernel = original
    return written


def _calls(ext: Any, rec: dict[str, list[Any]]) -> dict[str, Callable[[], Any]]:
    b = rec["backward"]
    fwd_args = (*b[:6], *b[10:])  # m2d, conics, opacities, feats, offsets, ids | geometry and constants
    return {"forward": lambda: ext.composite_forward(*fwd_args), "backward": lambda: ext.composite_backward(*b),
            "binning": lambda: ext.bin_blocks(*rec["binning"])}


def check_same(ext: Any, rec: dict[str, list[Any]], simd: bool) -> None:
    """The forward must reproduce the recorded stop positions, and its transmittance: bitwise for the
    scalar walk (recordings are made with it), to float32 rounding (1e-5) for the AVX2 walk.
    """
    ext.composite_simd(simd)
    out = _calls(ext, rec)["forward"]()
    t_rec, last_rec = rec["backward"][6], rec["backward"][7]
    same_t = torch.allclose(out[2], t_rec, atol=1e-5, rtol=1e-5) if simd else torch.equal(out[2], t_rec)
    if not (same_t and torch.equal(out[3], last_rec)):
        raise SystemExit("bench_kernels: this build's forward differs from the recorded one; not a speed comparison")


def time_inputs(paths: list[Path], rounds: int, simd: bool = True) -> dict[str, Any]:
    """Minimum and median (over rounds) of the summed per-step time of each part, in ms; ``simd`` False
    times the scalar compositing walk (the AVX2 one, csrc/composite_simd.cpp, needs a CPU with AVX2 + FMA).
    """
    ext = rasterize_cpp._kernel()
    simd = simd and bool(ext.composite_simd_supported())
    recs = [torch.load(p) for p in paths]
    for rec in recs:
        check_same(ext, rec, simd)
    per_part: dict[str, list[float]] = {p: [] for p in PARTS}
    for _ in range(rounds):
        for part in PARTS:
            total = 0.0
            for rec in recs:
                fn = _calls(ext, rec)[part]
                t0 = time.perf_counter()
                fn()
                fn()
                total += (time.perf_counter() - t0) / 2.0
            per_part[part].append(1e3 * total)
    return {"library": str(rasterize_cpp.build_ext.library_path().name), "steps": [p.name for p in paths], "simd": simd,
            "threads": torch.get_num_threads(), "load": os.getloadavg()[0],
            "ms": {p: {"min": min(v), "median": statistics.median(v)} for p, v in per_part.items()}}


def main(argv: list[str] | None = None) -> int:
    """Record kernel inputs from a fit, or time this tree's kernels on them."""
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    mode = ap.add_mutually_exclusive_group(required=True)
    mode.add_argument("--record", type=Path, help="run a fit and save its kernel inputs here")
    mode.add_argument("--inputs", type=Path, help="time the kernels on the inputs saved here")
    ap.add_argument("--preset", default="fast")
    ap.add_argument("--scene", default="line")
    ap.add_argument("--steps", type=int, nargs="+", default=[200, 500, 800])
    ap.add_argument("--height", type=int, default=512, help="panorama height of the recorded capture")
    ap.add_argument("--set", dest="overrides", action="append", default=[], help="config override for --record")
    ap.add_argument("--rounds", type=int, default=15)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--scalar", action="store_true", help="time the scalar compositing walk, not the AVX2 one")
    ap.add_argument("-o", "--output", type=Path)
    args = ap.parse_args(argv)
    if not rasterize_cpp.available():
        print("bench_kernels: the C++ kernel is not built (python -m panoimager_ros.splat.build_ext)")
        return 2
    if args.record is not None:
        for p in record(args.record, args.preset, args.scene, sorted(args.steps), args.height, args.overrides):
            print(f"recorded {p}")
        return 0
    paths = sorted(args.inputs.glob("step_*.pt"))
    if not paths:
        print(f"bench_kernels: no step_*.pt in {args.inputs} (record them with --record)")
        return 2
    torch.set_num_threads(args.threads)
    r = time_inputs(paths, args.rounds, simd=not args.scalar)
    walk = "AVX2" if r["simd"] else "scalar"
    parts = ", ".join(f"{p} {v['min']:.2f} / {v['median']:.2f} ms" for p, v in r["ms"].items())
    print(f"{r['library']} ({walk} walk), {len(paths)} steps, {r['threads']} thread(s), load {r['load']:.1f}: "
          f"{parts} (min / median)")
    if args.output:
        args.output.write_text(json.dumps(r, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
