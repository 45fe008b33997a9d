"""The node with the robot's odometry, over real rclpy + Fast DDS: a metric z-up map, true stamps, map -> odom on /tf.

One node process (trigger_policy manual, ``odom_topic`` set) gets, from this process, a 20 Hz
``nav_msgs/Odometry`` made from the capture's ground truth and 4 panoramas with the capture's
stamps; ~/reconstruct runs one shrunk job (as test_node.py's). Then:

* ``~/status`` says the scale came from the odometry and how well the trajectories agreed;
* ``~/path`` has one pose per keyframe, each with its image's stamp; the cloud carries the last
  keyframe's stamp and the render the camera frame;
* ``/tf`` carries ``panoimager_map -> odom``, equal to the job's report.json (needs tf2_msgs, built
  into the venv by tools/build_ros_interfaces.py; skipped without it).
"""

from __future__ import annotations

import json
import os
import random
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")

REPO = Path(__file__).resolve().parents[2]
DOMAIN = random.randint(100, 200)
PANO_H = 128  # as test_node.py: enough texture for the classical prior, a job of seconds
FAST_OVERRIDES = [
    "max_pano_height=128", "charts.size=64", "completion.num_targets=2", "completion.size=48",
    "splat.iterations=30", "splat.init_budget=3000", "splat.init_opacity=0.6",
    "output.render_height=16", "output.write_completed=false",
]
NAME = "pano_odom"
IMAGE_TOPIC = "/test_odom/pano"
ODOM_TOPIC = "/test_odom/odom"
JOB_TIMEOUT_S = 180.0  # a shrunk job takes ~10-20 s on two idle cores, minutes on loaded ones


@dataclass
class NodeProcess:
    output_dir: Path
    log_path: Path
    proc: subprocess.Popen

    def log(self) -> str:
        return self.log_path.read_text(errors="replace") if self.log_path.exists() else ""


