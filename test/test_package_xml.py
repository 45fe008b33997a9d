"""package.xml: every key resolves with rosdep for Jazzy on noble, and every import is declared.

The resolutions are a snapshot of ros/rosdistro (test/data/rosdistro_keys.yaml, written by
tools/rosdep_snapshot.py from a checkout): a key that is not in it, or that the snapshot lists as
unresolved, fails here. Refresh the snapshot against the current rosdistro before a release
(``tools/rosdep_snapshot.py CHECKOUT --check`` exits 1 when a key stopped resolving).
"""

from __future__ import annotations

import ast
import importlib.util
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
import yaml

REPO = Path(__file__).resolve().parents[1]
SNAPSHOT = yaml.safe_load((REPO / "test" / "data" / "rosdistro_keys.yaml").read_text())
sys.path.insert(0, str(REPO / "tools"))
import rosdep_snapshot  # noqa: E402

# third-party imports -> the rosdep key that provides them on an apt install
SYSTEM_KEYS = {"numpy": "python3-numpy", "scipy": "python3-scipy", "cv2": "python3-opencv", "yaml": "python3-yaml",
               "torch": "python3-torch"}
# imports of optional backends and tools (setup.py extras), never needed by the node or `panoimager refine`
OPTIONAL = {"trimesh", "embreex", "diffusers", "safetensors", "pycolmap", "depth_anything_3", "vggt", "gsplat",
            "huggingface_hub", "mcap", "mcap_ros2", "pytest", "lpips", "matplotlib", "PIL",
            "ray"}  # ray: `panoimager batch` only (requirements-batch.txt), never the node
# ROS 2 packages (import name = package name) that may be imported
ROS_PACKAGES = set(SNAPSHOT["ros_packages"]) | {"tf2_ros", "tf2_msgs", "launch_testing", "launch_testing_ros"}


def imported_modules() -> set[str]:
    """Top-level names imported anywhere in the shipped code (panoimager_ros/, msg_adapters/, launch/)."""
    names: set[str] = set()
    files = [*(REPO / "panoimager_ros").rglob("*.py"), *(REPO / "msg_adapters").rglob("*.py"),
             *(REPO / "launch").glob("*.py")]
    for path in files:
        if "_cpp_build" in path.parts:
            continue
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names |= {a.name.split(".")[0] for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names.add(node.module.split(".")[0])
    return names - set(sys.stdlib_module_names) - {"panoimager_ros", "msg_adapters", "__future__"}


def pip_requirements() -> set[str]:
    lines = (REPO / "requirements-ros.txt").read_text().splitlines()
    return {line.split("==")[0].strip() for line in lines if line.strip() and not line.startswith("#")}


def test_every_key_resolves_for_jazzy_on_noble() -> None:
    keys = rosdep_snapshot.package_keys()
    known = set(SNAPSHOT["ros_packages"]) | set(SNAPSHOT["system"])
    assert SNAPSHOT["unresolved"] == []
    assert [k for k in keys if k not in known] == [], "package.xml keys the rosdistro snapshot does not resolve"
    assert not [k for k in keys if k.endswith("-pip")], "pip-only keys cannot be released with bloom"


def test_every_imported_ros_package_and_system_module_is_declared() -> None:
    keys = set(rosdep_snapshot.package_keys())
    imported = imported_modules()
    ros = {m for m in imported if m in ROS_PACKAGES or m.endswith(("_msgs", "_srvs", "_interfaces")) or m == "rclpy"}
    assert sorted(ros - keys - {"tf2_ros", "tf2_msgs"}) == []  # tf2: optional (publish_tf), see issue 27
    system = imported - ros - OPTIONAL
    undeclared = [m for m in sorted(system) if SYSTEM_KEYS.get(m) not in keys and m not in pip_requirements()]
    assert undeclared == [], "imported but neither a package.xml key nor in requirements-ros.txt"
    assert {"rclpy", "rcl_interfaces", "ament_index_python", "numpy", "torch"} <= imported  # the scan sees them


def test_snapshot_reader_known_rules(tmp_path) -> None:
    """The rules rosdep_snapshot reads, against rosdep's own semantics (independent of the checkout)."""
    assert rosdep_snapshot.noble_apt({"ubuntu": ["python3-numpy"]}) == ["python3-numpy"]
    assert rosdep_snapshot.noble_apt({"ubuntu": {"*": ["python3-torch"], "focal": None}}) == ["python3-torch"]
    assert rosdep_snapshot.noble_apt({"ubuntu": {"noble": None, "*": ["x"]}}) is None  # null: not on noble
    assert rosdep_snapshot.noble_apt({"ubuntu": {"pip": {"packages": ["rosbags"]}}}) is None  # pip only
    assert rosdep_snapshot.noble_apt({"ubuntu": {"noble": {"apt": {"packages": ["y"]}}}}) == ["y"]
    assert rosdep_snapshot.noble_apt(None) is None
    (tmp_path / "jazzy").mkdir()
    (tmp_path / "rosdep").mkdir()
    (tmp_path / "jazzy" / "distribution.yaml").write_text(yaml.safe_dump({"repositories": {
        "rclpy": {"release": {"version": "7.1.11-1"}},
        "common_interfaces": {"release": {"packages": ["std_msgs"], "version": "5.3.8-1"}},
        "unreleased": {"source": {"url": "x"}}}}))
    (tmp_path / "rosdep" / "base.yaml").write_text(yaml.safe_dump({"python3-yaml": {"ubuntu": ["python3-yaml"]}}))
    (tmp_path / "rosdep" / "python.yaml").write_text(yaml.safe_dump({
        "python3-rosbags-pip": {"ubuntu": {"pip": {"packages": ["rosbags"]}}}}))
    snap = rosdep_snapshot.resolve(["rclpy", "std_msgs", "unreleased", "python3-yaml", "python3-rosbags-pip",
                                    "python3-torch-pip"], tmp_path)
    assert snap["ros_packages"] == {"rclpy": "7.1.11-1", "std_msgs": "5.3.8-1"}
    assert snap["system"] == {"python3-yaml": ["python3-yaml"]}
    assert snap["unresolved"] == ["unreleased", "python3-rosbags-pip", "python3-torch-pip"]


@pytest.mark.parametrize("name", ["LICENSE", "CHANGELOG.rst"])
def test_release_files_exist(name) -> None:
    assert (REPO / name).is_file()


def test_metadata_is_real_and_consistent() -> None:
    root = ET.parse(REPO / "package.xml").getroot()
    maintainer = root.find("maintainer")
    assert maintainer is not None and "example" not in maintainer.get("email", "")
    assert root.findtext("license") == "Apache-2.0"
    assert "Apache License" in (REPO / "LICENSE").read_text() and "Version 2.0" in (REPO / "LICENSE").read_text()
    assert root.find("url") is not None
    version = root.findtext("version")
    assert f"\n{version} (" in (REPO / "CHANGELOG.rst").read_text()  # catkin_pkg: "0.1.0 (YYYY-MM-DD)"
    spec = importlib.util.find_spec("catkin_pkg")
    if spec is not None:  # the parser colcon and bloom use, where installed
        from catkin_pkg.changelog import get_changelog_from_path
        from catkin_pkg.package import parse_package

        parse_package(str(REPO / "package.xml")).validate()
        assert get_changelog_from_path(str(REPO / "CHANGELOG.rst")).get_content_of_version(version)
