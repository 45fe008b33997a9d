"""``ROOT/summary.csv``, ``summary.json`` and ``summary.md``: one row per input of the batch.

Per input: its status (ok, failed, cancelled), whether it ran in this batch or was a finished
output already (``--resume``), and from its ``report.json`` (io/outputs.py): the registered
panoramas (``counts.panoramas``), the motion regime (``regime.label``), the worst self-check PSNR
over its panoramas and heights (``selfcheck.panoramas[].psnr_db``), the scale (``prior.scale``) and
the scale's source (``scale_source`` where the report has one, else ``none``); the task's seconds
(for a skipped output: its pipeline's seconds, ``timings_s``) and the reason when it failed.
A failed task's folder is not read (it may hold an older run's report).
"""

from __future__ import annotations

import csv
import io
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from panoimager_ros.batch.tasks import read_report
from panoimager_ros.batch.worker import TaskResult, TaskStatus
from panoimager_ros.io.atomic import atomic_write_json, atomic_write_text

SUMMARY_NAMES = ("summary.csv", "summary.json", "summary.md")  # written into ROOT


@dataclass
class SummaryRow:
    """One input of the batch."""

    name: str  # its folder under ROOT
    input: str  # its path
    status: str  # ok, failed or cancelled
    ran: bool  # False: a finished output already (--resume skipped it)
    registered_panoramas: int | None  # panoramas in the map (report.json counts.panoramas)
    motion_regime: str | None  # report.json regime.label
    worst_psnr_db: float | None  # the lowest self-check PSNR over panoramas and heights
    scale: str | None  # metric or up_to_scale (report.json prior.scale)
    scale_source: str  # where the scale came from, "none" when the report does not say
    seconds: float  # wall time of the task (skipped: its pipeline's seconds)
    reason: str  # one line when it did not succeed
    peak_rss_mb: float  # peak memory of the worker process that ran it (MiB; 0 when it did not run)
    threads: int  # torch/OpenMP threads it ran with (its num_cpus; 0 when it did not run)
    pid: int  # the process that ran it (a Ray worker, or the batch itself without Ray; 0 when it did not run)


def _scale_source(report: dict[str, Any]) -> str:
    prior = report.get("prior") or {}
    scale = report.get("scale")
    for value in (report.get("scale_source"), prior.get("scale_source"),
                  scale.get("source") if isinstance(scale, dict) else None):
        if value:
            return str(value)
    return "none"


def _worst_psnr(report: dict[str, Any]) -> float | None:
    panos = (report.get("selfcheck") or {}).get("panoramas") or []
    values = [float(p["psnr_db"]) for p in panos if p.get("psnr_db") is not None]
    return min(values) if values else None


def make_row(res: TaskResult, root: Path, ran: bool = True) -> SummaryRow:
    """The summary row of a task result (reads ``root/<name>/report.json`` when it succeeded)."""
    report = (read_report(root / res.name) if res.status is TaskStatus.OK else None) or {}
    counts = report.get("counts") or {}
    seconds = res.seconds if ran else float(sum((report.get("timings_s") or {}).values()))
    return SummaryRow(
        name=res.name, input=res.input, status=res.status.value, ran=ran,
        registered_panoramas=counts.get("panoramas"),
        motion_regime=(report.get("regime") or {}).get("label"),
        worst_psnr_db=_worst_psnr(report),
        scale=(report.get("prior") or {}).get("scale"),
        scale_source=_scale_source(report) if report else "none",
        seconds=round(seconds, 2), reason=res.reason, peak_rss_mb=round(res.peak_rss_mb, 1),
        threads=res.threads, pid=res.pid,
    )


def _csv(rows: list[SummaryRow]) -> str:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(SummaryRow.__dataclass_fields__), lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow({k: "" if v is None else v for k, v in asdict(row).items()})
    return buf.getvalue()


def _cell(value: Any) -> str:
    text = "" if value is None else (f"{value:.2f}" if isinstance(value, float) else str(value))
    return text.replace("|", "\\|")


def _markdown(rows: list[SummaryRow], totals: dict[str, int]) -> str:
    cols = ["name", "status", "ran", "registered_panoramas", "motion_regime", "worst_psnr_db", "scale",
            "scale_source", "seconds", "reason"]
    lines = [f"# panoimager batch: {totals['ok']} ok, {totals['failed']} failed, {totals['cancelled']} cancelled "
             f"of {len(rows)}", "", "| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(_cell(getattr(r, c)) for c in cols) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def write_summary(root: Path, rows: list[SummaryRow], extra: dict[str, Any]) -> dict[str, int]:
    """Write the three summary files into ``root`` atomically; returns the counts per status."""
    totals = {s.value: sum(r.status == s.value for r in rows) for s in TaskStatus}
    atomic_write_text(root / "summary.csv", _csv(rows))
    atomic_write_json(root / "summary.json", {"totals": totals, "tasks": [asdict(r) for r in rows], **extra})
    atomic_write_text(root / "summary.md", _markdown(rows, totals))
    return totals
