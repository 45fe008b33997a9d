"""``make demo``: refine the bundled sample bag with the ``fast`` preset and say where the outputs are."""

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
    args = parser.parse_args(argv)
    if not SAMPLE.exists():
        from panoimager_ros.synthetic.make_sample import main as make_sample

        print(f"demo: bundled sample missing, regenerating it in {SAMPLE}", file=sys.stderr)
        make_sample([])
    from panoimager_ros.cli import main as cli_main

    print(f"demo: panoimager refine {SAMPLE} -o {args.output} --preset {args.preset}", file=sys.stderr)
    # --force: an older demo output (no marker yet) is replaced too; a folder with other files never is
    return cli_main(["refine", str(SAMPLE), "-o", args.output, "--preset", args.preset, "--force"])


if __name__ == "__main__":
    sys.exit(main())
