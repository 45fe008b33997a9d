"""The panoimager ROS 2 node over real rclpy + Fast DDS, node and replayer in their own processes.

Two node processes start together at module setup (their start-up overlaps):

* ``auto`` (trigger_policy on_failure) is fed a generated bag by ``panoimager_ros.ros.replay_cli``
  (4 panoramas, SLAM status INITIALIZING -> LOST) and must publish a map;
* ``manual`` (trigger_policy manual, its own topics) is driven by this process: bad input,
  ~/reconstruct (refused with 2 frames, started with 4, then busy), ~/cancel, SIGINT mid-job.

The pipeline is shrunk with ``pipeline_overrides`` (64-row panoramas, 30 iterations) so a job
takes seconds; torch runs one thread per process (OMP_NUM_THREADS=1) so two processes on shared
cores do not stall each other. Every wait is bounded; a failure prints the node's log.
"""

from __future__ import annotations

import json
import os
import random
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from panoimager_ros.eval.node_stream import child_pids

rclpy = pytest.importorskip("rclpy")

REPO = Path(__file__).resolve().parents[2]
DOMAIN = random.randint(100, 200)  # one DDS domain for this module (subprocesses and this process)
PANO_H = 128  # rows of the generated panoramas (enough texture for the classical prior)
FAST_OVERRIDES = [
    "max_pano_height=128", "charts.size=64", "completion.num_targets=2", "completion.size=48",
    "splat.iterations=30", "splat.init_budget=3000", "splat.init_opacity=0.6",
    "output.render_height=16", "output.write_completed=false",
]
START_TIMEOUT_S = 40.0  # node process up and its services discovered
JOB_TIMEOUT_S = 90.0  # generous: a job takes ~10-20 s on two shared cores
# The one way the shrunk job may be degraded: its 30 iterations of training re-render the inputs
# under the self-check's PSNR threshold (measured: 18.7-19.1 dB < 25 dB on the 4 orbit panoramas),
# with all of their directions covered (100 %). Any other reason (coverage, the prior, the motion
# regime, the map frame) is a failure of the test.
EXPECTED_DEGRADED = re.compile(r"self-check: panorama \d+ re-renders at its pose at [\d.]+ dB \(threshold [\d.]+\) "
                               r"with (?P<covered>[\d.]+)% of its directions covered")
MANUAL_IMAGE_TOPIC = "/test_manual/pano"
MANUAL_STATUS_TOPIC = "/test_manual/slam_status"


def ros_env() -> dict[str, str]:
    env = dict(os.environ, ROS_DOMAIN_ID=str(DOMAIN), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               OMP_NUM_THREADS="1", PYTHONUNBUFFERED="1")
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), env.get("PYTHONPATH", "")])
    return env


# ------------------------------------------------------------------ processes


@dataclass
class NodeProcess:
    name: str  # node name (services are /<name>/reconstruct ...)
    output_dir: Path  # the node's output_dir
    log_path: Path  # stdout + stderr of the process
    proc: subprocess.Popen = field(repr=False)

    def log(self) -> str:
        return self.log_path.read_text(errors="replace") if self.log_path.exists() else ""

    def sigint(self, timeout: float) -> tuple[int | None, float]:
        """Ctrl-C (SIGINT to the process group: node and job child); (exit code or None, seconds to exit)."""
        t0 = time.monotonic()
        os.killpg(self.proc.pid, signal.SIGINT)
        try:
            rc = self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            rc = None
        return rc, time.monotonic() - t0

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(5)


def start_node(name: str, tmp: Path, params: dict[str, str]) -> NodeProcess:
    out_dir = tmp / f"{name}_out"
    base = {"preset": "fast", "prior": "classical", "completion": "warp_inpaint",
            "output_dir": str(out_dir), "render_height": "16",
            "pipeline_overrides": "[" + ",".join(f"'{o}'" for o in FAST_OVERRIDES) + "]"}
    base.update(params)
    cmd = [sys.executable, "-m", "panoimager_ros.ros.node", "--ros-args", "-r", f"__node:={name}"]
    for key, value in base.items():
        cmd += ["-p", f"{key}:={value}"]
    log_path = tmp / f"{name}.log"
    with open(log_path, "w") as log:
        proc = subprocess.Popen(cmd, env=ros_env(), cwd=REPO, stdout=log, stderr=subprocess.STDOUT,
                                start_new_session=True)  # its own process group, as in a terminal
    return NodeProcess(name, out_dir, log_path, proc)


