"""Tests of panoimager_ros/eval/seed_stats.py and seed_table.py."""

from __future__ import annotations

import json
import math

import pytest

from panoimager_ros.core.errors import InputError
from panoimager_ros.eval.seed_stats import markdown_table, paired_summary
from panoimager_ros.eval.seed_table import load_runs, main, run_seed, seed_tables

M = ("a", "b")


def test_paired_summary_known_values():
    rows = [("base", 0, {"a": 30.0, "b": 28.0}), ("base", 1, {"a": 31.0, "b": 29.0}),
            ("all", 0, {"a": 30.5, "b": 27.9}), ("all", 1, {"a": 31.3, "b": 29.3})]
    s = paired_summary(rows, "base", M)
    assert s["base"]["seeds"] == [0, 1]
    assert s["base"]["a"] == (pytest.approx(30.5), pytest.approx(math.sqrt(0.5)))  # sample std of 30, 31
    # paired: (0.5, 0.3) -> mean 0.4, std sqrt(0.02), far below the unpaired spread of ~0.7
    assert s["all"]["delta_a"] == (pytest.approx(0.4), pytest.approx(math.sqrt(0.02)))
    assert s["all"]["wins_a"] == 2
    assert s["all"]["delta_b"][0] == pytest.approx(0.1) and s["all"]["wins_b"] == 1
    assert "delta_a" not in s["base"] and "wins_a" not in s["base"]


def test_paired_summary_single_seed_unpaired_and_missing_metric():
    rows = [("base", 0, {"a": 30.0, "b": None}), ("all", 0, {"a": 29.0, "b": 1.0}), ("x", 5, {"a": 1.0, "b": 1.0})]
    s = paired_summary(rows, "base", M)
    assert s["all"]["delta_a"] == (pytest.approx(-1.0), 0.0) and s["all"]["wins_a"] == 0
    assert s["base"]["a"][1] == 0.0
    assert "b" not in s["base"] and "b" in s["all"] and "delta_b" not in s["all"]  # baseline lacks b
    assert "delta_a" not in s["x"]  # seed 5 has no baseline run to pair with


def test_markdown_table_rows_and_cells():
    rows = [("base", 0, {"psnr": 30.0, "b": 0.8}), ("base", 1, {"psnr": 30.2, "b": 0.8}),
            ("all", 0, {"psnr": 30.1, "b": 0.9}), ("all", 1, {"psnr": 30.4, "b": 0.9})]
    metrics = ("psnr", "b")
    table = markdown_table(paired_summary(rows, "base", metrics), "base", metrics, ("psnr",),
                           {"psnr": "PSNR"}).splitlines()
    assert table[0] == "| column | PSNR | b | Δ PSNR vs base |"
    assert len(table) == 4 and table[2].startswith("| base | 30.10 ± 0.14 | 0.8000 ± 0.0000 |")
    assert table[2].endswith("| – |") and "0.150 ± 0.071 (2/2)" in table[3]


def _write_run(folder, seed, vis, variant_shift):
    folder.mkdir()
    rows = [{"scene": "room_line", "prior": "classical", "variant": v, "method": "panoimager",
             "vis_psnr": vis + d, "ho_psnr": vis - 2 + d, "vis_ssim": 0.9, "ho_ssim": 0.8, "vis_lpips": 0.1,
             "ho_lpips": 0.2} for v, d in (("Lc+Ld", 0.0), ("all", variant_shift))]
    rows.append({"scene": "room_line", "prior": "classical", "method": "colmap", "vis_psnr": 1.0})
    overrides = [] if seed is None else [f"seed={seed}"]
    (folder / "metrics.json").write_text(json.dumps({"args": {"overrides": overrides}, "rows": rows}))


def test_seed_table_reads_bench_folders(tmp_path, capsys):
    _write_run(tmp_path / "s0", None, 30.0, 0.2)
    _write_run(tmp_path / "s1", 1, 31.0, 0.1)
    groups = load_runs([tmp_path / "s0", tmp_path / "s1"])
    assert list(groups) == [("room_line", "classical")] and len(groups[("room_line", "classical")]) == 4
    text = seed_tables([tmp_path / "s0", tmp_path / "s1"])
    assert "seeds [0, 1]" in text and "0.150 ± 0.071 (2/2)" in text
    assert main([str(tmp_path / "s0"), str(tmp_path / "s1")]) == 0
    assert "| all |" in capsys.readouterr().out


def test_seed_table_bad_input_names_it(tmp_path):
    with pytest.raises(InputError, match="metrics.json"):
        load_runs([tmp_path])
    with pytest.raises(InputError, match="seed"):
        run_seed({"args": {"overrides": ["seed=x"]}}, tmp_path)
