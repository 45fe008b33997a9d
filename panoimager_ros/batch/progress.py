"""The batch's progress over tasks on stderr: done, failed, running, ETA.

On a terminal one bar line is redrawn; elsewhere (logs, CI, pipes) a plain line is printed when a
task ends. Each task that fails also gets its own line with its reason.
"""

from __future__ import annotations

import sys
import time
from typing import TextIO

BAR_WIDTH = 30  # characters of the bar


def _clock(seconds: float) -> str:
    s = int(round(seconds))
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}" if s >= 3600 else f"{s // 60}:{s % 60:02d}"


class BatchProgress:
    """Counts of a batch's tasks, printed as they change."""

    def __init__(self, total: int, slots: int, stream: TextIO | None = None, tty: bool | None = None) -> None:
        self.total = total  # tasks to run
        self.slots = max(1, slots)  # tasks that can run at once
        self.stream = stream or sys.stderr
        self.tty = self.stream.isatty() if tty is None else tty
        self.done = 0  # finished successfully
        self.failed = 0  # finished with a failure
        self._t0 = time.monotonic()

    @property
    def running(self) -> int:
        """Tasks running now: as many as the slots allow of the remaining ones."""
        return min(self.slots, self.total - self.done - self.failed)

    def eta_s(self) -> float | None:
        """Seconds until the last task ends, from the mean pace so far (None before the first ends)."""
        finished = self.done + self.failed
        if not finished:
            return None
        return (time.monotonic() - self._t0) / finished * (self.total - finished)

    def line(self) -> str:
        """The progress line."""
        finished = self.done + self.failed
        filled = int(round(BAR_WIDTH * finished / self.total)) if self.total else BAR_WIDTH
        eta = self.eta_s()
        return (f"batch [{'#' * filled}{'-' * (BAR_WIDTH - filled)}] {finished}/{self.total}  done {self.done}  "
                f"failed {self.failed}  running {self.running}  elapsed {_clock(time.monotonic() - self._t0)}  "
                f"ETA {'?' if eta is None else _clock(eta)}")

    def show(self) -> None:
        """Print the line (redrawn on a terminal)."""
        if self.tty:
            self.stream.write("\r\033[K" + self.line() + ("\n" if self.running == 0 else ""))
        else:
            self.stream.write(self.line() + "\n")
        self.stream.flush()

    def task_ended(self, name: str, ok: bool, reason: str = "") -> None:
        """Count a task that ended, with a line of its own when it failed."""
        if ok:
            self.done += 1
        else:
            self.failed += 1
            self.stream.write(("\r\033[K" if self.tty else "") + f"batch: {name} failed: {reason}\n")
        self.show()
