"""The scaling bench's growth exponent, tables and plot (on made-up sweeps: no pipeline run)."""

from __future__ import annotations

import math

import cv2
import pytest

from panoimager_ros.eval import bench_scaling as B


def test_growth_exponent_reads_linear_and_quadratic() -> None:
    sizes = [3.0, 4.0, 5.0, 6.0]
    assert B.growth_exponent(sizes, [2 * s for s in sizes]) == pytest.approx(1.0)
    assert B.growth_exponent(sizes, [0.5 * s * s for s in sizes]) == pytest.approx(2.0)
    assert math.isnan(B.growth_exponent([3.0], [1.0]))


def _sweep(name: str) -> dict:
    pts = [{"value": v, "gaussians": 1000 * v,
            "seconds": {"prior": 0.2 * v * v, "completion": 0.1, "splat": 3.0 * v, "total": 0.2 * v * v + 3 * v + 0.1}}
           for v in (3, 4, 5, 6)]
    return {"name": name, "points": pts,
            "exponent": {k: B.growth_exponent([p["value"] for p in pts], [p["seconds"][k] for p in pts])
                         for k in B.STAGES}}


def test_markdown_and_plot(tmp_path) -> None:
    sweeps = [_sweep("num_panos"), _sweep("gaussians")]
    text = B.markdown(sweeps)
    assert "| exponent | 2.00 | 0.00 | 1.00 |" in text
    path = tmp_path / "s.png"
    B.plot(sweeps, path)
    img = cv2.imread(str(path))
    assert img is not None and img.shape[1] == 2 * 340 and (img < 250).any()
