"""One batch task, run where the task lands (a Ray worker, or the batch process itself).

A task is exactly ``panoimager refine INPUT -o ROOT/<name>``: it calls the CLI's own
``cmd_refine`` with the refine options of the batch, so its output is the one ``refine`` writes for
the same input and seed, under the same output contract (never a user's files, atomic, built in
``OUT.partial``). Its stdout and stderr go to ``ROOT/.batch/logs/<name>.log``. Bad input (a corrupt
bag, no panorama topic, a failed registration) is not an exception here but a failed
:class:`TaskResult` with the one-line reason, so Ray never retries it; only a lost worker is retried.

This module imports nothing heavy at import time: the thread count of torch and OpenMP is set
before torch is first imported in the worker.
"""

from __future__ import annotations

import argparse
import contextlib
import enum
import os
import resource
import socket
import sys
import time
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from panoimager_ros.batch.tasks import WORK_DIR, TaskSpec

THREAD_ENV = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")  # set before torch is imported


class TaskStatus(enum.Enum):
    """How a task ended."""

    OK = "ok"  # refine wrote ROOT/<name>/
    FAILED = "failed"  # bad input, failed registration, a lost worker or an internal error: see the reason
    CANCELLED = "cancelled"  # Ctrl-C before it finished


@dataclass
class TaskResult:
    """What a task reports back to the driver (small: the outputs stay on disk)."""

    name: str  # the task's folder name under ROOT
    input: str  # the input path
    status: TaskStatus  # how it ended
    reason: str = ""  # one line when it did not succeed
    seconds: float = 0.0  # wall time of the task
    peak_rss_mb: float = 0.0  # peak resident memory of the process that ran it (MiB)
    pid: int = 0  # that process
    threads: int = 0  # torch intra-op threads the task ran with (its num_cpus; 0 when it did not run)


def log_path(spec: TaskSpec) -> Path:
    """``ROOT/.batch/logs/<name>.log``: the task's refine output."""
    return Path(spec.output).parent / WORK_DIR / "logs" / f"{spec.name}.log"


def pid_path(spec: TaskSpec) -> Path:
    """``ROOT/.batch/logs/<name>.pid``: "HOST PID" of the process running the task, while it runs."""
    return log_path(spec).with_suffix(".pid")


def set_threads(threads: int) -> int:
    """Torch/OpenMP threads of this process (env first: it counts only before torch's import); returns the old."""
    for key in THREAD_ENV:
        os.environ[key] = str(threads)
    import torch

    old = torch.get_num_threads()
    torch.set_num_threads(threads)
    return old


def refine_namespace(spec: TaskSpec, refine_options: dict[str, Any]) -> argparse.Namespace:
    """The ``refine`` arguments of one task: the batch's refine options, its input and its folder."""
    return argparse.Namespace(**refine_options, input=spec.input, output=spec.output, force=spec.force)


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: KiB


def run_task(spec: TaskSpec, refine_options: dict[str, Any], threads: int) -> TaskResult:
    """Run one task (see module doc); never raises for bad input."""
    from panoimager_ros.cli_refine import cmd_refine  # a task *is* a refine
    from panoimager_ros.core.errors import PanoImagerError

    old = set_threads(threads)
    import torch

    ran_with = torch.get_num_threads()
    log = log_path(spec)
    log.parent.mkdir(parents=True, exist_ok=True)
    pid_path(spec).write_text(f"{socket.gethostname()} {os.getpid()}\n", encoding="utf-8")
    start = time.monotonic()
    status, reason = TaskStatus.OK, ""
    try:
        with open(log, "w", encoding="utf-8") as fh, contextlib.redirect_stdout(fh), contextlib.redirect_stderr(fh):
            try:
                cmd_refine(refine_namespace(spec, refine_options))
            except PanoImagerError as exc:
                status, reason = TaskStatus.FAILED, " ".join(str(exc).split())
                print(f"panoimager: error: {reason}", file=sys.stderr)
            except Exception as exc:  # noqa: BLE001 - a bug fails this task only, with its one line
                text = " ".join(str(exc).split())
                status, reason = TaskStatus.FAILED, f"internal error: {type(exc).__name__}: {text}"
                traceback.print_exc()  # into the task's log
    finally:
        torch.set_num_threads(old)
        pid_path(spec).unlink(missing_ok=True)
    return TaskResult(spec.name, spec.input, status, reason, time.monotonic() - start, _peak_rss_mb(), os.getpid(),
                      ran_with)
