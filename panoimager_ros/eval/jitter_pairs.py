"""Paired differences of two sets of ``bench_jitter`` runs (a variant against a base, seed by seed).

    python -m panoimager_ros.eval.jitter_pairs --base OFF_S0.json OFF_S1.json --variant ON_S0.json ON_S1.json

Each JSON is a ``bench_jitter -o`` file. Runs are paired on (row, preset, seed); with
``--across-presets`` on (row, seed) only, so one preset can be compared with another (the
table's preset column then reads ``any``). Per row and
metric the table gives the mean paired difference (variant − base), its range over the seeds,
and on how many seeds the variant was better / worse / tied (|Δ| ≤ 0.005). Higher is better for
every metric here (PSNR). A mean smaller than the range's width is no result.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

METRICS = ("captured_min", "captured_mean", "yaw_psnr", "trans_psnr")  # bench_jitter row keys, dB
TIE_DB = 0.005  # a paired difference this small counts as a tie


ANY_PRESET = "any"  # the preset of a key when runs are paired across presets


def load_runs(paths: Sequence[Path], by_preset: bool = True) -> dict[tuple[str, str, int], dict[str, Any]]:
    """(row, preset, seed) -> row dict, over every file (rows that were skipped are left out).

    ``by_preset=False`` puts :data:`ANY_PRESET` in every key, so runs of two presets pair up.
    """
    out: dict[tuple[str, str, int], dict[str, Any]] = {}
    for path in paths:
        for r in json.loads(Path(path).read_text()).get("rows", []):
            if "skipped" not in r:
                out[(r["row"], r["preset"] if by_preset else ANY_PRESET, int(r["seed"]))] = r
    return out


def paired(base: dict, variant: dict, metrics: Sequence[str] = METRICS) -> dict[tuple[str, str], dict[str, Any]]:
    """(row, preset) -> metric -> (mean, min, max, better, worse, tie, n) of variant − base over common seeds."""
    out: dict[tuple[str, str], dict[str, Any]] = {}
    for key in sorted(set(base) & set(variant)):
        row = out.setdefault(key[:2], {})
        for m in metrics:
            a, b = base[key].get(m), variant[key].get(m)
            if a is not None and b is not None:
                row.setdefault(m, []).append(float(b) - float(a))
    summary: dict[tuple[str, str], dict[str, Any]] = {}
    for k, per_metric in out.items():
        summary[k] = {m: (sum(d) / len(d), min(d), max(d), sum(x > TIE_DB for x in d), sum(x < -TIE_DB for x in d),
                          sum(abs(x) <= TIE_DB for x in d), len(d)) for m, d in per_metric.items()}
    return summary


def table(summary: dict[tuple[str, str], dict[str, Any]], metrics: Sequence[str] = METRICS) -> str:
    """Markdown: one line per (row, preset), ``mean [min..max] (better/worse/tie)`` per metric."""
    lines = ["| row | preset | n | " + " | ".join(f"Δ {m}" for m in metrics) + " |", "|---" * (len(metrics) + 3) + "|"]
    for (row, preset), s in summary.items():
        n = max((v[6] for v in s.values()), default=0)
        cells = [f"{s[m][0]:+.2f} [{s[m][1]:+.2f}..{s[m][2]:+.2f}] ({s[m][3]}/{s[m][4]}/{s[m][5]})" if m in s else "–"
                 for m in metrics]
        lines.append(f"| {row} | {preset} | {n} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    """Print the paired table of ``--variant`` against ``--base``."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", type=Path, nargs="+", required=True, help="bench_jitter JSONs of the base runs")
    ap.add_argument("--variant", type=Path, nargs="+", required=True, help="bench_jitter JSONs of the variant")
    ap.add_argument("--across-presets", action="store_true", help="pair on (row, seed): e.g. default against fast")
    args = ap.parse_args(argv)
    by_preset = not args.across_presets
    print(table(paired(load_runs(args.base, by_preset), load_runs(args.variant, by_preset))))


if __name__ == "__main__":
    main()
