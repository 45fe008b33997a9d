"""bench_splat's seed table (the statistics are tested in test/eval/test_seed_stats.py; the fits
themselves by test_train and the pipeline tests)."""

import numpy as np
import pytest

from panoimager_ros.core.errors import InputError
from panoimager_ros.eval.bench_splat import METRICS, _seed_table, off_surface_fraction, parse_columns
from panoimager_ros.eval.seed_stats import paired_summary
from panoimager_ros.synthetic.scenes import default_room


def _row(cp: float, hp: float) -> dict[str, float]:
    return {"captured_psnr": cp, "captured_ssim": cp / 100, "heldout_psnr": hp, "heldout_ssim": hp / 100,
            "off_surface_5cm": 0.1}


def test_off_surface_fraction():
    room = default_room()
    lo = np.asarray(room.shell.lo)
    pts = np.array([lo + [3.0, 2.5, 0.0],  # on the floor
                    lo + [3.0, 2.5, 0.04],  # 4 cm above it
                    lo + [3.0, 2.5, 1.4]])  # mid-air in the free centre
    assert off_surface_fraction(room, pts) == 1 / 3
    assert off_surface_fraction(room, pts, tol_m=0.03) == 2 / 3
    assert off_surface_fraction(object(), pts) is None  # e.g. a mesh scene


def test_seed_table_lists_every_column_with_paired_deltas():
    rows = [("Lc+Ld", 0, _row(30.0, 28.0)), ("Lc+Ld", 1, _row(30.2, 28.0)),
            ("all", 0, _row(30.1, 28.2)), ("all", 1, _row(30.3, 28.1))]
    table = _seed_table(paired_summary(rows, "Lc+Ld", METRICS), "Lc+Ld").splitlines()
    assert table[0].startswith("| column | captured PSNR | captured SSIM | held-out PSNR | held-out SSIM |")
    assert len(table) == 4 and table[2].startswith("| Lc+Ld |") and table[3].startswith("| all |")
    assert "0.100 ± 0.000 (2/2)" in table[3] and "0.150 ± 0.071 (2/2)" in table[3]


def test_parse_columns():
    cols = parse_columns(["iso:splat.init_normal_ratio=1.0", "disc: splat.init_normal_ratio=0.5 seed=3", "plain:"])
    assert cols == (("iso", ("splat.init_normal_ratio=1.0",)), ("disc", ("splat.init_normal_ratio=0.5", "seed=3")),
                    ("plain", ()))
    for bad in ("no-colon", ":k=v", "x:novalue"):
        with pytest.raises(InputError, match="--column"):
            parse_columns([bad])
