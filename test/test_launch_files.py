"""launch/panoimager.launch.py and config/panoimager.rviz, read against the node they serve.

ROS 2's ``launch`` is not among the registry's wheels, so the launch file is checked from its syntax tree
(arguments declared, environment scoped to the node, every argument used); where ``launch`` and
``launch_ros`` are importable the description is also built and evaluated. The RViz config must show the
topics the node publishes, with the node's QoS, in the node's default map frame.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest
import yaml

from panoimager_ros.ros.config import NodeConfig

REPO = Path(__file__).resolve().parents[1]
LAUNCH = REPO / "launch" / "panoimager.launch.py"
RVIZ = REPO / "config" / "panoimager.rviz"
NODE = REPO / "panoimager_ros" / "ros" / "node.py"
ARGUMENTS = {"namespace", "params_file", "use_sim_time", "log_level", "large_messages"}
RVIZ_CLASSES = {"PointCloud2": "PointCloud2", "PoseArray": "PoseArray", "Path": "PathMsg", "Image": "Image"}


def calls(tree: ast.AST, name: str) -> list[ast.Call]:
    """Every call of ``name`` (a plain name or an attribute) in ``tree``."""
    def called(node: ast.Call) -> str:
        f = node.func
        return f.id if isinstance(f, ast.Name) else f.attr if isinstance(f, ast.Attribute) else ""
    return [n for n in ast.walk(tree) if isinstance(n, ast.Call) and called(n) == name]


def string_args(found: list[ast.Call]) -> list[str]:
    return [c.args[0].value for c in found if c.args and isinstance(c.args[0], ast.Constant)]


def keyword(call: ast.Call, name: str) -> ast.expr | None:
    return next((k.value for k in call.keywords if k.arg == name), None)


def launch_tree() -> ast.Module:
    return ast.parse(LAUNCH.read_text(), str(LAUNCH))


def test_launch_file_declares_the_arguments_and_uses_each() -> None:
    tree = launch_tree()
    compile(tree, str(LAUNCH), "exec")
    assert set(string_args(calls(tree, "DeclareLaunchArgument"))) == ARGUMENTS
    assert set(string_args(calls(tree, "LaunchConfiguration"))) == ARGUMENTS  # none declared and ignored
    node = calls(tree, "Node")
    assert len(node) == 1
    for kw in ("namespace", "parameters", "ros_arguments", "additional_env"):
        assert keyword(node[0], kw) is not None, kw


def test_launch_file_environment_is_scoped_to_the_node() -> None:
    """SetEnvironmentVariable outside a scoped group leaks into everything launched after an include."""
    tree = launch_tree()
    assert calls(tree, "SetEnvironmentVariable") == []
    env = keyword(calls(tree, "Node")[0], "additional_env")
    assert "FASTRTPS_DEFAULT_PROFILES_FILE" in ast.unparse(env)


def test_launch_file_builds_where_launch_is_installed(tmp_path, monkeypatch) -> None:
    pytest.importorskip("launch")
    pytest.importorskip("launch_ros")
    import importlib.util

    from launch.launch_context import LaunchContext

    share = tmp_path / "share" / "panoimager_ros"
    (share / "config").mkdir(parents=True)
    index = tmp_path / "share" / "ament_index" / "resource_index" / "packages"
    index.mkdir(parents=True)
    (index / "panoimager_ros").touch()
    monkeypatch.setenv("AMENT_PREFIX_PATH", str(tmp_path))
    spec = importlib.util.spec_from_file_location("panoimager_launch", LAUNCH)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    description = module.generate_launch_description()
    assert {a.name for a in description.get_launch_arguments()} == ARGUMENTS
    for large, expected in (("true", {"FASTRTPS_DEFAULT_PROFILES_FILE"}), ("false", None)):
        context = LaunchContext()
        context.launch_configurations.update(large_messages=large)
        (node,) = module.node_action(context)
        env = node.additional_env
        assert (None if env is None else {k[0].perform(context) for k, _ in env}) == expected


def published_topics() -> dict[str, str]:
    """{message class: topic} of the node's create_publisher calls (node.py), private names as written."""
    found = {}
    for call in calls(ast.parse(NODE.read_text()), "create_publisher"):
        cls, topic = call.args[0], call.args[1]
        if isinstance(cls, ast.Name) and isinstance(topic, ast.Constant):
            found[cls.id] = topic.value
    return found


def rviz_displays() -> dict[str, dict]:
    config = yaml.safe_load(RVIZ.read_text())
    displays = config["Visualization Manager"]["Displays"]
    return {d["Class"].split("/")[-1]: d for d in displays}


def test_rviz_shows_cloud_poses_path_and_render_as_the_node_publishes_them() -> None:
    topics = published_topics()
    displays = rviz_displays()
    for rviz_class, msg_class in RVIZ_CLASSES.items():
        topic = displays[rviz_class]["Topic"]
        private = topics[msg_class]
        assert private.startswith("~/")
        assert topic["Value"] == "/panoimager/" + private[2:], rviz_class  # node "panoimager", no namespace
        assert topic["Durability Policy"] == "Transient Local" and topic["Reliability Policy"] == "Reliable"
        assert displays[rviz_class]["Enabled"] is True
    assert "MAP_QOS" in NODE.read_text() and "TRANSIENT_LOCAL" in NODE.read_text()


def test_rviz_fixed_frame_is_the_node_default_map_frame() -> None:
    config = yaml.safe_load(RVIZ.read_text())
    assert config["Visualization Manager"]["Global Options"]["Fixed Frame"] == NodeConfig().world_frame_id
