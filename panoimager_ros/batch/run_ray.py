"""Where the batch's tasks run: Ray remote tasks (a local Ray for the run, or a cluster), or in-process.

On Ray each task asks for ``num_cpus`` (its torch/OpenMP thread count too, so tasks never
oversubscribe a node's cores) and ``num_gpus`` when a learned backend runs on CUDA; Ray's scheduler
places them. ``max_retries`` re-runs a task only when its worker died (killed, out of memory, node
lost): ``retry_exceptions=False``, and bad input is a failed result anyway, never an exception.
The worker reads its input from its own path (shared storage), nothing goes through the driver
but the small :class:`~panoimager_ros.batch.worker.TaskResult`.

Ctrl-C (or SIGTERM) stops every unfinished task, leaving finished outputs: the batch collects the
results that are in, then shuts its Ray down (a local Ray's workers die with it; on a cluster, Ray
ends the tasks of a driver that left) and waits for the workers of this host to be gone (a grace
for other hosts' ones) before the caller removes the ``OUT.partial`` folders. ``ray.cancel`` is
used only on a Ray the caller started (a notebook's, the tests'): in Ray 2.61 it can race with a
task's reply and abort the driver.
"""

from __future__ import annotations

import contextlib
import logging
import os
import socket
import time
from collections.abc import Iterator
from dataclasses import dataclass
from types import ModuleType
from typing import Any

from panoimager_ros.batch.progress import BatchProgress
from panoimager_ros.batch.tasks import TaskSpec
from panoimager_ros.batch.worker import TaskResult, TaskStatus, pid_path, run_task
from panoimager_ros.cli_checks import Terminated
from panoimager_ros.core.errors import InputError

WAIT_S = 1.0  # the driver looks at its tasks this often
STOP_WAIT_S = 15.0  # after Ctrl-C, wait at most this long for this host's workers of unfinished tasks to die
REMOTE_GRACE_S = 3.0  # ... and this long for other hosts' ones (their pids are not ours to watch)
OBJECT_STORE_BYTES = 256 * 1024**2  # a local Ray's object store: only the small results travel through it


@dataclass(frozen=True)
class EngineOptions:
    """How the tasks are run."""

    workers: int  # local Ray: tasks at once (its CPUs = workers * cpus_per_task); ignored on a cluster
    cpus_per_task: int  # Ray num_cpus of a task, and its torch/OpenMP threads
    gpus_per_task: float  # Ray num_gpus of a task (a learned backend on CUDA), 0 otherwise
    address: str | None  # an existing cluster ("auto", "ray://HOST:10001"); None: a local Ray for the run
    max_retries: int  # re-runs of a task whose worker died (never for bad input)


class BatchInterrupted(Exception):
    """Ctrl-C or SIGTERM: the results so far and the tasks that did not finish."""

    def __init__(self, results: list[TaskResult], unfinished: list[TaskSpec]) -> None:
        super().__init__(f"{len(unfinished)} tasks cancelled")
        self.results = results
        self.unfinished = unfinished


def import_ray() -> ModuleType | None:
    """The ``ray`` module, or None when it is not installed (the in-process fallback)."""
    try:
        import ray
    except ImportError:
        return None
    return ray


def cancelled(spec: TaskSpec) -> TaskResult:
    """The result of a task that Ctrl-C stopped."""
    return TaskResult(spec.name, spec.input, TaskStatus.CANCELLED, "cancelled (Ctrl-C)")


def run_serial(specs: list[TaskSpec], refine_options: dict[str, Any], opts: EngineOptions,
               bar: BatchProgress) -> list[TaskResult]:
    """Every task one after another in this process (no Ray)."""
    results: list[TaskResult] = []
    for i, spec in enumerate(specs):
        try:
            res = run_task(spec, refine_options, opts.cpus_per_task)
        except (KeyboardInterrupt, Terminated) as exc:
            raise BatchInterrupted(results, specs[i:]) from exc
        results.append(res)
        bar.task_ended(res.name, res.status is TaskStatus.OK, res.reason)
    return results


def ray_failure(ray: ModuleType, spec: TaskSpec, exc: Exception, max_retries: int) -> TaskResult:
    """A failed result for a task whose Ray call raised, with a one-line reason."""
    if isinstance(exc, ray.exceptions.RayTaskError):  # run_task itself raised (e.g. its log unwritable)
        cause = getattr(exc, "cause", None) or exc
        reason = f"{type(cause).__name__}: {' '.join(str(cause).split())}"
    else:  # the worker or its node died (killed, out of memory) max_retries + 1 times
        first = next((ln.strip() for ln in str(exc).splitlines() if ln.strip()), "")
        reason = f"worker lost ({type(exc).__name__}) after {max_retries} retries: {first}"
    return TaskResult(spec.name, spec.input, TaskStatus.FAILED, reason[:300])


