"""Progress display for long CLI work: a bar on a terminal, plain lines otherwise."""

from __future__ import annotations

import sys
import time
from typing import TextIO


class ProgressPrinter:
    """A :data:`~panoimager_ros.core.types.ProgressCallback` that prints.

    On a terminal it redraws one bar line per stage; elsewhere (logs, CI, pipes)
    it prints a plain line whenever the stage changes or its fraction crosses
    the next ``step`` (default every 25 %).
    """

    def __init__(self, stream: TextIO | None = None, tty: bool | None = None, step: float = 0.25) -> None:
        self.stream = stream or sys.stderr
        self.tty = self.stream.isatty() if tty is None else tty
        self.step = step
        self._stage = ""
        self._next = 0.0
        self._t0 = time.perf_counter()

    def __call__(self, stage: str, fraction: float, message: str) -> None:
        """Report ``fraction`` (0-1) of ``stage`` with a message."""
        fraction = min(max(float(fraction), 0.0), 1.0)
        new_stage = stage != self._stage
        if new_stage and self.tty and self._stage:
            self.stream.write("\n")
        if new_stage:
            self._stage, self._next = stage, 0.0
        elapsed = time.perf_counter() - self._t0
        if self.tty:
            filled = int(round(fraction * 30))
            bar = "#" * filled + "-" * (30 - filled)
            self.stream.write(f"\r[{stage:>10}] {bar} {fraction * 100:5.1f}% {elapsed:6.1f}s {message[:60]:<60}")
            if fraction >= 1.0:
                self.stream.write("\n")
                self._stage = ""
        elif new_stage or fraction >= self._next or fraction >= 1.0:
            self.stream.write(f"[{elapsed:7.1f}s] {stage}: {fraction * 100:5.1f}% {message}\n")
            self._next = (int(fraction / self.step) + 1) * self.step
        self.stream.flush()
