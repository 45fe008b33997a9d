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
