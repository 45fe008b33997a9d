"""eval/jitter_pairs.py: paired differences of bench_jitter runs, seed by seed."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from panoimager_ros.eval.jitter_pairs import load_runs, main, paired


def _write(path: Path, seed: int, captured: dict[str, float], skipped: str | None = None,
           preset: str = "fast") -> Path:
    rows = [{"row": r, "preset": preset, "seed": seed, "captured_min": v, "captured_mean": v + 1.0, "yaw_psnr": None,
             "trans_psnr": 20.0} for r, v in captured.items()]
    if skipped:
        rows.append({"row": skipped, "skipped": "no data"})
    path.write_text(json.dumps({"args": {}, "rows": rows}))
    return path


def test_pairs_by_row_and_seed_and_counts_sides(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    base = [_write(tmp_path / f"b{s}.json", s, {"j6": 25.0 + s, "orbit": 28.0}, skipped="mesh") for s in (0, 1, 2)]
    var = [_write(tmp_path / "v0.json", 0, {"j6": 25.5, "orbit": 28.0}),
           _write(tmp_path / "v1.json", 1, {"j6": 25.9, "orbit": 27.9}),
           _write(tmp_path / "v3.json", 3, {"j6": 99.0})]  # seed 3 has no base run: not paired
    assert ("mesh", "fast", 0) not in load_runs(base)
    s = paired(load_runs(base), load_runs(var))
    mean, lo, hi, better, worse, tie, n = s[("j6", "fast")]["captured_min"]
    assert (mean, lo, hi, better, worse, tie, n) == pytest.approx((0.2, -0.1, 0.5, 1, 1, 0, 2))
    assert s[("orbit", "fast")]["captured_min"][3:] == (0, 1, 1, 2)  # worse on seed 1, a tie on seed 0
    assert "yaw_psnr" not in s[("j6", "fast")]  # None in every run: no difference to take
    main(["--base", *map(str, base), "--variant", *map(str, var)])
    out = capsys.readouterr().out
    assert "| j6 | fast | 2 | +0.20 [-0.10..+0.50] (1/1/0)" in out


def test_across_presets_pairs_on_row_and_seed(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    base = [_write(tmp_path / f"f{s}.json", s, {"j6": 25.0}) for s in (0, 1)]
    var = [_write(tmp_path / f"d{s}.json", s, {"j6": 24.0 + s}, preset="default") for s in (0, 1)]
    assert paired(load_runs(base), load_runs(var)) == {}  # by preset: fast and default never pair
    s = paired(load_runs(base, by_preset=False), load_runs(var, by_preset=False))
    assert s[("j6", "any")]["captured_min"] == pytest.approx((-0.5, -1.0, 0.0, 0, 1, 1, 2))
    main(["--base", *map(str, base), "--variant", *map(str, var), "--across-presets"])
    assert "| j6 | any | 2 | -0.50 [-1.00..+0.00] (0/1/1)" in capsys.readouterr().out
