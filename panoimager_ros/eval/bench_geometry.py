"""Speed of the geometry core: chart decomposition, spherical blending, RGB-D warping.

    python -m panoimager_ros.eval.bench_geometry [--height 512] [--chart-size 256]

Each figure is the best of 3 runs on random data (the warps use random depth, so most pixels
are dropped as depth edges: an upper bound on the cost of a real warp's bookkeeping).
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from panoimager_ros.geometry import charts as ch
from panoimager_ros.geometry import warp


def best_of(fn: Callable[[], Any], n: int = 3) -> tuple[float, Any]:
    """Best wall time of ``n`` calls of ``fn`` and its last result."""
    best, out = float("inf"), None
    for _ in range(n):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def main(argv: list[str] | None = None) -> int:
    """Time the geometry core and print the table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--height", type=int, default=512)
    ap.add_argument("--chart-size", type=int, default=256)
    args = ap.parse_args(argv)
    h, s = args.height, args.chart_size
    rng = np.random.default_rng(0)
    pano = rng.integers(0, 255, (h, 2 * h, 3), dtype=np.uint8)
    cfg = ch.ChartConfig(size=s)
    k = ch.chart_intrinsics(cfg)
    rows = []
    dt, charts = best_of(lambda: ch.decompose(pano, 0, cfg))
    rows.append((f"decompose: 18 charts of {s}^2 from {2 * h}x{h}", dt))
    dt, _ = best_of(lambda: ch.blend_to_erp([c.image for c in charts], [c.K for c in charts],
                                            [c.pano_from_chart for c in charts], h, 2 * h))
    rows.append((f"blend_to_erp: 18 charts -> {2 * h}x{h}", dt))
    depth = rng.uniform(1, 5, (h, 2 * h))
    dt, _ = best_of(lambda: warp.warp_erp_to_pinhole(pano, depth, np.eye(4), k, np.eye(4), (s, s)))
    rows.append((f"warp_erp_to_pinhole: {2 * h}x{h} -> {s}^2", dt))
    dz = rng.uniform(1, 5, (s, s))
    dt, _ = best_of(lambda: warp.warp_pinhole_to_pinhole(charts[0].image, dz, k, np.eye(4), k, np.eye(4), (s, s)))
    rows.append((f"warp_pinhole_to_pinhole: {s}^2", dt))
    print("| operation | best of 3 (s) |\n|---|---:|")
    for name, t in rows:
        print(f"| {name} | {t:.3f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
