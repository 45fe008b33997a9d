"""Tests of panoimager_ros/batch/run_ray.py: the one-line reasons of Ray failures, and Ctrl-C in the serial loop.

The tasks on a real local Ray (retries, cancellation) are tested in test_command.py.
"""

from __future__ import annotations

import io

import pytest

from panoimager_ros.batch import run_ray
from panoimager_ros.batch.progress import BatchProgress
from panoimager_ros.batch.tasks import TaskSpec
from panoimager_ros.batch.worker import TaskResult, TaskStatus

SPECS = [TaskSpec(n, f"/in/{n}", f"/root/{n}") for n in ("a", "b", "c")]
OPTS = run_ray.EngineOptions(workers=1, cpus_per_task=1, gpus_per_task=0.0, address=None, max_retries=2)


def test_a_lost_worker_and_a_task_error_are_one_line_each() -> None:
    ray = pytest.importorskip("ray")
    lost = run_ray.ray_failure(ray, SPECS[0], ray.exceptions.WorkerCrashedError(), OPTS.max_retries)
    assert lost.status is TaskStatus.FAILED and lost.reason.startswith("worker lost (WorkerCrashedError) after 2")
    raised = ray.exceptions.RayTaskError("run_task", "Traceback...\nline 2", OSError("log\nunwritable"))
    res = run_ray.ray_failure(ray, SPECS[1], raised, OPTS.max_retries)
    assert res.reason == "OSError: log unwritable" and res.name == "b"


def test_ctrl_c_in_the_serial_loop_keeps_the_results_so_far(monkeypatch) -> None:
    ran: list[str] = []

    def fake_task(spec: TaskSpec, _options: dict, _threads: int) -> TaskResult:
        if spec.name == "b":
            raise KeyboardInterrupt
        ran.append(spec.name)
        return TaskResult(spec.name, spec.input, TaskStatus.OK)

    monkeypatch.setattr(run_ray, "run_task", fake_task)
    bar = BatchProgress(3, 1, stream=io.StringIO(), tty=False)
    with pytest.raises(run_ray.BatchInterrupted) as stop:
        run_ray.run_serial(SPECS, {}, OPTS, bar)
    assert [r.name for r in stop.value.results] == ran == ["a"]
    assert [s.name for s in stop.value.unfinished] == ["b", "c"] and bar.done == 1
