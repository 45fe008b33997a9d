"""Seed statistics for ablations: mean ± std per column and paired differences to a baseline column.

A fit's result moves by ~0.1 dB from one seed to the next (init sampling, view order, condition
dropout), more than most ablation gaps. Runs with the same seed share that noise, so the column
difference is taken seed by seed and then averaged: its std over seeds says whether a lead is real.

``python -m panoimager_ros.eval.seed_table`` applies this to several ``panoimager bench``
folders; ``bench_splat --seeds`` uses it directly.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

Stat = tuple[float, float]  # (mean, sample std over seeds; 0 for a single seed)


def _stat(vals: np.ndarray) -> Stat:
    return float(vals.mean()), float(vals.std(ddof=1)) if len(vals) > 1 else 0.0


def paired_summary(rows: Sequence[tuple[str, int, Mapping[str, Any]]], baseline: str,
                   metrics: Sequence[str]) -> dict[str, dict[str, Any]]:
    """Per column: ``seeds``, ``metric -> (mean, std)`` and ``delta_metric -> (mean, std)`` of the paired
    difference to ``baseline`` (only when every seed of the column has a baseline run; not for the
    baseline itself), plus ``wins_metric``: on how many seeds the column beat the baseline.

    rows: (column, seed, metrics) triples; a metric that is None or missing in some run is skipped.
    """
    by_col: dict[str, dict[int, Mapping[str, Any]]] = {}
    for col, seed, row in rows:
        by_col.setdefault(col, {})[int(seed)] = row
    base = by_col.get(baseline, {})
    out: dict[str, dict[str, Any]] = {}
    for col, per_seed in by_col.items():
        seeds = sorted(per_seed)
        summ: dict[str, Any] = {"seeds": seeds}
        for m in metrics:
            if any(per_seed[s].get(m) is None for s in seeds):
                continue
            vals = np.array([per_seed[s][m] for s in seeds], dtype=np.float64)
            summ[m] = _stat(vals)
            paired = col != baseline and all(s in base and base[s].get(m) is not None for s in seeds)
            if paired:
                diff = vals - np.array([base[s][m] for s in seeds], dtype=np.float64)
                summ[f"delta_{m}"] = _stat(diff)
                summ[f"wins_{m}"] = int((diff > 0).sum())
        out[col] = summ
    return out


def _pm(x: Stat, digits: int) -> str:
    return f"{x[0]:.{digits}f} ± {x[1]:.{digits}f}"


def markdown_table(summary: Mapping[str, Mapping[str, Any]], baseline: str, metrics: Sequence[str],
                   delta_metrics: Sequence[str], labels: Mapping[str, str] | None = None) -> str:
    """One row per column: ``mean ± std`` of each metric, then ``Δ mean ± std (wins/n)`` of each delta metric."""
    labels = dict(labels or {})
    head = [labels.get(m, m) for m in metrics] + [f"Δ {labels.get(m, m)} vs {baseline}" for m in delta_metrics]
    lines = ["| column | " + " | ".join(head) + " |", "|---" * (len(head) + 1) + "|"]
    for col, s in summary.items():
        cells = [_pm(s[m], 2 if "psnr" in m else 4) if m in s else "–" for m in metrics]
        for m in delta_metrics:
            key = f"delta_{m}"
            cells.append(f"{_pm(s[key], 3)} ({s[f'wins_{m}']}/{len(s['seeds'])})" if key in s else "–")
        lines.append(f"| {col} | " + " | ".join(cells) + " |")
    return "\n".join(lines)
