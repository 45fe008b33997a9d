"""Tests of panoimager_ros/ros/job_process.py: a job in a spawned child process."""

from __future__ import annotations

import sys
import threading
import time
from pathlib import Path

import pytest

from panoimager_ros.core.errors import CancelledError
from panoimager_ros.core.types import CancelToken
from panoimager_ros.ros.job_process import ProcessCancelToken, run_in_process

sys.path.insert(0, str(Path(__file__).parent))  # a spawned child imports the jobs by module name
from jobproc_helpers import job_ignores_cancel, job_ok, job_raises, job_waits_for_cancel, job_writes_pid_then_marker


def test_result_and_progress_are_relayed() -> None:
    seen: list[tuple[str, float, str]] = []
    assert run_in_process(job_ok, (21,), CancelToken(), lambda *a: seen.append(a)) == 42
    assert seen == [("work", 0.5, "half"), ("work", 1.0, "done")]


def test_cancel_is_forwarded_and_partial_output_removed(tmp_path) -> None:
    token = CancelToken()
    partial = tmp_path / "job_1.partial"
    threading.Timer(3.0, token.cancel).start()
    with pytest.raises(CancelledError, match="^cancelled at spin$"):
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
    with pytest.raises(CancelledError, match="^cancelled at x$"):
        tok.raise_if_cancelled("x")
    other = mp.get_context("spawn").Event()
    ProcessCancelToken(other).cancel()  # cancelling through the token sets the shared event
    assert other.is_set()
    # the token is a CancelToken over that event: it inherits the interface, re-implements none of it
    assert [k for k in vars(ProcessCancelToken) if not k.startswith("__")] == []


PARENT = """
import sys
sys.path.insert(0, {helpers!r})
from jobproc_helpers import job_writes_pid_then_marker
from panoimager_ros.ros.job_process import run_in_process
from panoimager_ros.core.types import CancelToken
if __name__ == "__main__":
    run_in_process(job_writes_pid_then_marker, ({pid!r}, {marker!r}, 4.0), CancelToken())
"""


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(") ", 1)[1][0] not in "ZX"  # a zombie is dead
    except FileNotFoundError:
        return False


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_child_dies_when_its_parent_is_sigkilled(tmp_path) -> None:
    import os
    import signal
    import subprocess

    pid_path, marker = tmp_path / "child.pid", tmp_path / "marker"
    script = tmp_path / "parent.py"
    script.write_text(PARENT.format(helpers=str(Path(__file__).parent), pid=str(pid_path), marker=str(marker)))
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(Path(__file__).parents[2]), os.environ.get("PYTHONPATH", "")]))
    parent = subprocess.Popen([sys.executable, str(script)], env=env)
    deadline = time.monotonic() + 30
    while not pid_path.exists() or not pid_path.read_text():
        assert time.monotonic() < deadline and parent.poll() is None, "the job child never started"
        time.sleep(0.05)
    child = int(pid_path.read_text())
    assert _alive(child)
    parent.send_signal(signal.SIGKILL)
    parent.wait(10)
    deadline = time.monotonic() + 3.0
    while _alive(child) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not _alive(child), "the job child outlived its SIGKILLed parent"
    time.sleep(4.5)  # past the job's own wait: a surviving child would have written the marker
    assert not marker.exists()


def test_child_ignores_sigint_and_is_cancelled_through_the_token(tmp_path) -> None:
    """Ctrl-C reaches the whole process group: the child must not die of KeyboardInterrupt."""
    import os
    import signal

    pid_path, marker = tmp_path / "child.pid", tmp_path / "marker"
    token = CancelToken()
    result: dict = {}

    def run() -> None:
        try:
            result["value"] = run_in_process(job_writes_pid_then_marker, (str(pid_path), str(marker), 1.5), token)
        except Exception as exc:  # noqa: BLE001 - recorded for the assertion
            result["error"] = exc

    thread = threading.Thread(target=run)
    thread.start()
    deadline = time.monotonic() + 30
    while not pid_path.exists() or not pid_path.read_text():
        assert time.monotonic() < deadline, "the job child never started"
        time.sleep(0.05)
    os.kill(int(pid_path.read_text()), signal.SIGINT)
    thread.join(30)
    assert "error" not in result, result
    assert marker.exists()  # the child finished its job despite the SIGINT


def test_a_token_grace_overrides_the_default() -> None:
    token = CancelToken()
    token.grace_s = 0.3  # type: ignore[attr-defined]  (what NodeCore.shutdown sets)
    token.cancel()
    t0 = time.monotonic()
    with pytest.raises(CancelledError, match="terminated"):
        run_in_process(job_ignores_cancel, (), token, grace_s=60.0)
    assert time.monotonic() - t0 < 15  # not the 60 s default grace
