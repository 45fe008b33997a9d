"""Tests of the skip policy of test/conftest.py: under PANOIMAGER_CI=1 an unlisted skip fails the run."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

CONFTEST = Path(__file__).resolve().parent / "conftest.py"
MODULE_SKIP = '''
import pytest

pytest.importorskip("no_such_package_xyz")

def test_never_runs():
    pass
'''
CASES = '''
import pytest

def test_runs():
    assert True

@pytest.mark.skipif(True, reason="gsplat with CUDA not available")
def test_listed():
    pass

def test_maybe_unlisted():
    if {unlisted}:
        pytest.skip("C++ kernel not built (python -m panoimager_ros.splat.build_ext)")
'''


def _run(tmp_path: Path, ci: bool, unlisted: bool = False, module_skip: bool = False) -> subprocess.CompletedProcess:
    shutil.copy(CONFTEST, tmp_path / "conftest.py")
    (tmp_path / "test_cases.py").write_text(CASES.format(unlisted=unlisted))
    if module_skip:
        (tmp_path / "test_module_skip.py").write_text(MODULE_SKIP)
    env = {k: v for k, v in os.environ.items() if k != "PANOIMAGER_CI"}
    if ci:
        env["PANOIMAGER_CI"] = "1"
    return subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(tmp_path)],
                          cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120, check=False)


def test_listed_skips_pass_under_ci(tmp_path) -> None:
    res = _run(tmp_path, ci=True)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "1 skipped" in res.stdout and "not on the allowlist" not in res.stdout


@pytest.mark.parametrize("ci", [False, True])
def test_unlisted_skips_are_listed_and_fail_only_under_ci(tmp_path, ci) -> None:
    # A test's skip and a module's importorskip (a collection skip), neither on the allowlist.
    res = _run(tmp_path, ci=ci, unlisted=True, module_skip=True)
    assert res.returncode == (1 if ci else 0), res.stdout + res.stderr
    assert "skips not on the allowlist of test/conftest.py (2)" in res.stdout
    assert "test_cases.py::test_maybe_unlisted: C++ kernel not built" in res.stdout
    assert "test_module_skip.py: could not import 'no_such_package_xyz'" in res.stdout
    assert "1 passed" in res.stdout and "3 skipped" in res.stdout


def test_every_allowlist_entry_says_why() -> None:
    sys.path.insert(0, str(CONFTEST.parent))
    try:
        import conftest
    finally:
        sys.path.pop(0)
    assert conftest.SKIP_ALLOWLIST and all(len(why) > 10 for _, why in conftest.SKIP_ALLOWLIST)
    assert conftest.skip_allowed("no ../shared: the living-room scene is absent")
    assert not conftest.skip_allowed("could not import 'rclpy': No module named 'rclpy'")
    assert not conftest.skip_allowed("C++ rasterizer not built (python -m panoimager_ros.splat.build_ext)")