@contextlib.contextmanager
def ray_session(ray: ModuleType, opts: EngineOptions) -> Iterator[bool]:
    """Connect to ``opts.address``, or start a local Ray (shut down at the end); yields "ours"."""
    if ray.is_initialized():  # a caller's Ray (tests, notebooks): use it, leave it running
        yield False
        return
    try:
        if opts.address:
            ray.init(address=opts.address, logging_level=logging.WARNING, log_to_driver=False)
        else:
            ray.init(num_cpus=opts.workers * opts.cpus_per_task, num_gpus=None if opts.gpus_per_task else 0,
                     object_store_memory=OBJECT_STORE_BYTES, include_dashboard=False,
                     logging_level=logging.WARNING, log_to_driver=False)
    except (ConnectionError, RuntimeError, ValueError) as exc:
        where = f"--address {opts.address}" if opts.address else "local Ray"
        hint = "; a ray:// address needs the head's Ray Client server (ray[default] there)" if str(
            opts.address).startswith("ray://") else ""
        raise InputError(where, f"could not start or reach Ray ({' '.join(str(exc).split())[:200]}){hint}") from exc
    try:
        yield True
    finally:
        ray.shutdown()


def _slots(ray: ModuleType, opts: EngineOptions) -> int:
    """Tasks that can run at once on the Ray in use (for the progress line); InputError when none can."""
    have = ray.cluster_resources()
    cpus, gpus = float(have.get("CPU", 0.0)), float(have.get("GPU", 0.0))
    where = f"the Ray at {opts.address}" if opts.address else "the local Ray"
    if cpus < opts.cpus_per_task:
        raise InputError("--cpus-per-task", f"asks {opts.cpus_per_task} CPUs per task; {where} has {cpus:g}")
    if gpus < opts.gpus_per_task:
        raise InputError("--gpus-per-task", f"asks {opts.gpus_per_task:g} GPUs per task (a backend on cuda); "
                                            f"{where} has {gpus:g}")
    by_gpu = int(gpus // opts.gpus_per_task) if opts.gpus_per_task else None
    return max(1, min(int(cpus // opts.cpus_per_task), by_gpu or 10**9))


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:
        return True  # exists, not ours to signal
    return True


def _wait_workers_gone(specs: list[TaskSpec]) -> None:
    """Wait until the processes that ran ``specs`` (their pid files) are gone: this host's by pid, others' a grace."""
    host, deadline, remote = socket.gethostname(), time.monotonic() + STOP_WAIT_S, False
    for spec in specs:
        try:
            where, pid = pid_path(spec).read_text(encoding="utf-8").split()
        except (OSError, ValueError):
            continue  # never started, or ended and cleaned up
        if where != host:
            remote = True
            continue
        while time.monotonic() < deadline and _alive(int(pid)):
            time.sleep(0.05)
    if remote:
        time.sleep(REMOTE_GRACE_S)
    for spec in specs:
        pid_path(spec).unlink(missing_ok=True)  # a killed worker could not remove its own


def _stop(ray: ModuleType, refs: dict[Any, TaskSpec], pending: list[Any], ours: bool) -> list[TaskResult]:
    """Stop every unfinished task (see module doc); returns the results of those that finished all the same."""
    finished: list[TaskResult] = []
    with contextlib.suppress(Exception):
        done, _ = ray.wait(pending, num_returns=len(pending), timeout=0)
        for ref in done:
            with contextlib.suppress(Exception):
                res = ray.get(ref, timeout=1.0)
                if res.status is TaskStatus.OK:
                    finished.append(res)
    if ours:
        ray.shutdown()
    else:
        for ref in pending:
            with contextlib.suppress(Exception):
                ray.cancel(ref, force=True)
    ended = {r.name for r in finished}
    _wait_workers_gone([refs[r] for r in pending if refs[r].name not in ended])
    return finished


def run_ray(ray: ModuleType, specs: list[TaskSpec], refine_options: dict[str, Any], opts: EngineOptions,
            bar: BatchProgress) -> list[TaskResult]:
    """Every task as a Ray remote task; results in the order the tasks end."""
    results: list[TaskResult] = []
    for spec in specs:
        pid_path(spec).unlink(missing_ok=True)  # a killed run's: not a live task
    with ray_session(ray, opts) as ours:
        bar.slots = _slots(ray, opts)
        remote = ray.remote(run_task).options(num_cpus=opts.cpus_per_task, num_gpus=opts.gpus_per_task,
                                              max_retries=opts.max_retries, retry_exceptions=False)
        refs = {remote.remote(spec, refine_options, opts.cpus_per_task): spec for spec in specs}
        pending = list(refs)
        bar.show()
        try:
            while pending:
                done, pending = ray.wait(pending, num_returns=1, timeout=WAIT_S)
                for ref in done:
                    try:
                        res = ray.get(ref)
                    except ray.exceptions.RayError as exc:
                        res = ray_failure(ray, refs[ref], exc, opts.max_retries)
                    results.append(res)
                    bar.task_ended(res.name, res.status is TaskStatus.OK, res.reason)
        except (KeyboardInterrupt, Terminated) as exc:
            results += _stop(ray, refs, pending, ours)
            ended = {r.name for r in results}
            raise BatchInterrupted(results, [s for s in refs.values() if s.name not in ended]) from exc
    return results
