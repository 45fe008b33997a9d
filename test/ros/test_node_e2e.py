"""End to end over real Fast DDS: a 1024x512 rgb8 bag replayed onto the node on its defaults.

The node gets only ``image_topics`` and the SLAM-status parameters (and ``output_dir``, to
write into the test's folder); every other parameter is the default: ``qos_image: auto``,
``compressed: auto``, preset ``fast``. The replayer publishes the bag (4 panoramas of 1.5 MB,
SLAM status INITIALIZING then LOST) at recorded speed; the node must take in all 4 frames,
trigger on the failure, and publish a map of all 4 panoramas.

This module runs one full default job (about a minute on two idle cores). The frames are
checked as soon as the job starts. A job still running after ``JOB_TIMEOUT_S``
(``PANOIMAGER_E2E_JOB_TIMEOUT_S``) fails the test with the stage it reached and the load: a map
that never came is not a pass. On its defaults this capture passes its self-check with no
warning (``done``); a ``degraded`` job passes only for a reason in ``EXPECTED_DEGRADED``.
"""

from __future__ import annotations

import json
import os
import random
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import pytest

rclpy = pytest.importorskip("rclpy")

REPO = Path(__file__).resolve().parents[2]
DOMAIN = random.randint(100, 200)
IMAGE_TOPIC = "/e2e_camera/pano/image_raw"
STATUS_TOPIC = "/e2e_slam/state"
# a default job takes ~1 min at load 2 and ~3 min at load 14 (shared cores); a job still
# running at the timeout fails (raise PANOIMAGER_E2E_JOB_TIMEOUT_S on a slower host)
JOB_TIMEOUT_S = float(os.environ.get("PANOIMAGER_E2E_JOB_TIMEOUT_S", "600"))
# the reasons (prefixes) this job may be degraded for: none. Measured: the 4 panoramas of the
# synthetic orbit re-render at 29.4-29.9 dB in the self-check, with no warning and no degraded reason
EXPECTED_DEGRADED: tuple[str, ...] = ()


def check_outcome(state: str) -> None:
    """A finished job's ``~/status`` state must be ``done``, or ``degraded:<reason>`` for an expected reason."""
    if state.startswith("degraded:"):
        reason = state.split(":", 1)[1]
        assert EXPECTED_DEGRADED and reason.startswith(EXPECTED_DEGRADED), f"degraded for an unexpected reason: {reason!r}"
    else:
        assert state == "done", f"the job ended {state!r}, not done"


def _env() -> dict[str, str]:
    env = dict(os.environ, ROS_DOMAIN_ID=str(DOMAIN), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", PYTHONUNBUFFERED="1")
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), env.get("PYTHONPATH", "")])
    return env


def test_default_node_maps_all_four_1024x512_panoramas(tmp_path):
    from geometry_msgs.msg import PoseArray
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import String

    from panoimager_ros.synthetic.scenes import make_capture
    from panoimager_ros.synthetic.trajectories import TrajectoryKind
    from panoimager_ros.synthetic.writer import write_bag

    out_dir = tmp_path / "out"
    cmd = [sys.executable, "-m", "panoimager_ros.ros.node", "--ros-args",
           "-p", f"image_topics:=['{IMAGE_TOPIC}']", "-p", f"slam_status_topic:={STATUS_TOPIC}",
           "-p", "slam_status_type:=string", "-p", f"output_dir:={out_dir}"]
    log_path = tmp_path / "node.log"
    with open(log_path, "w") as log:
        node = subprocess.Popen(cmd, env=_env(), cwd=REPO, stdout=log, stderr=subprocess.STDOUT)
    ctx = Context()
    rclpy.init(context=ctx, domain_id=DOMAIN)
    probe = rclpy.create_node("e2e_probe", context=ctx)
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    seen: dict[str, Any] = {"status": {}, "states": []}

    def on_status(msg: Any) -> None:
        seen["status"] = json.loads(msg.data)
        if not seen["states"] or seen["states"][-1] != seen["status"]["state"]:
            seen["states"].append(seen["status"]["state"])

    probe.create_subscription(String, "/panoimager/status", on_status, latched)
    probe.create_subscription(PoseArray, "/panoimager/poses", lambda m: seen.__setitem__("poses", m), latched)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(probe)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    try:
        capture = make_capture(TrajectoryKind.ORBIT, num_panos=4, height=512)
        bag = write_bag(capture, tmp_path / "bag", gt_pose_topic=None, image_topic=IMAGE_TOPIC,
                        status_topic=STATUS_TOPIC, status_sequence=("INITIALIZING", "LOST"))
        replay = subprocess.run([sys.executable, "-m", "panoimager_ros.ros.replay_cli", str(bag), "--wait-for-subscribers", "30"],
                                env=_env(), cwd=REPO, capture_output=True, text=True, timeout=120)
        assert replay.returncode == 0, replay.stdout + replay.stderr
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not str(seen["status"].get("state", "")).startswith("running"):
            time.sleep(0.1)
        status = seen["status"]
        assert status.get("state", "").startswith("running"), f"{seen['states']}\n{log_path.read_text()}"
        assert status["received"] == 4 and status["dropped"] == 0 and status["rejected"] == 0, status
        # auto matched the replayer, for the images and for the SLAM status
        assert status["subscriptions"] == {IMAGE_TOPIC: "Image, reliable, volatile", STATUS_TOPIC: "reliable, volatile"}
        assert "job 1 started with 4 panoramas" in log_path.read_text()
        deadline = time.monotonic() + JOB_TIMEOUT_S
        while time.monotonic() < deadline and not str(seen["status"].get("state", "")).startswith(("done", "degraded")):
            assert node.poll() is None and not str(seen["status"].get("state", "")).startswith("failed"), \
                f"{seen['states']}\n{log_path.read_text()}"
            time.sleep(0.2)
        status = seen["status"]
        assert status["state"].startswith(("done", "degraded")), \
            (f"the default job is still {status['state']} after {JOB_TIMEOUT_S:.0f} s "
             f"(load {Path('/proc/loadavg').read_text().split()[0]}; PANOIMAGER_E2E_JOB_TIMEOUT_S raises the limit)\n"
             f"{log_path.read_text()}")
        deadline = time.monotonic() + 10
        while "poses" not in seen and time.monotonic() < deadline:
            time.sleep(0.05)
        assert len(seen["poses"].poses) == 4
        assert (out_dir / "job_1" / "cloud.ply").stat().st_size > 0
        report = json.loads((out_dir / "job_1" / "report.json").read_text())
        check_outcome(status["state"])
        assert report["selfcheck"]["passed"] or any(p.startswith("self-check") for p in EXPECTED_DEGRADED), report["selfcheck"]
        assert report["counts"]["panoramas"] == 4
        assert report["stamps"] == [p.stamp for p in capture.panoramas]  # all four, full stamps kept
    finally:
        executor.shutdown()
        rclpy.try_shutdown(context=ctx)
        spinner.join(5)
        node.send_signal(2)
        try:
            node.wait(30)
        except subprocess.TimeoutExpired:
            node.kill()
