"""Where the batch's tasks run: Ray remote tasks (a local Ray for the run, or a cluster), or in-process.

On Ray each task asks for ``num_cpus`` (its torch/OpenMP thread count too, so tasks never
oversubscribe a node's cores) and ``num_gpus`` when a learned backend runs on CUDA; Ray's scheduler
places them. ``max_retries`` re-runs a task only when its worker died (killed, out of memory, node
lost): ``retry_exceptions=False``, and bad input is a failed result anyway, never an exception.
The worker reads its input from its own path (shared storage), nothing goes through the driver
but the small :class:`~panoimager_ros.batch.worker.TaskResult`.

Ctrl-C (or SIGTERM) cancels every unfinished task (``ray.cancel``: gently, then by killing the
workers still busy), leaving finished outputs; a task that finished meanwhile counts as finished.
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Iterator
from dataclasses import dataclass
from types import ModuleType
from typing import Any

from panoimager_ros.batch.progress import BatchProgress
from panoimager_ros.batch.tasks import TaskSpec
from panoimager_ros.batch.worker import TaskResult, TaskStatus, run_task
from panoimager_ros.cli_checks import Terminated
from panoimager_ros.core.errors import InputError

WAIT_S = 1.0  # the driver looks at its tasks this often
CANCEL_WAIT_S = 10.0  # after ray.cancel, wait this long for the workers to stop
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
def ray_session(ray: ModuleType, opts: EngineOptions) -> Iterator[None]:
    """Connect to ``opts.address``, or start a local Ray (shut down at the end)."""
    if ray.is_initialized():  # a caller's Ray (tests, notebooks): use it, leave it running
        yield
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
        raise InputError(where, f"could not start or reach Ray ({' '.join(str(exc).split())[:200]})") from exc
    try:
        yield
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


def _cancel(ray: ModuleType, refs: dict[Any, TaskSpec], pending: list[Any]) -> list[TaskResult]:
    """Cancel every unfinished task; returns the results of those that finished all the same.

    First gently (a queued task never starts; a running one gets KeyboardInterrupt, so its refine
    removes its ``OUT.partial``), then, after ``CANCEL_WAIT_S``, by killing the workers still busy.
    """
    finished: list[TaskResult] = []
    for force in (False, True):
        for ref in pending:
            with contextlib.suppress(Exception):
                ray.cancel(ref, force=force)
        with contextlib.suppress(Exception):  # a cancelled ref may raise on wait in some Ray versions
            done, pending = ray.wait(pending, num_returns=len(pending), timeout=CANCEL_WAIT_S)
            for ref in done:
                with contextlib.suppress(Exception):  # cancelled: TaskCancelledError
                    res = ray.get(ref)
                    if res.status is TaskStatus.OK:
                        finished.append(res)
        if not pending:
            break
    return finished


def run_ray(ray: ModuleType, specs: list[TaskSpec], refine_options: dict[str, Any], opts: EngineOptions,
            bar: BatchProgress) -> list[TaskResult]:
    """Every task as a Ray remote task; results in the order the tasks end."""
    results: list[TaskResult] = []
    with ray_session(ray, opts):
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
            results += _cancel(ray, refs, pending)
            ended = {r.name for r in results}
            raise BatchInterrupted(results, [s for s in refs.values() if s.name not in ended]) from exc
    return results
