"""The kernel bench: it records a fit's kernel inputs, times them, and refuses a build whose results differ."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from panoimager_ros.eval import bench_kernels as B
from panoimager_ros.splat import rasterize_cpp

TINY = ["max_pano_height=32", "charts.size=16", "completion.num_targets=2", "completion.size=16",
        "completion.pano_height=16", "splat.iterations=6", "splat.init_budget=400", "splat.max_gaussians=800",
        "splat.densify.start_iter=2", "output.render_height=16"]

needs_cpp = pytest.mark.skipif(not rasterize_cpp.available(), reason="C++ rasterizer not built")


@needs_cpp
def test_record_then_time(tmp_path: Path) -> None:
    paths = B.record(tmp_path, "fast", "line", [2, 5], height=32, overrides=TINY)
    assert [p.name for p in paths] == ["step_2.pt", "step_5.pt"]
    rec = torch.load(paths[0])
    assert len(rec["backward"]) == 17 and len(rec["binning"]) == 10
    r = B.time_inputs(paths, rounds=2)
    assert set(r["ms"]) == set(B.PARTS)
    assert all(0 < v["min"] <= v["median"] for v in r["ms"].values())
    assert B.main(["--inputs", str(tmp_path), "--rounds", "1"]) == 0


@needs_cpp
def test_a_build_with_other_results_is_refused(tmp_path: Path) -> None:
    paths = B.record(tmp_path, "fast", "line", [3], height=32, overrides=TINY)
    rec = torch.load(paths[0])
    rec["backward"][6] = rec["backward"][6] * 0.5  # the recorded transmittance no longer matches
    torch.save(rec, paths[0])
    with pytest.raises(SystemExit, match="differs"):
        B.time_inputs(paths, rounds=1)


@needs_cpp
def test_no_inputs_is_one_clear_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert B.main(["--inputs", str(tmp_path)]) == 2
    assert "no step_*.pt" in capsys.readouterr().out
