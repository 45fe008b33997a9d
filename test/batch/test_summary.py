"""Tests of panoimager_ros/batch/summary.py: the fields read from report.json, and the three files agree."""

from __future__ import annotations

import csv
import json
from pathlib import Path

from panoimager_ros.batch.summary import make_row, write_summary
from panoimager_ros.batch.worker import TaskResult, TaskStatus

REPORT = {"counts": {"panoramas": 3}, "regime": {"label": "rotation_only"}, "prior": {"scale": "up_to_scale"},
          "selfcheck": {"panoramas": [{"pano": 0, "psnr_db": 21.5}, {"pano": 1, "psnr_db": 19.25},
                                      {"pano": 2, "psnr_db": 30.0}]},
          "timings_s": {"prior": 1.5, "splat": 2.25}}


def _with_report(root: Path, name: str, report: dict) -> None:
    (root / name).mkdir(parents=True)
    (root / name / "report.json").write_text(json.dumps(report))


def test_row_of_a_successful_task_reads_its_report(tmp_path) -> None:
    _with_report(tmp_path, "a", REPORT)
    row = make_row(TaskResult("a", "/in/a", TaskStatus.OK, seconds=4.321, peak_rss_mb=512.25), tmp_path)
    assert (row.status, row.ran, row.registered_panoramas, row.motion_regime) == ("ok", True, 3, "rotation_only")
    assert row.worst_psnr_db == 19.25 and row.scale == "up_to_scale" and row.scale_source == "none"
    assert row.seconds == 4.32 and row.reason == "" and row.peak_rss_mb == 512.2


def test_scale_source_when_the_report_has_one(tmp_path) -> None:
    _with_report(tmp_path, "a", {**REPORT, "prior": {"scale": "metric", "scale_source": "odometry"}})
    assert make_row(TaskResult("a", "/in/a", TaskStatus.OK), tmp_path).scale_source == "odometry"


def test_skipped_output_takes_its_pipeline_seconds(tmp_path) -> None:
    _with_report(tmp_path, "a", REPORT)
    row = make_row(TaskResult("a", "/in/a", TaskStatus.OK), tmp_path, ran=False)
    assert not row.ran and row.seconds == 3.75


def test_failed_task_never_reads_an_older_report(tmp_path) -> None:
    _with_report(tmp_path, "a", REPORT)  # left by an earlier, successful run
    row = make_row(TaskResult("a", "/in/a", TaskStatus.FAILED, "bad bag"), tmp_path)
    assert row.status == "failed" and row.reason == "bad bag"
    assert row.registered_panoramas is None and row.motion_regime is None and row.worst_psnr_db is None


def test_the_three_files_hold_the_same_rows(tmp_path) -> None:
    _with_report(tmp_path, "a", REPORT)
    rows = [make_row(TaskResult("a", "/in/a", TaskStatus.OK, seconds=1.0), tmp_path),
            make_row(TaskResult("b", "/in/b", TaskStatus.FAILED, "x | y"), tmp_path),
            make_row(TaskResult("c", "/in/c", TaskStatus.CANCELLED, "cancelled"), tmp_path)]
    totals = write_summary(tmp_path, rows, {"engine": "ray"})
    assert totals == {"ok": 1, "failed": 1, "cancelled": 1}
    data = json.loads((tmp_path / "summary.json").read_text())
    with open(tmp_path / "summary.csv", newline="") as fh:
        table = list(csv.DictReader(fh))
    assert [t["name"] for t in data["tasks"]] == [r["name"] for r in table] == ["a", "b", "c"]
    assert data["totals"] == totals and data["engine"] == "ray"
    assert table[0]["registered_panoramas"] == "3" and table[1]["registered_panoramas"] == ""
    assert float(table[0]["worst_psnr_db"]) == data["tasks"][0]["worst_psnr_db"] == 19.25
    md = (tmp_path / "summary.md").read_text().splitlines()
    assert "1 ok, 1 failed, 1 cancelled of 3" in md[0]
    assert sum(line.startswith("| ") for line in md) == 4 and any("x \\| y" in line for line in md)
