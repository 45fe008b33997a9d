"""How alike the nadir looks across each set's panoramas (prior/rig_check.py), real and rendered.

    python -m panoimager_ros.eval.bench_rig [--data ../shared/data] [--rows j0 j2 j6 j10 line orbit outdoor oj5]

Prints one line per set: its median pairwise agreement of the band within 25 deg of the nadir and
whether the run would warn of a rig (agreement >= rig_check.AGREEMENT). The real sets are read as
stored (ZInD, Chester); the rendered rows are bench_jitter's at 512 rows, seed 0.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path

import numpy as np

REAL_SETS = (("zind", "zind_living/panos"), ("chester", "chester"))
ROWS = ("j0", "j2", "j6", "j10", "line", "orbit", "outdoor", "oj5")


def line(name: str, images: Sequence[np.ndarray]) -> str:
    """``name: agreement A (N panoramas): rig / no rig`` for one set."""
    from panoimager_ros.prior.rig_check import AGREEMENT, nadir_agreement

    a = nadir_agreement(images)
    if a is None:
        return f"{name}: fewer than 2 panoramas"
    return f"{name}: agreement {a:.2f} ({len(images)} panoramas): {'rig' if a >= AGREEMENT else 'no rig'}"


def main(argv: list[str] | None = None) -> int:
    """Print the agreement of every real set found under --data, then of the rendered rows."""
    import cv2

    from panoimager_ros.eval.bench_jitter import make_row_capture

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=Path(__file__).resolve().parents[3] / "shared" / "data")
    ap.add_argument("--rows", nargs="*", default=list(ROWS))
    args = ap.parse_args(argv)
    for name, sub in REAL_SETS:
        files = sorted((args.data / sub).glob("*.jpg"))
        if not files:
            print(f"{name}: skipped ({args.data / sub} has no photos)")
            continue
        print(line(name, [cv2.cvtColor(cv2.imread(str(f)), cv2.COLOR_BGR2RGB) for f in files]))
    for row in args.rows:
        capture = make_row_capture(row, 512, 0)[0]
        print(line(row, [p.image for p in capture.panoramas]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
