"""Seed table of several ``panoimager bench --ablation`` runs that differ only in ``--set seed=K``.

``python -m panoimager_ros.eval.seed_table OUT_SEED0 OUT_SEED1 ... [--baseline Lc+Ld]``

Reads each folder's metrics.json, takes the seed from its ``seed=K`` override (0 without one),
and prints per (scene, prior) a markdown table: mean ± std over seeds of the visible and held-out
metrics, and the paired difference of every ablation column to the baseline column with the
number of seeds on which the column was ahead (see :mod:`.seed_stats`).
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from panoimager_ros.core.errors import InputError
from panoimager_ros.eval.seed_stats import markdown_table, paired_summary

METRICS = ("vis_psnr", "vis_ssim", "vis_lpips", "ho_psnr", "ho_ssim", "ho_lpips")
DELTAS = ("vis_psnr", "ho_psnr")
LABELS = {"vis_psnr": "vis PSNR", "vis_ssim": "vis SSIM", "vis_lpips": "vis LPIPS", "ho_psnr": "HO PSNR",
          "ho_ssim": "HO SSIM", "ho_lpips": "HO LPIPS"}


def run_seed(meta: dict[str, Any], where: Path) -> int:
    """The ``seed=K`` of a run's --set overrides (0 when absent)."""
    seeds = [o.split("=", 1)[1] for o in meta.get("args", {}).get("overrides", []) if o.startswith("seed=")]
    try:
        return int(seeds[-1]) if seeds else 0
    except ValueError as exc:
        raise InputError(str(where), f"an integer seed=K override, got seed={seeds[-1]}") from exc


def load_runs(folders: Sequence[Path]) -> dict[tuple[str, str], list[tuple[str, int, dict[str, Any]]]]:
    """(scene, prior) -> [(variant, seed, row)] over the folders' metrics.json (panoimager rows only)."""
    groups: dict[tuple[str, str], list[tuple[str, int, dict[str, Any]]]] = {}
    for folder in folders:
        path = Path(folder) / "metrics.json"
        if not path.is_file():
            raise InputError(str(folder), "a `panoimager bench` output folder holding metrics.json")
        meta = json.loads(path.read_text())
        seed = run_seed(meta, path)
        for row in meta.get("rows", []):
            if row.get("method", "panoimager") != "panoimager":
                continue
            groups.setdefault((row["scene"], row["prior"]), []).append((row.get("variant", "all"), seed, row))
    return groups


def seed_tables(folders: Sequence[Path], baseline: str = "Lc+Ld") -> str:
    """Markdown tables, one per (scene, prior), of the seeds' mean ± std and paired differences."""
    parts = []
    for (scene, prior), rows in sorted(load_runs(folders).items()):
        seeds = sorted({s for _, s, _ in rows})
        summ = paired_summary(rows, baseline, METRICS)
        parts.append(f"#### {scene}, {prior} prior, seeds {seeds}\n\n"
                     + markdown_table(summ, baseline, METRICS, DELTAS, LABELS))
    return "\n\n".join(parts)


def main(argv: Sequence[str] | None = None) -> int:
    """Print the seed tables of the given bench output folders."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folders", nargs="+", type=Path, help="`panoimager bench` output folders, one per seed")
    ap.add_argument("--baseline", default="Lc+Ld", help="the column the others are paired against")
    args = ap.parse_args(argv)
    print(seed_tables(args.folders, args.baseline))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
