"""Tests of panoimager_ros/job_process.py: a job in a spawned child process."""

from __future__ import annotations

import sys
import threading
import time
from pathlib import Path

import pytest

from panoimager_ros.errors import CancelledError
from panoimager_ros.job_process import ProcessCancelToken, run_in_process
from panoimager_ros.types import CancelToken

sys.path.insert(0, str(Path(__file__).parent))  # a spawned child imports the jobs by module name
from jobproc_helpers import job_ignores_cancel, job_ok, job_raises, job_waits_for_cancel  # noqa: E402


def test_result_and_progress_are_relayed() -> None:
    seen: list[tuple[str, float, str]] = []
    assert run_in_process(job_ok, (21,), CancelToken(), lambda *a: seen.append(a)) == 42
    assert seen == [("work", 0.5, "half"), ("work", 1.0, "done")]


def test_cancel_is_forwarded_and_partial_output_removed(tmp_path) -> None:
    token = CancelToken()
    partial = tmp_path / "job_1.partial"
    threading.Timer(3.0, token.cancel).start()
    with pytest.raises(CancelledError):
        run_in_process(job_waits_for_cancel, (str(partial),), token, partial_dir=partial)
    assert not partial.exists()


def test_child_errors_become_runtime_errors() -> None:
    with pytest.raises(RuntimeError, match="ValueError: bad panorama 3"):
        run_in_process(job_raises, (), CancelToken())


def test_unresponsive_child_is_terminated() -> None:
    token = CancelToken()
    token.cancel()
    t0 = time.monotonic()
    with pytest.raises(CancelledError, match="terminated"):
        run_in_process(job_ignores_cancel, (), token, grace_s=0.5)
    assert time.monotonic() - t0 < 20


def test_process_token_shares_its_flag() -> None:
    import multiprocessing as mp

    ev = mp.get_context("spawn").Event()
    tok = ProcessCancelToken(ev)
    assert not tok.cancelled
    ev.set()
    assert tok.cancelled
    with pytest.raises(CancelledError):
        tok.raise_if_cancelled("x")
