"""Rasterizer speed and memory: forward+backward time against Gaussian count and image size.

    python -m panoimager_ros.eval.bench_raster [--counts 5000 20000 50000] [--sizes 128 256] [--threads 2]

Each figure is the median of ``--repeats`` timed forward+backward passes (after one warm-up)
of the CPU reference rasterizer on random Gaussians in front of the camera, with the loss
``rgb.sum() + 0.01 * depth.sum()``. Peak memory is the process's maximum RSS so far.
"""

from __future__ import annotations

import argparse
import resource
import statistics
import sys
import time

import torch

from panoimager_ros.geometry.pinhole import intrinsics_from_fov
from panoimager_ros.splat.rasterize import RasterBackend, render


def random_scene(n: int, seed: int = 0) -> dict[str, torch.Tensor]:
    """N Gaussians with means in [-2, 2]^2 x [2, 6] (camera frame = world), scales 1-5 cm."""
    g = torch.Generator().manual_seed(seed)
    means = torch.rand(n, 3, generator=g) * torch.tensor([4.0, 4.0, 4.0]) + torch.tensor([-2.0, -2.0, 2.0])
    quats = torch.nn.functional.normalize(torch.randn(n, 4, generator=g), dim=-1)
    scales = 0.01 + 0.04 * torch.rand(n, 3, generator=g)
    opac = 0.2 + 0.7 * torch.rand(n, generator=g)
    colors = torch.rand(n, 3, generator=g)
    return {"means": means, "quats_wxyz": quats, "scales": scales, "opacities": opac, "colors": colors}


def time_forward_backward(n: int, size: int, repeats: int, backend: RasterBackend) -> float:
    """Median seconds of one forward+backward at size x size (FoV 90)."""
    params = {k: v.clone().requires_grad_(True) for k, v in random_scene(n).items()}
    k = torch.from_numpy(intrinsics_from_fov(90.0, size, size)).float()
    pose = torch.eye(4)
    times = []
    for i in range(repeats + 1):
        t0 = time.perf_counter()
        out = render(**params, cam_from_world=pose, K=k, width=size, height=size, backend=backend)
        (out.rgb.sum() + 0.01 * out.depth.sum()).backward()
        if i > 0:
            times.append(time.perf_counter() - t0)
        for p in params.values():
            p.grad = None
    return statistics.median(times)


def peak_rss_mb() -> float:
    """Peak resident set size of this process so far, MiB."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def main(argv: list[str] | None = None) -> int:
    """Time the rasterizer backends and print the table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--counts", type=int, nargs="+", default=[5000, 20000, 50000])
    ap.add_argument("--sizes", type=int, nargs="+", default=[128, 256])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--backend", default="auto", choices=[b.value for b in RasterBackend])
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    backend = RasterBackend(args.backend)
    print(f"| Gaussians | size | fwd+bwd (s) | it/s | peak RSS (MB) |  threads={args.threads}")
    print("|---:|---:|---:|---:|---:|")
    for size in args.sizes:
        for n in args.counts:
            t = time_forward_backward(n, size, args.repeats, backend)
            print(f"| {n} | {size} | {t:.3f} | {1.0 / t:.2f} | {peak_rss_mb():.0f} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
