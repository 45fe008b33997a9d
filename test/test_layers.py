"""The package layers hold: who may import whom (docs/DEVELOPING.md, the map), read from the source."""

from __future__ import annotations

import ast
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "panoimager_ros"
PRODUCT = ("core", "geometry", "prior", "completion", "splat", "pipeline", "io")  # the ROS-free product layers
ABOVE = ("ros", "eval", "synthetic", "batch", "cli", "cli_checks", "cli_refine", "demo")  # what the product layers never import
RCLPY_ALLOWED = ("ros/", "eval/node_stream")  # the node and replayer; the stream benchmark drives the node over DDS


def _module_name(path: Path) -> str:
    parts = path.relative_to(SRC.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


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


STAGES_BELOW_PIPELINE = ("core", "geometry", "prior", "completion", "splat")  # the orchestration sits above these


def test_the_stages_and_core_never_import_the_orchestration() -> None:
    bad = []
    for layer in STAGES_BELOW_PIPELINE:
        for path in (SRC / layer).rglob("*.py"):
            bad += [f"{path.relative_to(SRC)} imports {n}" for n in _imports(path)
                    if n == "panoimager_ros.pipeline" or n.startswith("panoimager_ros.pipeline.")]
    assert not bad, bad


def test_only_the_ros_package_imports_rclpy() -> None:
    users = sorted(str(p.relative_to(SRC)) for p in SRC.rglob("*.py")
                   if any(n == "rclpy" or n.startswith("rclpy.") for n in _imports(p)))
    assert users and all(u.startswith(RCLPY_ALLOWED) for u in users), users


def _file_graph() -> dict[str, set[str]]:
    """Module -> the product modules it imports, at any depth of its code (lazy imports count too)."""
    files = {_module_name(p): p for p in SRC.rglob("*.py")}
    graph: dict[str, set[str]] = {}
    for name, path in files.items():
        targets = set()
        for imported in _imports(path):
            while imported and imported not in files:  # `from pkg.mod import name` -> pkg.mod
                imported = imported.rpartition(".")[0]
            if imported and imported != name and not name.startswith(imported + "."):  # a package's own __init__
                targets.add(imported)
        graph[name] = targets
    return graph


def import_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_import_cycles_are_found() -> None:
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}, "e": set()}
    assert import_cycles(graph) == [["a", "b", "c"]]
    assert import_cycles({"a": {"b"}, "b": set()}) == []


def test_no_import_circle_between_files() -> None:
    """Imports point one way: no two files of the product import each other, directly or round a loop."""
    graph = _file_graph()
    assert len(graph) > 100 and graph["panoimager_ros.splat.rasterize"]
    assert import_cycles(graph) == []
