"""bench_splat's seed statistics (the fits themselves are exercised by test_train and the pipeline tests)."""

import math

import pytest

from panoimager_ros.splat.bench_splat import METRICS, _seed_table, paired_summary


def _row(cp: float, hp: float) -> dict[str, float]:
    return {"captured_psnr": cp, "captured_ssim": cp / 100, "heldout_psnr": hp, "heldout_ssim": hp / 100}


def test_paired_summary_known_values():
    rows = [("base", 0, _row(30.0, 28.0)), ("base", 1, _row(31.0, 29.0)),
            ("all", 0, _row(30.5, 28.1)), ("all", 1, _row(31.3, 29.3))]
    s = paired_summary(rows, "base")
    assert s["base"]["seeds"] == [0, 1]
    assert s["base"]["captured_psnr"][0] == pytest.approx(30.5)
    assert s["base"]["captured_psnr"][1] == pytest.approx(math.sqrt(0.5))  # sample std of 30, 31
    # paired: (0.5, 0.3) -> mean 0.4, std sqrt(0.02); unpaired spread (~0.7) would hide it
    assert s["all"]["delta_captured_psnr"][0] == pytest.approx(0.4)
    assert s["all"]["delta_captured_psnr"][1] == pytest.approx(math.sqrt(0.02))
    assert s["all"]["delta_heldout_psnr"][0] == pytest.approx(0.2)
    assert "delta_captured_psnr" not in s["base"]
    assert set(METRICS) <= set(s["all"])


def test_paired_summary_single_seed_and_missing_baseline_seed():
    s = paired_summary([("base", 0, _row(30.0, 28.0)), ("all", 0, _row(29.0, 27.5)), ("x", 5, _row(1, 1))], "base")
    assert s["all"]["delta_heldout_psnr"] == (pytest.approx(-0.5), 0.0)
    assert s["base"]["captured_psnr"][1] == 0.0
    assert "delta_captured_psnr" not in s["x"]  # seed 5 has no baseline run to pair with


def test_seed_table_lists_every_column():
    s = paired_summary([("base", 0, _row(30.0, 28.0)), ("base", 1, _row(30.2, 28.0)),
                        ("all", 0, _row(30.1, 28.2)), ("all", 1, _row(30.3, 28.2))], "base")
    table = _seed_table(s, "base").splitlines()
    assert len(table) == 4 and table[2].startswith("| base |") and table[3].startswith("| all |")
    assert "0.100 ± 0.000" in table[3] and "0.200 ± 0.000" in table[3]