def start_node(tmp: Path, params: dict[str, str]) -> NodeProcess:
    out_dir = tmp / "out"
    base = {"preset": "fast", "prior": "classical", "completion": "warp_inpaint", "output_dir": str(out_dir),
            "render_height": "16", "pipeline_overrides": "[" + ",".join(f"'{o}'" for o in FAST_OVERRIDES) + "]",
            **params}
    cmd = [sys.executable, "-m", "panoimager_ros.ros.node", "--ros-args", "-r", f"__node:={NAME}"]
    for key, value in base.items():
        cmd += ["-p", f"{key}:={value}"]
    env = dict(os.environ, ROS_DOMAIN_ID=str(DOMAIN), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               OMP_NUM_THREADS="1", PYTHONUNBUFFERED="1")
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), env.get("PYTHONPATH", "")])
    log_path = tmp / "node.log"
    with open(log_path, "w") as log:
        proc = subprocess.Popen(cmd, env=env, cwd=REPO, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    return NodeProcess(out_dir, log_path, proc)


class Listener:
    """Latched map outputs and ~/status of the node under test, and everything on /tf."""

    def __init__(self, node: Any) -> None:
        from nav_msgs.msg import Path
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import Image, PointCloud2
        from std_msgs.msg import String

        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.got: dict[str, Any] = {}
        self.tf: list[Any] = []
        self.status: dict[str, Any] = {}
        self._lock = threading.Lock()
        for topic, cls in (("path", Path), ("cloud", PointCloud2), ("rendered/image", Image)):
            node.create_subscription(cls, f"/{NAME}/{topic}", lambda m, k=topic: self.got.__setitem__(k, m), latched)
        node.create_subscription(String, f"/{NAME}/status", self._on_status, latched)
        try:
            from tf2_msgs.msg import TFMessage
        except ImportError:
            return
        node.create_subscription(TFMessage, "/tf", self._on_tf, QoSProfile(depth=100))

    def _on_status(self, msg: Any) -> None:
        with self._lock:
            self.status = json.loads(msg.data)

    def _on_tf(self, msg: Any) -> None:
        with self._lock:
            self.tf.extend(msg.transforms)

    def wait(self, pred: Any, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self._lock:
                if pred(self):
                    return True
            time.sleep(0.05)
        return False


@pytest.fixture(scope="module")
def job(tmp_path_factory):
    """(node process, listener, capture stamps) once the node's job with odometry has finished."""
    from rclpy.context import Context
    from rclpy.executors import MultiThreadedExecutor

    tmp = tmp_path_factory.mktemp("odom")
    proc = start_node(tmp, {"trigger_policy": "manual", "slam_init_timeout": "0.0",
                                  "image_topics": f"['{IMAGE_TOPIC}']", "slam_status_topic": "/test_odom/slam",
                                  "odom_topic": ODOM_TOPIC})
    old = {k: os.environ.get(k) for k in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE")}
    os.environ.update(ROS_DOMAIN_ID=str(DOMAIN), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")  # as the node's
    ctx = Context()
    rclpy.init(context=ctx, domain_id=DOMAIN)
    node = rclpy.create_node("panoimager_odom_probe", context=ctx)
    executor = MultiThreadedExecutor(num_threads=2, context=ctx)
    executor.add_node(node)
    listener = Listener(node)
    threading.Thread(target=executor.spin, daemon=True).start()
    try:
        stamps = _feed(node, listener, proc)
        yield proc, listener, stamps
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
        if proc.proc.poll() is None:
            proc.proc.kill()
            proc.proc.wait(5)
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _wait_subscribed(pub: Any, proc: Any) -> None:
    deadline = time.monotonic() + 40.0
    while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
        assert proc.proc.poll() is None, proc.log()
        time.sleep(0.05)
    assert pub.get_subscription_count() > 0, f"the node never subscribed to {pub.topic_name}:\n{proc.log()}"


def _feed(node: Any, listener: Listener, proc: Any) -> list[float]:
    """Odometry, then the panoramas, then ~/reconstruct; returns the image stamps once the job ended."""
    from nav_msgs.msg import Odometry
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import Image
    from std_srvs.srv import Trigger

    from msg_adapters.image import numpy_to_image
    from msg_adapters.poses import seconds_to_stamp
    from panoimager_ros.synthetic.odometry import odometry_from_gt
    from panoimager_ros.synthetic.scenes import make_capture
    from panoimager_ros.synthetic.trajectories import TrajectoryKind

    cap = make_capture(TrajectoryKind.ORBIT, num_panos=4, height=PANO_H)
    stamps = [p.stamp for p in cap.panoramas]
    track = odometry_from_gt([p.world_from_cam_gt for p in cap.panoramas], stamps)
    reliable = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    odom_pub, image_pub = node.create_publisher(Odometry, ODOM_TOPIC, reliable), node.create_publisher(
        Image, IMAGE_TOPIC, reliable)
    _wait_subscribed(odom_pub, proc)
    # The node's subscription is best effort: a node busy for a moment loses samples (CI once kept 32 of 40
    # at 5 ms pacing). The track goes out twice, paced; the buffer drops the duplicates, so a sample lost
    # in one pass arrives in the other.
    for _ in range(2):
        for s, p, q in zip(track.stamps, track.positions, track.quats_wxyz):
            msg = Odometry(child_frame_id="base_link")
            msg.header.frame_id, msg.header.stamp = "odom", seconds_to_stamp(float(s))
            pose = msg.pose.pose
            pose.position.x, pose.position.y, pose.position.z = (float(v) for v in p)
            pose.orientation.w, pose.orientation.x, pose.orientation.y, pose.orientation.z = (float(v) for v in q)
            odom_pub.publish(msg)
            time.sleep(0.01)
    assert listener.wait(lambda s: s.status.get("odometry", {}).get("samples", 0) >= len(track) - 2, 20.0), \
        f"odometry not received: {listener.status}\n{proc.log()}"
    _wait_subscribed(image_pub, proc)
    for pano in cap.panoramas:
        image_pub.publish(numpy_to_image((pano.image * 255).astype(np.uint8), "rgb8", pano.stamp, "pano_optical"))
    assert listener.wait(lambda s: s.status.get("buffer_size") == 4, 30.0), f"{listener.status}\n{proc.log()}"
    client = node.create_client(Trigger, f"/{NAME}/reconstruct")
    assert client.wait_for_service(timeout_sec=20.0), proc.log()
    client.call_async(Trigger.Request())
    ended = lambda s: s.status.get("last_job_id") == 1 and s.status["state"].startswith(("done", "degraded"))  # noqa: E731
    assert listener.wait(ended, JOB_TIMEOUT_S), f"{listener.status}\n{proc.log()}"
    return stamps


def test_the_map_is_metric_from_odometry_and_truly_stamped(job) -> None:
    from msg_adapters.poses import stamp_to_seconds

    proc, listener, stamps = job
    frames = listener.status["frames"]
    assert frames["scale_source"] == "odometry" and frames["up_source"] == "odometry", listener.status
    assert frames["odometry"]["source"] == ODOM_TOPIC and frames["odometry"]["relative"] >= 0
    assert "agrees" in frames["odometry"] and frames["scale"] > 0
    assert listener.wait(lambda s: len(s.got) == 3, 10.0), listener.got.keys()
    path = listener.got["path"]
    assert path.header.frame_id == "panoimager_map"
    assert [stamp_to_seconds(p.header.stamp) for p in path.poses] == pytest.approx(stamps, abs=1e-6)
    for p in path.poses:  # REP-103 body frames of level cameras: z stays up
        q = p.pose.orientation
        assert abs(1 - 2 * (q.x * q.x + q.y * q.y)) > np.cos(np.radians(10)), q
    assert stamp_to_seconds(listener.got["cloud"].header.stamp) == pytest.approx(max(stamps), abs=1e-6)
    assert listener.got["rendered/image"].header.frame_id == "panoimager_camera"
    assert "Traceback" not in proc.log()


def test_map_to_odom_is_broadcast_on_tf(job) -> None:
    pytest.importorskip("tf2_msgs.msg", reason="tf2_msgs is not built (tools/build_ros_interfaces.py)")
    from msg_adapters.poses import transform_msg_to_matrix

    proc, listener, _ = job
    odom = lambda s: [t for t in s.tf if t.child_frame_id == "odom"]  # noqa: E731
    assert listener.wait(lambda s: len(odom(s)) >= 2, 10.0), f"{listener.tf}\n{proc.log()}"  # re-sent at each tick
    ts = odom(listener)[-1]
    assert ts.header.frame_id == "panoimager_map"
    report = json.loads((proc.output_dir / "job_1" / "report.json").read_text())
    np.testing.assert_allclose(transform_msg_to_matrix(ts), np.array(report["frames"]["map_from_odom"]), atol=1e-6)
    cams = [t for t in listener.tf if t.child_frame_id == "panoimager_camera"]
    assert cams and cams[0].header.frame_id == "panoimager_map"
    assert listener.status["tf"] in ("tf2_ros", "tf2_msgs")
