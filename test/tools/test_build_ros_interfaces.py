"""tools/build_ros_interfaces.py: tf2_msgs as Jazzy releases it, built into the venv and usable over DDS.

The interface text is checked against Jazzy's type hashes (rosbags' Jazzy type store, an
independent source) without any build; the path rewrite and the source digest on a scratch
prefix. The installed tf2_msgs (``make`` builds it; under CI a failed build fails the run) must
import, advertise Jazzy's TFMessage hash on the graph, and carry a transient-local ``/tf_static``
from a publisher in one process to a subscriber started after it in another.
"""

from __future__ import annotations

import contextlib
import importlib.util
import os
import random
import subprocess
import sys
import textwrap
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
DOMAINS = (201, 232)  # this file's DDS domains (node tests use 100-200, stream benchmarks 1-99)
NOT_BUILT = "{} not built into this venv (make builds it: tools/build_ros_interfaces.py)"


@pytest.fixture(scope="module")
def bri():
    spec = importlib.util.spec_from_file_location("build_ros_interfaces", REPO / "tools" / "build_ros_interfaces.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules["build_ros_interfaces"] = mod
    spec.loader.exec_module(mod)
    yield mod
    sys.modules.pop("build_ros_interfaces", None)


def _jazzy_hash_of_text(msg: Path, typename: str) -> tuple[str, str]:
    """(hash of the .msg text with Jazzy's dependencies, Jazzy's own hash) per rosbags' Jazzy store."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    jazzy = get_typestore(Stores.ROS2_JAZZY)
    store = get_typestore(Stores.EMPTY)
    store.register({k: v for k, v in jazzy.fielddefs.items() if not k.startswith("tf2_msgs/")})
    store.register(get_types_from_msg(msg.read_text(), typename))
    return store.hash_rihs01(typename), jazzy.hash_rihs01(typename)


@pytest.mark.parametrize("name", ["TFMessage", "TF2Error"])
def test_message_text_hashes_as_jazzy(bri, name: str) -> None:
    ours, jazzy = _jazzy_hash_of_text(bri.INTERFACES_DIR / "tf2_msgs" / "msg" / f"{name}.msg", f"tf2_msgs/msg/{name}")
    assert ours == jazzy
    if name == "TFMessage":
        assert bri.PACKAGES[0].type_hash == jazzy


def test_fix_container_paths_rewrites_once(bri, tmp_path: Path) -> None:
    cmake = tmp_path / "share" / "std_msgs" / "cmake"
    cmake.mkdir(parents=True)
    export = cmake / "export_std_msgs__rosidl_generator_pyExport.cmake"
    export.write_text('INTERFACE_INCLUDE_DIRECTORIES "/opt/python/cp311-cp311/include/python3.11;'
                      '/opt/python/cp311-cp311/lib/python3.11/site-packages/numpy/_core/include"\n')
    resource = tmp_path / "share" / "ament_index" / "resource_index" / "parent_prefix_path"
    resource.mkdir(parents=True)
    (resource / "std_msgs").write_text("/opt/python/cp311-cp311")
    paths = bri.VenvPaths(prefix=tmp_path, python=Path(sys.executable), py_include="/py/inc", numpy_include="/np/inc")
    assert bri.fix_container_paths(paths) == 2
    assert export.read_text() == 'INTERFACE_INCLUDE_DIRECTORIES "/py/inc;/np/inc"\n'
    assert (resource / "std_msgs").read_text() == str(tmp_path)
    assert bri.fix_container_paths(paths) == 0


def test_source_digest_follows_the_text(bri, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    (tmp_path / "pkg" / "msg").mkdir(parents=True)
    msg = tmp_path / "pkg" / "msg" / "A.msg"
    msg.write_text("int32 a\n")
    monkeypatch.setattr(bri, "INTERFACES_DIR", tmp_path)
    pkg = bri.InterfacePackage(name="pkg", probe_module="pkg.msg", probe_type="A", type_hash="")
    first = bri.source_digest(pkg)
    msg.write_text("int64 a\n")
    assert bri.source_digest(pkg) != first


def test_bad_venv_is_one_line(bri, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert bri.main(["--venv", str(tmp_path / "missing")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "missing" in err[0] and "virtual environment" in err[0]


def _require(package: str) -> None:
    pytest.importorskip("rclpy")
    if importlib.util.find_spec(package) is None:
        pytest.skip(NOT_BUILT.format(package))


def test_installed_and_current(bri) -> None:
    _require("tf2_msgs")
    from tf2_msgs.action import LookupTransform
    from tf2_msgs.msg import TF2Error, TFMessage
    from tf2_msgs.srv import FrameGraph

    assert TFMessage().transforms == [] and TF2Error.TRANSFORM_ERROR == 6
    assert FrameGraph.Response().frame_yaml == "" and LookupTransform.Goal().advanced is False
    paths = bri.venv_paths(Path(sys.prefix))
    assert all(bri.is_current(paths, pkg) for pkg in bri.PACKAGES), "stale: run tools/build_ros_interfaces.py"


PUBLISHER = textwrap.dedent("""
    import sys, rclpy
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from geometry_msgs.msg import TransformStamped
    from tf2_msgs.msg import TFMessage
    rclpy.init()
    node = rclpy.create_node("tf_static_pub_test")
    qos = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL, reliability=ReliabilityPolicy.RELIABLE)
    pub = node.create_publisher(TFMessage, "/tf_static", qos)
    t = TransformStamped()
    t.header.frame_id, t.child_frame_id = "map", sys.argv[1]
    t.transform.translation.x, t.transform.rotation.w = 1.5, 1.0
    pub.publish(TFMessage(transforms=[t]))
    print("published", flush=True)
    sys.stdin.readline()  # stay up until the test is done
    node.destroy_node()
    rclpy.try_shutdown()
