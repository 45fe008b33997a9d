"""``make demo``: refine the bundled sample bag with the ``fast`` preset and say where the outputs are.

``--figure PNG`` also draws the README's overview picture from the result
(``python -m panoimager_ros.demo --figure docs/img/overview.png``; see ``eval/overview_figure.py``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

SAMPLE = Path(__file__).resolve().parent / "synthetic" / "sample" / "demo_bag"


def main(argv: list[str] | None = None) -> int:
    """``make demo``: refine the bundled sample; returns the exit code of ``panoimager refine``."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("-o", "--output", default="demo_out", help="output folder")
    parser.add_argument("--preset", default="fast")
    parser.add_argument("--figure", default=None, help="also draw the overview picture (inputs, cloud, a render) here")
    args = parser.parse_args(argv)
    if not SAMPLE.exists():
        from panoimager_ros.synthetic.make_sample import main as make_sample

        print(f"demo: bundled sample missing, regenerating it in {SAMPLE}", file=sys.stderr)
        make_sample([])
    from panoimager_ros.cli import main as cli_main

    print(f"demo: panoimager refine {SAMPLE} -o {args.output} --preset {args.preset}", file=sys.stderr)
    # --force: an older demo output (no marker yet) is replaced too; a folder with other files never is
    code = cli_main(["refine", str(SAMPLE), "-o", args.output, "--preset", args.preset, "--force"])
    if code == 0 and args.figure:
        from panoimager_ros.eval.overview_figure import draw

        print(f"demo: wrote {draw(args.output, SAMPLE, args.figure)}", file=sys.stderr)
    return code


if __name__ == "__main__":
    sys.exit(main())
