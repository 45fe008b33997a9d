"""Run a job function in a child process, with progress relayed and cancellation forwarded.

The node runs its pipeline jobs this way so that a long job never holds the node
process's GIL: status and service callbacks stay answered within milliseconds.

The child gets a :class:`ProcessCancelToken` (backed by a ``multiprocessing.Event``)
and a progress callback that puts ``(stage, fraction, message)`` on a queue. The
parent thread polls the queue, forwards progress, forwards a cancellation, and
re-raises the child's outcome: the return value, :class:`CancelledError`, or a
``RuntimeError`` carrying the child's error text.

The child never outlives the node: on Linux it asks for SIGKILL when its parent dies
(``prctl(PR_SET_PDEATHSIG)``), and everywhere a watchdog thread exits it once its parent
process is gone. It ignores SIGINT: Ctrl-C to the process group reaches the node, which
cancels the job through the token (state ``cancelled``), instead of a KeyboardInterrupt
traceback in the child.
"""

from __future__ import annotations

import ctypes
import multiprocessing as mp
import os
import queue
import shutil
import signal
import sys
import threading
import time
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any

from panoimager_ros.core.errors import CancelledError
from panoimager_ros.core.types import CancelToken, ProgressCallback

_CTX = mp.get_context("spawn")  # never fork a process that holds DDS threads


class ProcessCancelToken(CancelToken):
    """A CancelToken whose flag is a multiprocessing Event (shared with the parent process)."""

    def __init__(self, event: Any) -> None:
        super().__init__(event)


PR_SET_PDEATHSIG = 1  # linux/prctl.h
JOB_NICENESS = 2  # above the node's: the job yields CPU to its callbacks, but not so much it starves on a busy host
WATCHDOG_PERIOD_S = 0.5  # how often the child checks that its parent is alive


def die_with_parent(parent_pid: int) -> None:
    """In the child: exit when ``parent_pid`` dies (parent-death signal + watchdog); ignore SIGINT.

    Also lowers the child's CPU priority (``JOB_NICENESS``): on a loaded machine the node's
    executor, not the job, gets the CPU first, so services keep answering in milliseconds.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if hasattr(signal, "pthread_sigmask"):
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})  # blocked by the parent until now
    try:  # relative to the node process, not to the thread that happened to start the job
        base = os.getpriority(os.PRIO_PROCESS, parent_pid)
        os.setpriority(os.PRIO_PROCESS, 0, min(19, base + JOB_NICENESS))
    except OSError:
        pass
    if sys.platform.startswith("linux"):
        try:
            ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
        except (OSError, AttributeError):
            pass  # the watchdog below still works
    if os.getppid() != parent_pid:  # the parent died before prctl took effect
        os._exit(1)

    def watch() -> None:
        while True:
            time.sleep(WATCHDOG_PERIOD_S)
            if os.getppid() != parent_pid:
                os._exit(1)

    threading.Thread(target=watch, name="parent-watchdog", daemon=True).start()


def _start_without_sigint(proc: Any) -> None:
    """Start ``proc`` with SIGINT blocked: a Ctrl-C while it starts up stays pending, then ignored.

    The blocked-signal mask is inherited through fork and exec; the child unblocks SIGINT only
    after ignoring it (:func:`die_with_parent`). Without this, a Ctrl-C during the child's
    imports kills it half-started, and the parent can hang handing it the job.
    """
    if not hasattr(signal, "pthread_sigmask"):
        proc.start()
        return
    old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        proc.start()
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def _child(fn: Callable[..., Any], args: tuple, event: Any, q: Any, parent_pid: int) -> None:
    die_with_parent(parent_pid)
    token = ProcessCancelToken(event)

    def progress(stage: str, fraction: float, message: str) -> None:
        q.put(("progress", (stage, float(fraction), str(message))))

    try:
        q.put(("done", fn(*args, cancel=token, progress=progress)))
    except CancelledError as exc:
        q.put(("cancelled", str(exc)))
    except BaseException as exc:  # noqa: BLE001 - report everything to the parent, then exit non-zero
        q.put(("error", f"{type(exc).__name__}: {exc}\n{traceback.format_exc()}"))


def run_in_process(
    fn: Callable[..., Any],
    args: tuple,
    cancel: CancelToken,
    progress: ProgressCallback | None = None,
    partial_dir: Path | None = None,
    poll_s: float = 0.1,
    grace_s: float = 20.0,
) -> Any:
    """Call ``fn(*args, cancel=token, progress=cb)`` in a spawned child; block until it ends.

    ``fn`` must be importable at module level (it is pickled by reference). When
    ``cancel`` fires, the child's token is set; a child that has not stopped
    ``grace_s`` seconds later (or ``cancel.grace_s``, when the token has one: the node
    shutting down sets a short one) is terminated, and ``partial_dir`` (the half-built
    output folder, if any) is removed.
    """
    event = _CTX.Event()
    q = _CTX.Queue()
    proc = _CTX.Process(target=_child, args=(fn, args, event, q, os.getpid()), daemon=True)
    _start_without_sigint(proc)
    outcome: tuple[str, Any] | None = None
    deadline: float | None = None
    while outcome is None:
        if cancel.cancelled and deadline is None:
            event.set()
            deadline = time.monotonic() + float(getattr(cancel, "grace_s", grace_s))
        if deadline is not None and time.monotonic() > deadline:
            proc.terminate()
            outcome = ("cancelled", "job process terminated after cancellation")
            break
        try:
            kind, payload = q.get(timeout=poll_s)
        except queue.Empty:
            if not proc.is_alive():
                outcome = _last_words(q, proc)
            continue
        if kind == "progress":
            if progress is not None:
                progress(*payload)
        else:
            outcome = (kind, payload)
    proc.join(timeout=grace_s)
    if proc.is_alive():
        proc.terminate()
    if outcome[0] != "done" and partial_dir is not None:
        shutil.rmtree(partial_dir, ignore_errors=True)
    if outcome[0] == "cancelled":
        raise CancelledError(outcome[1])
    if outcome[0] == "error":
        raise RuntimeError(outcome[1].splitlines()[0] if outcome[1] else "job failed")
    return outcome[1]


def _last_words(q: Any, proc: Any) -> tuple[str, Any]:
    """The outcome a child that already exited left on the queue, or a death notice."""
    try:
        while True:
            kind, payload = q.get(timeout=1.0)
            if kind != "progress":
                return kind, payload
    except queue.Empty:
        return "error", f"job process died with exit code {proc.exitcode}"
