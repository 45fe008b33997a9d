"""bench_splat's seed table (the statistics are tested in test/bench/test_seed_stats.py; the fits
themselves by test_train and the pipeline tests)."""

from panoimager_ros.bench.seed_stats import paired_summary
from panoimager_ros.splat.bench_splat import METRICS, _seed_table


def _row(cp: float, hp: float) -> dict[str, float]:
    return {"captured_psnr": cp, "captured_ssim": cp / 100, "heldout_psnr": hp, "heldout_ssim": hp / 100}


def test_seed_table_lists_every_column_with_paired_deltas():
    rows = [("Lc+Ld", 0, _row(30.0, 28.0)), ("Lc+Ld", 1, _row(30.2, 28.0)),
            ("all", 0, _row(30.1, 28.2)), ("all", 1, _row(30.3, 28.1))]
    table = _seed_table(paired_summary(rows, "Lc+Ld", METRICS), "Lc+Ld").splitlines()
    assert table[0].startswith("| column | captured PSNR | captured SSIM | held-out PSNR | held-out SSIM |")
    assert len(table) == 4 and table[2].startswith("| Lc+Ld |") and table[3].startswith("| all |")
    assert "0.100 ± 0.000 (2/2)" in table[3] and "0.150 ± 0.071 (2/2)" in table[3]