# ------------------------------------------------------------------ this process's ROS side


class Probe:
    """A node in this process: status / map subscribers and Trigger clients of one node under test."""

    def __init__(self, ros_node: Any, target: str) -> None:
        from geometry_msgs.msg import PoseArray
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import PointCloud2
        from std_msgs.msg import String
        from std_srvs.srv import Trigger

        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.node = ros_node
        self.status: dict[str, Any] = {}
        self.states: list[str] = []  # every distinct state seen, in order
        self.cloud: Any = None
        self.poses: Any = None
        self._lock = threading.Lock()
        ros_node.create_subscription(String, f"/{target}/status", self._on_status, latched)
        ros_node.create_subscription(PointCloud2, f"/{target}/cloud", lambda m: setattr(self, "cloud", m), latched)
        ros_node.create_subscription(PoseArray, f"/{target}/poses", lambda m: setattr(self, "poses", m), latched)
        self.clients = {s: ros_node.create_client(Trigger, f"/{target}/{s}") for s in ("reconstruct", "cancel", "reset")}
        self._request = Trigger.Request

    def _on_status(self, msg: Any) -> None:
        with self._lock:
            self.status = json.loads(msg.data)
            if not self.states or self.states[-1] != self.status["state"]:
                self.states.append(self.status["state"])

    def wait_status(self, pred: Callable[[dict[str, Any]], bool], timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self._lock:
                if self.status and pred(self.status):
                    return True
            time.sleep(0.02)
        return False

    def wait_services(self, timeout: float) -> bool:
        return all(c.wait_for_service(timeout_sec=timeout) for c in self.clients.values())

    def call(self, service: str, timeout: float = 10.0) -> tuple[bool, str, float]:
        """(success, message, seconds from request to response)."""
        done = threading.Event()
        t0 = time.perf_counter()
        future = self.clients[service].call_async(self._request())
        future.add_done_callback(lambda _f: done.set())
        if not done.wait(timeout):
            raise AssertionError(f"no answer from ~/{service} within {timeout} s")
        dt = time.perf_counter() - t0
        resp = future.result()
        return resp.success, resp.message, dt


@pytest.fixture(scope="module")
def capture():
    from panoimager_ros.synthetic.scenes import make_capture
    from panoimager_ros.synthetic.trajectories import TrajectoryKind

    return make_capture(TrajectoryKind.ORBIT, num_panos=4, height=PANO_H)


@pytest.fixture(scope="module")
def nodes(tmp_path_factory):
    """Both node processes, started at once."""
    tmp = tmp_path_factory.mktemp("node")
    started = {
        "auto": start_node("pano_auto", tmp, {"trigger_policy": "on_failure", "cooldown_s": "0.0"}),
        "manual": start_node("pano_manual", tmp, {"trigger_policy": "manual", "slam_init_timeout": "0",  # an int
                                                  "image_topics": f"['{MANUAL_IMAGE_TOPIC}']",
                                                  "slam_status_topic": MANUAL_STATUS_TOPIC}),
        # sees the manual node's frames too; SIGKILLed during a job
        "kill": start_node("pano_kill", tmp, {"trigger_policy": "manual", "image_topics": f"['{MANUAL_IMAGE_TOPIC}']",
                                              "slam_status_topic": "/test_kill/slam_status"}),
    }
    yield started
    for n in started.values():
        n.kill()


@pytest.fixture(scope="module")
def ros(nodes):
    """rclpy in this process, on the module's domain (set in the environment before rclpy.init)."""
    from rclpy.context import Context
    from rclpy.executors import MultiThreadedExecutor

    old = {k: os.environ.get(k) for k in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE")}
    os.environ.update(ROS_DOMAIN_ID=str(DOMAIN), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    ctx = Context()
    rclpy.init(context=ctx, domain_id=DOMAIN)
    node = rclpy.create_node("panoimager_test_probe", context=ctx)
    executor = MultiThreadedExecutor(num_threads=2, context=ctx)
    executor.add_node(node)
    probes = {k: Probe(node, n.name) for k, n in nodes.items()}
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    yield node, probes
    executor.shutdown()
    node.destroy_node()
    rclpy.try_shutdown(context=ctx)
    spinner.join(5)
    for k, v in old.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v


def ready(node: NodeProcess, probe: Probe) -> None:
    assert node.proc.poll() is None, node.log()
    assert probe.wait_services(START_TIMEOUT_S), f"services of {node.name} not up:\n{node.log()}"
    assert probe.wait_status(lambda s: True, 10.0), node.log()


def check_outcome(state: str, report: dict[str, Any]) -> None:
    """A finished job is ``done`` with no warning, or ``degraded`` only for the expected reason (each of them)."""
    warnings = report["warnings"]
    if state == "done":
        assert not warnings, f"done, yet the report warns: {warnings}"
        return
    assert state.startswith("degraded:") and warnings, f"the job ended {state!r} (warnings {warnings})"
    assert warnings[0].startswith(state[len("degraded:"):].split("... (")[0]), "~/status names the first reason"
    for w in warnings:
        m = EXPECTED_DEGRADED.match(w)
        assert m and float(m["covered"]) >= 98.0, f"degraded for an unexpected reason: {w!r}"


def test_check_outcome_accepts_only_the_expected_degradation() -> None:
    low = ("self-check: panorama {} re-renders at its pose at 19.0 dB (threshold 25) with {}% of its directions "
           "covered (threshold 98%): the map does not reproduce this input")
    check_outcome("done", {"warnings": []})
    check_outcome("degraded:" + low.format(0, "100.0"), {"warnings": [low.format(0, "100.0"), low.format(3, "99.1")]})
    for state, warnings in (
            ("degraded:" + low.format(0, "100.0"), [low.format(0, "100.0"), low.format(1, "61.0")]),  # coverage
            ("degraded:prior: no matches between panoramas 0 and 1", ["prior: no matches between panoramas 0 and 1"]),
            ("degraded:weak parallax", ["weak parallax: the depth is mostly completed"])):
        with pytest.raises(AssertionError, match="unexpected reason"):
            check_outcome(state, {"warnings": warnings})
    with pytest.raises(AssertionError, match="done, yet the report warns"):
        check_outcome("done", {"warnings": [low.format(0, "100.0")]})
    with pytest.raises(AssertionError, match="the job ended 'failed:"):
        check_outcome("failed:RuntimeError: x", {"warnings": []})


def job_dirs(out_dir: Path) -> list[str]:
    return sorted(p.name for p in out_dir.iterdir()) if out_dir.exists() else []


# ------------------------------------------------------------------ the auto node: bag -> map


def test_bag_replay_triggers_on_slam_failure_and_publishes_map(nodes, ros, capture, tmp_path):
    from panoimager_ros.synthetic.writer import write_bag

    node, probe = nodes["auto"], ros[1]["auto"]
    ready(node, probe)
    from panoimager_ros.synthetic.writer import ImageFormat

    # CompressedImage on a topic named like a raw one: compressed=auto must go by the type, not the name
    bag = write_bag(capture, tmp_path / "bag", gt_pose_topic=None, status_sequence=("INITIALIZING", "LOST"),
                    image_format=ImageFormat.JPEG, image_topic="/camera/pano/image_raw")
    replay = subprocess.run(
        [sys.executable, "-m", "panoimager_ros.ros.replay_cli", str(bag), "--rate", "0", "--wait-for-subscribers", "15",
         "--topics", "/camera/pano/image_raw", "/slam/status"],
        env=ros_env(), cwd=REPO, capture_output=True, text=True, timeout=60)
    assert replay.returncode == 0, replay.stdout + replay.stderr
    assert "done: 6 messages published" in replay.stdout
    assert probe.wait_status(lambda s: s["state"] == "done" or s["state"].startswith("degraded:"), JOB_TIMEOUT_S), \
        f"states {probe.states}\n{node.log()}"
    assert "subscribed to camera/pano/image_raw as CompressedImage" in node.log()  # relative, resolved in /
    assert any(s.startswith("running") for s in probe.states)
    assert probe.status["last_job_id"] == 1 and probe.status["slam_failed"]
    deadline = time.monotonic() + 5.0
    while (probe.cloud is None or probe.poses is None) and time.monotonic() < deadline:
        time.sleep(0.02)
    assert probe.cloud is not None and probe.poses is not None, node.log()
    assert probe.cloud.width * probe.cloud.height > 1000
    assert probe.cloud.header.frame_id == "panoimager_map"
    assert len(probe.poses.poses) == 4
    assert job_dirs(node.output_dir) == ["job_1"]
    assert (node.output_dir / "job_1" / "cloud.ply").exists()
    check_outcome(probe.status["state"], json.loads((node.output_dir / "job_1" / "report.json").read_text()))
    rc, dt = node.sigint(timeout=15.0)
    print(f"auto node: SIGINT (idle) -> exit {rc} in {dt:.2f} s")
    assert rc == 0, node.log()
    assert dt < 10.0
    assert "Traceback" not in node.log()


# ------------------------------------------------------------------ the manual node: services


def publish_images(ros_node: Any, images: list[np.ndarray], encoding: str = "rgb8", t0: float = 1.0) -> None:
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import Image

    from msg_adapters.image import numpy_to_image

    pub = getattr(ros_node, "_test_pub", None)
    if pub is None:
        pub = ros_node.create_publisher(Image, MANUAL_IMAGE_TOPIC, QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
        ros_node._test_pub = pub
        deadline = time.monotonic() + 15.0
        while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
            time.sleep(0.02)
        assert pub.get_subscription_count() > 0, "the manual node never subscribed to its image topic"
    for i, img in enumerate(images):
        msg = numpy_to_image(img, "rgb8", t0 + i, "pano_optical")
        msg.encoding = encoding
        pub.publish(msg)


def test_bad_input_leaves_node_alive_and_answering(nodes, ros, capture):
    node, (ros_node, probes) = nodes["manual"], ros
    probe = probes["manual"]
    ready(node, probe)
    good = capture.panoramas[0].image
    publish_images(ros_node, [good], encoding="yuv422", t0=0.1)  # unsupported encoding (size fits rgb8)
    publish_images(ros_node, [np.ascontiguousarray(good[:, :PANO_H])], t0=0.2)  # 1:1, not ERP
    assert probe.wait_status(lambda s: s["rejected"] >= 2, 10.0), f"{probe.status}\n{node.log()}"
    assert probe.status["rejected"] == 2
    assert probe.status["buffer_size"] == 0 and probe.status["last_error"]
    assert node.proc.poll() is None, node.log()
    ok, msg, _ = probe.call("reset")
    assert ok and msg == "cleared 0 buffered panoramas"


def test_reconstruct_refuses_starts_then_busy_and_cancel(nodes, ros, capture):
    node, (ros_node, probes) = nodes["manual"], ros
    probe = probes["manual"]
    ready(node, probe)
    images = [p.image for p in capture.panoramas]
    publish_images(ros_node, images[:2], t0=10.0)
    assert probe.wait_status(lambda s: s["buffer_size"] == 2, 10.0), f"{probe.status}\n{node.log()}"
    ok, msg, dt_refuse = probe.call("reconstruct")
    assert (ok, msg) == (False, "only 2 panoramas buffered, need 3")
    publish_images(ros_node, images[2:], t0=12.0)
    assert probe.wait_status(lambda s: s["buffer_size"] == 4, 10.0), f"{probe.status}\n{node.log()}"
    ok, msg, dt_start = probe.call("reconstruct")
    assert (ok, msg) == (True, "job 1 started")
    ok2, msg2, dt_busy = probe.call("reconstruct")
    assert not ok2 and msg2.startswith("busy"), msg2
    assert probe.wait_status(lambda s: s["state"].startswith("running"), 10.0)
    ok3, msg3, dt_cancel = probe.call("cancel")
    print(f"service latency: refuse {dt_refuse * 1e3:.1f} ms, start {dt_start * 1e3:.1f} ms, "
          f"busy (job running) {dt_busy * 1e3:.1f} ms, cancel {dt_cancel * 1e3:.1f} ms")
    # No wall-time bound (a loaded host stalls a call for seconds; each call has 10 s to answer): the
    # order says the node answers while the job runs: busy came before the job ended, and the cancel
    # found it still running (it ends cancelled, not done).
    assert ok3 and "job 1" in msg3
    assert probe.wait_status(lambda s: s["state"] == "cancelled", JOB_TIMEOUT_S), \
        f"states {probe.states}\n{node.log()}"
    assert job_dirs(node.output_dir) == []  # neither job_1 nor job_1.partial
    assert node.proc.poll() is None


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().split(") ", 1)[1][0] not in "ZX"
    except (OSError, IndexError):
        return False


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_sigkilled_node_takes_its_job_child_along(nodes, ros):
    node, probe = nodes["kill"], ros[1]["kill"]
    ready(node, probe)
    assert probe.wait_status(lambda s: s["buffer_size"] >= 3, 20.0), f"{probe.status}\n{node.log()}"
    ok, msg, _ = probe.call("reconstruct")
    assert ok, msg
    assert probe.wait_status(lambda s: s["state"].startswith("running:prior"), 30.0), f"{probe.states}\n{node.log()}"
    children = child_pids(node.proc.pid)
    assert children, "no job child"
    node.proc.kill()
    node.proc.wait(5)
    deadline = time.monotonic() + 5.0
    while any(_alive(c) for c in children) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not any(_alive(c) for c in children), "the job child outlived the SIGKILLed node"
    time.sleep(2.0)
    assert not (node.output_dir / "job_1").exists()


def test_sigint_during_a_job_exits_cleanly(nodes, ros):
    node, probe = nodes["manual"], ros[1]["manual"]
    ready(node, probe)
    ok, msg, _ = probe.call("reconstruct")  # the 4 frames of the previous test are still buffered
    assert ok, msg
    assert probe.wait_status(lambda s: s["state"].startswith("running"), 10.0)
    rc, dt = node.sigint(timeout=30.0)
    print(f"manual node: Ctrl-C (process group, job running) -> exit {rc} in {dt:.2f} s")
    assert rc == 0, node.log()
    assert dt < 20.0
    assert not any(name.endswith(".partial") for name in job_dirs(node.output_dir))
    assert "Traceback" not in node.log() and "KeyboardInterrupt" not in node.log()
    assert "job 2 cancelled" in node.log(), node.log()


def test_bad_parameter_exits_with_a_message(tmp_path):
    cmd = [sys.executable, "-m", "panoimager_ros.ros.node", "--ros-args", "-r", "__node:=pano_bad",
           "-p", "num_panoramas:=9", "-p", f"output_dir:={tmp_path}"]
    done = subprocess.run(cmd, env=ros_env(), cwd=REPO, capture_output=True, text=True, timeout=60)
    assert done.returncode == 2
    assert "num_panoramas" in done.stderr and "3-6" in done.stderr
    assert "Traceback" not in done.stderr


def test_startup_objects_are_frozen_out_of_the_gc() -> None:
    """A full GC holds the GIL; with start-up objects frozen it walks only what came after (BENCHMARKS §5.1)."""
    import gc

    pytest.importorskip("rclpy")
    from panoimager_ros.ros.node import freeze_startup_objects

    gc.unfreeze()
    alive = len(gc.get_objects())
    try:
        freeze_startup_objects()
        assert gc.get_freeze_count() >= alive * 0.9  # (nearly) everything alive is frozen
        assert len(gc.get_objects()) < alive * 0.1  # and no longer tracked by collections
    finally:
        gc.unfreeze()


def test_a_shutdown_racing_the_wait_set_is_a_clean_exit(monkeypatch) -> None:
    """Ctrl-C shuts the context down from rclpy's handler; an RCLError from the executor after that
    is the shutdown (exit 0), while the same error on a live context still propagates."""
    pytest.importorskip("rclpy")
    from panoimager_ros.ros import node as N

    class Executor:
        def spin(self) -> None:
            raise N.RCLError("failed to initialize wait set: the given context is not valid")

    monkeypatch.setattr(N.rclpy, "ok", lambda: False)
    N.spin_until_shutdown(Executor())  # type: ignore[arg-type]  # returns: the context is down
    monkeypatch.setattr(N.rclpy, "ok", lambda: True)
    with pytest.raises(N.RCLError, match="^failed to initialize wait set"):
        N.spin_until_shutdown(Executor())  # type: ignore[arg-type]
