"""The package layers hold: who may import whom (docs/DEVELOPING.md, the map), read from the source."""

from __future__ import annotations

import ast
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "panoimager_ros"
PRODUCT = ("core", "geometry", "prior", "completion", "splat", "io")  # the ROS-free product layers
ABOVE = ("ros", "eval", "synthetic", "cli", "cli_checks", "demo")  # what the product layers never import
RCLPY_ALLOWED = ("ros/", "eval/node_stream")  # the node and replayer; the stream benchmark drives the node over DDS


def _imports(path: Path) -> set[str]:
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module)
            out |= {f"{node.module}.{a.name}" for a in node.names}
    return out


def test_product_layers_import_nothing_above_them() -> None:
    bad = []
    for layer in PRODUCT:
        for path in (SRC / layer).rglob("*.py"):
            for name in _imports(path):
                parts = name.split(".")
                if parts[0] == "panoimager_ros" and len(parts) > 1 and parts[1] in ABOVE:
                    bad.append(f"{path.relative_to(SRC)} imports {name}")
    assert not bad, bad


def test_only_the_ros_package_imports_rclpy() -> None:
    users = sorted(str(p.relative_to(SRC)) for p in SRC.rglob("*.py")
                   if any(n == "rclpy" or n.startswith("rclpy.") for n in _imports(p)))
    assert users and all(u.startswith(RCLPY_ALLOWED) for u in users), users
