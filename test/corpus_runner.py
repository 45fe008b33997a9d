"""Runs ``panoimager`` cases for test_bad_input_corpus.py, each in its own process.

``python test/corpus_runner.py CASES.json RESULTS.json``: a fresh interpreter imports the CLI once,
then forks one child per case; the child runs ``panoimager_ros.cli.main(argv)`` in the case's
folder with its stdout and stderr on files, and exits with main's code. An exception escaping
main is printed as the interpreter would (a traceback) and exits 1, so the test sees it.
Forking after the imports keeps ~40 cases well under the test-module time budget, while each case
still gets its own process, file descriptors and exit code.
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
import time
import traceback

CASE_TIMEOUT_S = 120.0  # a case running longer is killed and reported as rc -9


def _child(argv: list[str], cwd: str, out_path: str, err_path: str) -> None:
    out_fd = os.open(out_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    err_fd = os.open(err_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    os.dup2(out_fd, 1)
    os.dup2(err_fd, 2)
    os.chdir(cwd)
    rc = 1
    try:
        from panoimager_ros.cli import main

        rc = int(main(argv) or 0)
    except SystemExit as exc:  # argparse
        rc = exc.code if isinstance(exc.code, int) else 1
    except BaseException:  # noqa: BLE001 - reported, like an uncaught exception
        traceback.print_exc()
        rc = 1
    finally:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(rc)


def _wait(pid: int) -> int:
    deadline = time.monotonic() + CASE_TIMEOUT_S
    while time.monotonic() < deadline:
        done, status = os.waitpid(pid, os.WNOHANG)
        if done:
            return os.waitstatus_to_exitcode(status)
        time.sleep(0.01)
    os.kill(pid, 9)
    os.waitpid(pid, 0)
    return -9


def run_cases(cases: list[dict]) -> list[dict]:
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        out_path, err_path = os.path.join(tmp, "out"), os.path.join(tmp, "err")
        for case in cases:
            sys.stdout.flush()
            sys.stderr.flush()
            pid = os.fork()
            if pid == 0:
                _child(case["argv"], case["cwd"], out_path, err_path)
            rc = _wait(pid)
            with open(out_path, encoding="utf-8", errors="replace") as fo, \
                    open(err_path, encoding="utf-8", errors="replace") as fe:
                results.append({"rc": rc, "stdout": fo.read(), "stderr": fe.read()})
    return results


PRELOAD = ("panoimager_ros.cli", "panoimager_ros.core.config", "panoimager_ros.io.inputs", "panoimager_ros.core.keyframes",
           "panoimager_ros.io.outputs", "panoimager_ros.splat.model_io", "panoimager_ros.io.tum", "panoimager_ros.ros.replay_cli",
           "panoimager_ros.eval.harness", "rosbags.highlevel")  # imported once, before the forks (no torch work)

if __name__ == "__main__":
    import importlib

    for name in PRELOAD:
        importlib.import_module(name)

    with open(sys.argv[1], encoding="utf-8") as fh:
        todo = json.load(fh)
    with open(sys.argv[2], "w", encoding="utf-8") as fh:
        json.dump(run_cases(todo), fh)
