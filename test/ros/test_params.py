"""The node's names and parameters as a ROS user starts it, in its own process over real rclpy + Fast DDS:

    panoimager_node --ros-args -r __ns:=/robot1 --params-file panoimager.yaml -r camera/pano/image_raw:=front/pano

The shipped config/panoimager.yaml (keyed ``/**``) with two values changed must be read; every topic,
service and the diagnostics name live under /robot1; the remapping holds; ``use_sim_time`` set at run
time (the parameter service, as ``ros2 param set`` does) is accepted and the node keeps running.
"""

from __future__ import annotations

import json
import os
import random
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

rclpy = pytest.importorskip("rclpy")

REPO = Path(__file__).resolve().parents[2]
DOMAIN = random.randint(100, 200)
WAIT_S = 40.0  # the node process starts on two shared cores
NS = "/robot1"


def wait(pred: Callable[[], bool], timeout: float = WAIT_S) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.05)
    return bool(pred())


@pytest.fixture(scope="module")
def node_proc(tmp_path_factory) -> Iterator[tuple[subprocess.Popen, Path]]:
    tmp = tmp_path_factory.mktemp("params")
    text = (REPO / "config" / "panoimager.yaml").read_text()
    assert "\n/**:\n" in text and "    num_panoramas: 4 " in text
    text = text.replace("    num_panoramas: 4 ", "    num_panoramas: 5 ")
    text = text.replace('    output_dir: "$ROS_HOME/panoimager"', '    output_dir: "$ROS_HOME/pano_out"')
    params = tmp / "panoimager.yaml"
    params.write_text(text)
    env = dict(os.environ, ROS_DOMAIN_ID=str(DOMAIN), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               ROS_HOME=str(tmp / "ros_home"), OMP_NUM_THREADS="1", PYTHONUNBUFFERED="1")
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), env.get("PYTHONPATH", "")])
    cmd = [sys.executable, "-m", "panoimager_ros.ros.node", "--ros-args", "-r", f"__ns:={NS}",
           "--params-file", str(params), "-r", "camera/pano/image_raw:=front/pano",
           "-p", "trigger_policy:=manual"]
    log_path = tmp / "node.log"
    with open(log_path, "w") as log:
        proc = subprocess.Popen(cmd, env=env, cwd=tmp, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    yield proc, log_path
    if proc.poll() is None:
        proc.kill()
        proc.wait(5)


@pytest.fixture(scope="module")
def probe(node_proc) -> Iterator[Any]:
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor

    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    ctx = Context()
    rclpy.init(context=ctx, domain_id=DOMAIN)
    node = rclpy.create_node("params_probe", context=ctx)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    yield node
    executor.shutdown()
    node.destroy_node()
    rclpy.try_shutdown(context=ctx)
    spinner.join(5)


def call(probe: Any, srv_type: Any, name: str, request: Any) -> Any:
    client = probe.create_client(srv_type, name)
    assert client.wait_for_service(timeout_sec=WAIT_S), f"{name} not up"
    done = threading.Event()
    future = client.call_async(request)
    future.add_done_callback(lambda _f: done.set())
    assert done.wait(10.0), f"no answer from {name}"
    return future.result()


def test_a_namespaced_node_reads_its_params_file_and_lives_in_its_namespace(node_proc, probe):
    from diagnostic_msgs.msg import DiagnosticArray
    from rcl_interfaces.srv import GetParameters
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import String

    proc, log_path = node_proc
    reply = call(probe, GetParameters, f"{NS}/panoimager/get_parameters",
                 GetParameters.Request(names=["num_panoramas", "output_dir", "image_topics"]))
    assert proc.poll() is None, log_path.read_text()
    num, out_dir, topics = reply.values
    assert num.integer_value == 5  # from the file, not the default 4
    assert out_dir.string_value == "$ROS_HOME/pano_out"
    assert list(topics.string_array_value) == ["camera/pano/image_raw"]
    ros_home = Path(os.path.dirname(str(log_path))) / "ros_home"
    assert (ros_home / "pano_out").is_dir(), log_path.read_text()  # expanded in the node, under $ROS_HOME

    def subscribers(topic: str) -> list[str]:
        return [f"{i.node_namespace}/{i.node_name}" for i in probe.get_subscriptions_info_by_topic(topic)]

    assert wait(lambda: subscribers(f"{NS}/front/pano") == [f"{NS}/panoimager"]), log_path.read_text()
    assert subscribers(f"{NS}/slam/status") == [f"{NS}/panoimager"]
    assert subscribers("/camera/pano/image_raw") == [] and subscribers(f"{NS}/camera/pano/image_raw") == []

    statuses: list[dict[str, Any]] = []
    diags: list[Any] = []
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    probe.create_subscription(String, f"{NS}/panoimager/status", lambda m: statuses.append(json.loads(m.data)), latched)
    probe.create_subscription(DiagnosticArray, "/diagnostics", diags.append, 10)
    assert wait(lambda: bool(statuses) and bool(diags)), log_path.read_text()
    assert statuses[-1]["buffer_capacity"] == 5
    [status] = diags[-1].status
    assert status.name == status.hardware_id == f"{NS}/panoimager"


def test_use_sim_time_set_at_run_time_keeps_the_node_alive(node_proc, probe):
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters
    from std_msgs.msg import String

    proc, log_path = node_proc
    for value in (True, False, True):
        param = Parameter(name="use_sim_time", value=ParameterValue(type=ParameterType.PARAMETER_BOOL, bool_value=value))
        reply = call(probe, SetParameters, f"{NS}/panoimager/set_parameters", SetParameters.Request(parameters=[param]))
        assert reply.results[0].successful, reply.results[0].reason
    bogus = Parameter(name="num_panoramas", value=ParameterValue(type=ParameterType.PARAMETER_INTEGER, integer_value=9))
    reply = call(probe, SetParameters, f"{NS}/panoimager/set_parameters", SetParameters.Request(parameters=[bogus]))
    assert not reply.results[0].successful  # read-only: refused, not fatal
    got: list[str] = []
    probe.create_subscription(String, f"{NS}/panoimager/status", lambda m: got.append(m.data), 10)
    assert wait(lambda: len(got) >= 3, 15.0), log_path.read_text()  # still publishing on its steady timer
    assert proc.poll() is None, log_path.read_text()
    assert "Traceback" not in log_path.read_text()
