"""``colcon build`` of this package into a fresh workspace, and the installed node started as a ROS user would:

    source install/setup.bash && install/panoimager_ros/lib/panoimager_ros/panoimager_node \
        --ros-args -r __ns:=/ci --params-file my_panoimager.yaml

(the file ``ros2 run panoimager_ros panoimager_node`` runs).

colcon comes from ``make colcon-tools`` (requirements-colcon.txt, into .colcon-tools/, never the project's
venv); the test skips when it is absent. The built package must hold the three executables, package.xml,
the config, RViz and launch files, be found through the ament index of the sourced workspace, and its node
must come up in its namespace, read the installed parameter file (edited as a user would) and stop cleanly
on Ctrl-C. About 25 s on two shared cores.
"""

from __future__ import annotations

import os
import random
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
TOOLS = REPO / ".colcon-tools"
BUILD_TIMEOUT_S = 300
START_TIMEOUT_S = 60.0

if not (TOOLS / "colcon_core").is_dir():
    pytest.skip("colcon is not installed (make colcon-tools)", allow_module_level=True)
pytest.importorskip("rclpy")


def copy_sources(dest: Path) -> None:
    """The package's tracked and untracked-but-not-ignored files (what a clone holds), into ``dest``."""
    listed = subprocess.run(["git", "ls-files", "-co", "--exclude-standard"], cwd=REPO, capture_output=True,
                            text=True, check=False)
    if listed.returncode != 0:
        shutil.copytree(REPO, dest, ignore=shutil.ignore_patterns(".git", ".venv", ".colcon-tools", "build",
                                                                  "install", "log", "_cpp_build", "__pycache__"))
        return
    for rel in listed.stdout.splitlines():
        src = REPO / rel
        if src.is_file():
            (dest / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / rel)


def clean_env(tmp: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PYTHON", "AMENT_", "COLCON_", "ROS_"))}
    return dict(env, ROS_HOME=str(tmp / "ros_home"), ROS_DOMAIN_ID=str(random.randint(100, 200)),
                ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", OMP_NUM_THREADS="1", PYTHONUNBUFFERED="1")


@pytest.fixture(scope="module")
def workspace(tmp_path_factory) -> Path:
    ws = tmp_path_factory.mktemp("colcon_ws")
    copy_sources(ws / "src" / "panoimager_ros")
    env = dict(clean_env(ws), PYTHONPATH=str(TOOLS))
    done = subprocess.run([sys.executable, "-m", "colcon", "build", "--base-paths", "src"], cwd=ws, env=env,
                          capture_output=True, text=True, timeout=BUILD_TIMEOUT_S, check=False)
    assert done.returncode == 0, done.stdout + done.stderr
    return ws


def sourced(ws: Path, command: str) -> list[str]:
    return ["bash", "-c", f"source {ws / 'install' / 'setup.bash'} && {command}"]


def test_colcon_build_installs_executables_config_and_launch(workspace) -> None:
    prefix = workspace / "install" / "panoimager_ros"
    for exe in ("panoimager", "panoimager_node", "panoimager_replay"):
        assert os.access(prefix / "lib" / "panoimager_ros" / exe, os.X_OK), exe
    share = prefix / "share" / "panoimager_ros"
    for rel in ("package.xml", "LICENSE", "CHANGELOG.rst", "config/panoimager.yaml", "config/panoimager.rviz",
                "launch/panoimager.launch.py"):
        assert (share / rel).is_file(), rel
    assert (prefix / "share" / "ament_index" / "resource_index" / "packages" / "panoimager_ros").is_file()
    probe = ("python3 -c 'import panoimager_ros; from ament_index_python.packages import get_package_share_directory"
             " as g; print(g(\"panoimager_ros\")); print(panoimager_ros.__file__)'")
    out = subprocess.run(sourced(workspace, probe.replace("python3", sys.executable)), cwd=workspace, env=clean_env(workspace),
                         capture_output=True, text=True, timeout=60, check=False)
    assert out.returncode == 0, out.stderr
    share_dir, module = out.stdout.split()
    assert Path(share_dir) == share
    assert Path(module).is_relative_to(prefix)  # the installed copy, not the source tree


def rasterizer_cache(ws: Path) -> tuple[dict[str, str], str]:
    """The node's environment and the rasterizer its start line must name.

    An installed package has no in-tree C++ build: the node looks in $XDG_CACHE_HOME/panoimager/cpp and
    compiles there on first start. The compile (about a minute) is the Makefile's: where it built, its
    library is put in the test's cache (the node must find and load it there); else building is off.
    """
    env = dict(clean_env(ws), XDG_CACHE_HOME=str(ws / "xdg_cache"))
    from panoimager_ros.splat import build_ext

    library = build_ext.library_path()
    if not library.is_file():
        return dict(env, PANOIMAGER_BUILD_CPP="0"), "rasterizer: PyTorch reference fallback"
    cache = ws / "xdg_cache" / "panoimager" / "cpp"
    cache.mkdir(parents=True, exist_ok=True)
    shutil.copy2(library, cache / library.name)
    return env, f"rasterizer: C++ kernels (CPU) ({cache / library.name})"


def test_the_installed_node_starts_in_its_namespace_and_stops_on_sigint(workspace) -> None:
    log_path = workspace / "node.log"
    env, rasterizer = rasterizer_cache(workspace)
    installed = workspace / "install" / "panoimager_ros" / "share" / "panoimager_ros" / "config" / "panoimager.yaml"
    text = installed.read_text()
    assert "num_panoramas: 4 " in text and 'trigger_policy: "on_failure"' in text
    params = workspace / "my_panoimager.yaml"  # the installed file (keyed /**) with two values changed
    params.write_text(text.replace("num_panoramas: 4 ", "num_panoramas: 5 ").replace('"on_failure"', '"manual"'))
    cmd = (f"exec {workspace}/install/panoimager_ros/lib/panoimager_ros/panoimager_node --ros-args -r __ns:=/ci"
           f" --params-file {params}")
    with open(log_path, "w") as log:
        proc = subprocess.Popen(sourced(workspace, cmd), cwd=workspace, env=env, stdout=log,
                                stderr=subprocess.STDOUT, start_new_session=True)
    try:
        deadline = time.monotonic() + START_TIMEOUT_S
        while "rasterizer: " not in log_path.read_text() and time.monotonic() < deadline:
            assert proc.poll() is None, log_path.read_text()
            time.sleep(0.2)
        text = log_path.read_text()
        assert "subscribed to slam/status" in text, text
        assert "[ci.panoimager]" in text  # the logger is named after the namespaced node
        assert "param num_panoramas = 5" in text and "param trigger_policy = 'manual'" in text  # the file is read
        assert text.count("rasterizer: ") == 1 and rasterizer in text, text  # one line: which rasterizer runs
        assert (workspace / "ros_home" / "panoimager").is_dir()  # output_dir's default, under $ROS_HOME
        os.killpg(proc.pid, signal.SIGINT)
        assert proc.wait(30) == 0, log_path.read_text()
        assert "Traceback" not in log_path.read_text()
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(5)