""")


def _free_domain() -> int:
    from panoimager_ros.eval.node_stream_graph import domain_participants

    for domain in random.sample(range(DOMAINS[0], DOMAINS[1] + 1), 4):
        if not domain_participants(domain, wait_s=0.5):
            return domain
    pytest.fail(f"no free DDS domain in {DOMAINS}")


def _receive_late(domain: int, child: str, deadline_s: float) -> tuple[list, str]:
    """Subscribe (transient local) after the publisher sent; (messages received, publisher's type hash)."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from tf2_msgs.msg import TFMessage

    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain)
    try:
        node = rclpy.create_node("tf_static_late_sub_test", context=ctx)
        got: list = []
        qos = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL, reliability=ReliabilityPolicy.RELIABLE)
        node.create_subscription(TFMessage, "/tf_static", got.append, qos)
        executor = SingleThreadedExecutor(context=ctx)
        executor.add_node(node)
        end = time.monotonic() + deadline_s
        while not any(t.child_frame_id == child for m in got for t in m.transforms) and time.monotonic() < end:
            executor.spin_once(timeout_sec=0.1)
        infos = node.get_publishers_info_by_topic("/tf_static")
        type_hash = str(infos[0].topic_type_hash) if infos else ""
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)
    return got, type_hash


@contextlib.contextmanager
def _child(script: str, args: list[str], domain: int, tmp_path: Path, ready: str) -> Iterator[None]:
    """Run ``script`` in another process on ``domain`` until the block ends; it prints ``ready`` when set up."""
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               ROS_LOG_DIR=str(tmp_path), PYTHONUNBUFFERED="1")
    proc = subprocess.Popen([sys.executable, "-c", script, *args], env=env, stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None and proc.stderr is not None
        if proc.stdout.readline().strip() != ready:
            proc.kill()
            pytest.fail(f"the child process failed: {proc.stderr.read().strip()[-500:]}")
        yield
    finally:
        try:
            proc.communicate("\n", timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.communicate()


def test_tf_static_reaches_a_late_subscriber_in_another_process(bri, tmp_path: Path,
                                                               monkeypatch: pytest.MonkeyPatch) -> None:
    _require("tf2_msgs")
    monkeypatch.setenv("ROS_LOG_DIR", str(tmp_path))
    domain = _free_domain()
    child = f"late_test_{os.getpid()}"
    with _child(PUBLISHER, [child], domain, tmp_path, ready="published"):
        time.sleep(1.0)  # the subscriber comes up after the message went out
        got, type_hash = _receive_late(domain, child, deadline_s=10.0)
    ours = [t for m in got for t in m.transforms if t.child_frame_id == child]
    assert ours, f"no /tf_static with child {child} within 10 s on domain {domain}"
    assert ours[0].header.frame_id == "map" and ours[0].transform.translation.x == 1.5
    assert type_hash == bri.PACKAGES[0].type_hash
