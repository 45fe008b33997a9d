"""Tests of panoimager_ros/eval/bench_rig.py: one line per set, the rig named only where the nadir agrees."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from panoimager_ros.eval import bench_rig

H = 64


def _shots(tripod: bool) -> list[np.ndarray]:
    rng = np.random.default_rng(1)
    out = []
    for _ in range(3):
        img = rng.integers(60, 200, (H, 2 * H, 3), dtype=np.uint8)
        if tripod:
            img[H - 5:] = 10
        out.append(img)
    return out


def test_line_names_a_rig_only_where_the_nadir_agrees() -> None:
    assert bench_rig.line("a", _shots(True)).endswith(": rig")
    assert bench_rig.line("b", _shots(False)).endswith(": no rig")
    assert "fewer than 2" in bench_rig.line("c", _shots(True)[:1])


def test_main_reads_the_real_sets_and_skips_absent_ones(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    folder = tmp_path / "zind_living" / "panos"
    folder.mkdir(parents=True)
    for k, img in enumerate(_shots(True)):
        cv2.imwrite(str(folder / f"p{k}.jpg"), img, [cv2.IMWRITE_JPEG_QUALITY, 95])
    assert bench_rig.main(["--data", str(tmp_path), "--rows"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("zind: agreement") and out[0].endswith(": rig")
    assert out[1].startswith("chester: skipped")


def test_renders_are_judged_over_the_directions_above_the_cap(tmp_path: Path,
                                                              capsys: pytest.CaptureFixture[str]) -> None:
    # the map matches its input everywhere but at the nadir's bottom 10 rows of 90 (20 deg): infinite above,
    # and bench_rig names that; a run judged with the nadir in would read the error
    rng = np.random.default_rng(2)
    h = 90
    src = rng.integers(0, 256, (h, 2 * h, 3), dtype=np.uint8)
    ren = src.copy()
    ren[h - 10:] = 0
    out = tmp_path / "run"
    (out / "renders").mkdir(parents=True)
    cv2.imwrite(str(out / "renders" / "render_000.png"), np.concatenate([src, ren], 1))
    pair = cv2.imread(str(out / "renders" / "render_000.png"))
    assert bench_rig.kept_psnr(pair, 20.0) == pytest.approx(120.0)  # identical above the cap (the 1e-12 floor)
    assert bench_rig.kept_psnr(pair, 18.0) < 30.0  # one nadir row in: the error counts
    whole = -10 * np.log10(np.mean((src.astype(float) - ren.astype(float)) ** 2 / 255 ** 2))
    assert bench_rig.kept_psnr(pair, 0.0) == pytest.approx(whole, rel=1e-9)
    assert bench_rig.main(["--renders", str(out)]) == 0
    assert "more than 20 deg from the nadir 120.00 dB (mean 120.00)" in capsys.readouterr().out
    assert bench_rig.main(["--renders", str(tmp_path / "none")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "none" in err and "renders/render_NNN.png" in err
