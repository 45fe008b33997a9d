"""How alike the nadir looks across each set's panoramas (prior/rig_check.py), real and rendered; and
refine outputs with and without a rig mask judged over the same directions.

    python -m panoimager_ros.eval.bench_rig [--data ../shared/data] [--rows j0 j2 j6 j10 line orbit outdoor oj5]
    python -m panoimager_ros.eval.bench_rig --renders OUT_A OUT_B ... [--cap-deg 20]

Prints one line per set: its median pairwise agreement of the band within 25 deg of the nadir and
whether the run would warn of a rig (agreement >= rig_check.AGREEMENT). The real sets are read as
stored (ZInD, Chester); the rendered rows are bench_jitter's at 512 rows, seed 0.

``--renders``: each ``panoimager refine`` output's ``renders/render_NNN.png`` (input | map) scored as
PSNR over the directions more than ``--cap-deg`` from the nadir, one line per output. The run's own
self-check judges the directions its mask keeps, so a masked and an unmasked run are compared here.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from panoimager_ros.core.errors import InputError, PanoImagerError

REAL_SETS = (("zind", "zind_living/panos"), ("chester", "chester"))
ROWS = ("j0", "j2", "j6", "j10", "line", "orbit", "outdoor", "oj5")


def line(name: str, images: Sequence[np.ndarray]) -> str:
    """``name: agreement A (N panoramas): rig / no rig`` for one set."""
    from panoimager_ros.prior.rig_check import AGREEMENT, nadir_agreement

    a = nadir_agreement(images)
    if a is None:
        return f"{name}: fewer than 2 panoramas"
    return f"{name}: agreement {a:.2f} ({len(images)} panoramas): {'rig' if a >= AGREEMENT else 'no rig'}"


def kept_psnr(pair: np.ndarray, cap_deg: float) -> float:
    """PSNR (dB) of a side-by-side ERP PNG (h, 4h, 3) (input | map) over the rows more than ``cap_deg`` from
    the nadir.
    """
    h, w = pair.shape[:2]
    if w != 4 * h:
        raise InputError("render PNG", f"expected input | map, two (h, 2h) ERP images side by side, got {w}x{h}")
    rows = int(round(h * (1.0 - cap_deg / 180.0)))
    a, b = (np.asarray(x, np.float64) / 255.0 for x in (pair[:rows, :w // 2], pair[:rows, w // 2:]))
    return float(-10.0 * np.log10(max(float(np.mean((a - b) ** 2)), 1e-12)))


def renders_line(out: Path, cap_deg: float) -> str:
    """``OUT: PSNR above C deg from the nadir a / b / c dB (mean m)`` of one refine output's render PNGs."""
    import cv2

    files = sorted((out / "renders").glob("render_*.png"))
    if not files:
        raise InputError(str(out), "expected a `panoimager refine` output folder with renders/render_NNN.png")
    got = [kept_psnr(cv2.imread(str(f)), cap_deg) for f in files]
    return (f"{out}: PSNR more than {cap_deg:g} deg from the nadir " + " / ".join(f"{v:.2f}" for v in got)
            + f" dB (mean {np.mean(got):.2f})")


def main(argv: list[str] | None = None) -> int:
    """Print the agreement of every real set found under --data, then of the rendered rows; or --renders."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=Path(__file__).resolve().parents[3] / "shared" / "data")
    ap.add_argument("--rows", nargs="*", default=list(ROWS))
    ap.add_argument("--renders", nargs="+", type=Path, help="refine output folders judged over the same directions")
    ap.add_argument("--cap-deg", type=float, default=20.0,
                    help="--renders: directions this close to the nadir are left out")
    args = ap.parse_args(argv)
    if args.renders:
        try:
            for out in args.renders:
                print(renders_line(out, args.cap_deg))
        except PanoImagerError as exc:
            print(f"bench_rig: error: {exc}", file=sys.stderr)
            return 2
        return 0
    import cv2

    from panoimager_ros.eval.bench_jitter import make_row_capture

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
