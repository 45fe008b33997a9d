"""Tests of panoimager_ros/batch/progress.py: the counts, the running estimate and the failure lines."""

from __future__ import annotations

import io

from panoimager_ros.batch.progress import BatchProgress


def test_counts_running_and_failure_line() -> None:
    out = io.StringIO()
    bar = BatchProgress(total=5, slots=2, stream=out, tty=False)
    assert bar.running == 2 and bar.eta_s() is None and "ETA ?" in bar.line()
    bar.task_ended("a", ok=True)
    bar.task_ended("b", ok=False, reason="no image topic")
    bar.task_ended("c", ok=True)
    assert (bar.done, bar.failed, bar.running) == (2, 1, 2)
    bar.task_ended("d", ok=True)
    assert bar.running == 1 and bar.eta_s() is not None
    lines = out.getvalue().splitlines()
    assert "batch: b failed: no image topic" in lines
    assert lines[-1].startswith("batch [") and "4/5" in lines[-1] and "done 3" in lines[-1] and "failed 1" in lines[-1]
    assert "running 1" in lines[-1]


def test_terminal_redraws_one_line() -> None:
    out = io.StringIO()
    bar = BatchProgress(total=1, slots=1, stream=out, tty=True)
    bar.show()
    bar.task_ended("a", ok=True)
    text = out.getvalue()
    assert text.count("\r") == 2 and text.endswith("\n") and text.count("\n") == 1  # the last draw ends the line
