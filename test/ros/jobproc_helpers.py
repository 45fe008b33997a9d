"""Job functions for test_job_process.py: importable by name in a spawned child process."""

from __future__ import annotations

import time


def job_ok(x: int, cancel, progress) -> int:
    progress("work", 0.5, "half")
    progress("work", 1.0, "done")
    return x * 2


def job_waits_for_cancel(path: str, cancel, progress) -> None:
    from pathlib import Path

    Path(path).mkdir()
    while True:
        progress("work", 0.1, "spinning")
        cancel.raise_if_cancelled("spin")
        time.sleep(0.02)


def job_raises(cancel, progress) -> None:
    raise ValueError("bad panorama 3")


def job_ignores_cancel(cancel, progress) -> None:
    time.sleep(30)


def job_writes_pid_then_marker(pid_path: str, marker_path: str, delay_s: float, cancel, progress) -> None:
    """Write the child's pid, wait ``delay_s``, then a marker: the marker proves the child outlived its wait."""
    import os
    from pathlib import Path

    Path(pid_path).write_text(str(os.getpid()))
    time.sleep(delay_s)
    Path(marker_path).write_text("written")
