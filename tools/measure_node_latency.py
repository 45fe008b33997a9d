"""Service latency of ~/reconstruct while a job runs (node in a subprocess, real DDS).

    .venv/bin/python tools/measure_node_latency.py

Uses the node launcher and probe of panoimager_ros/eval/node_stream.py (no test internals). The
job runs 400 splat iterations on four 64-row panoramas, so that 40 calls 0.2 s apart all land
while it is busy.
"""

from __future__ import annotations

import os
import random
import statistics
import tempfile
import time
from pathlib import Path

from panoimager_ros.eval.node_stream import REPO, TOPIC, Probe, StreamConfig, start_node

FAST_OVERRIDES = ["max_pano_height=128", "charts.size=64", "completion.num_targets=2", "completion.size=48",
                  "splat.iterations=400", "splat.init_budget=3000", "splat.init_opacity=0.6",
                  "output.render_height=16", "output.write_completed=false"]


def _publish_four(probe: Probe) -> None:
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import Image

    from msg_adapters.image import numpy_to_image
    from panoimager_ros.synthetic.scenes import make_capture
    from panoimager_ros.synthetic.trajectories import TrajectoryKind

    pub = probe.node.create_publisher(Image, TOPIC, QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
    deadline = time.monotonic() + 15.0
    while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
        time.sleep(0.02)
    for i, pano in enumerate(make_capture(TrajectoryKind.ORBIT, 4, 64).panoramas):
        pub.publish(numpy_to_image(pano.image, "rgb8", 1.0 + i, "pano"))
        time.sleep(0.05)


def _buffered(probe: Probe, n: int, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if probe.statuses and probe.statuses[-1][1].get("buffer_size") == n:
            return True
        time.sleep(0.05)
    return False


def _state(probe: Probe) -> str:
    state = str(probe.statuses[-1][1]["state"]) if probe.statuses else "?"
    return state.split(":")[1] if ":" in state else state


def main() -> int:
    """Measure ~/reconstruct's latency while a job runs and print it."""
    overrides = "[" + ",".join(f"'{o}'" for o in FAST_OVERRIDES) + "]"
    cfg = StreamConfig(domain=random.randint(100, 200), node_params=[
        "preset:=fast", "prior:=classical", "completion:=warp_inpaint", "render_height:=16",
        "slam_init_timeout:=0", f"pipeline_overrides:={overrides}"])
    env = dict(os.environ, ROS_DOMAIN_ID=str(cfg.domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               OMP_NUM_THREADS="1", PYTHONUNBUFFERED="1",
               PYTHONPATH=os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]))
    os.environ.update(ROS_DOMAIN_ID=env["ROS_DOMAIN_ID"], ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    tmp = Path(tempfile.mkdtemp(prefix="node_latency_"))
    node = start_node(cfg, tmp / "out", env, tmp / "node.log")
    probe = Probe(cfg)
    try:
        if not all(c.wait_for_service(timeout_sec=60) for c in probe.clients.values()):
            raise RuntimeError(f"node services not up:\n{(tmp / 'node.log').read_text()}")
        _publish_four(probe)
        if not _buffered(probe, 4, 10.0):
            raise RuntimeError(f"the node did not buffer 4 panoramas:\n{(tmp / 'node.log').read_text()}")
        print("start:", probe.call("reconstruct"))
        lat, stages = [], []
        for _ in range(40):
            ok, msg, dt = probe.call("reconstruct")
            if ok or not msg.startswith("busy"):
                break
            lat.append(dt)
            stages.append(_state(probe))
            time.sleep(0.2)
        ms = sorted(x * 1e3 for x in lat)
        print(f"busy calls while running: n={len(ms)} min {ms[0]:.1f} ms median {statistics.median(ms):.1f} ms "
              f"max {ms[-1]:.1f} ms; stages seen {sorted(set(stages))}")
        for st in sorted(set(stages)):
            xs = sorted(x * 1e3 for x, s in zip(lat, stages) if s == st)
            print(f"  {st}: n={len(xs)} median {statistics.median(xs):.1f} max {xs[-1]:.1f} ms")
        print("over 100 ms:", sum(x > 0.1 for x in lat), "of", len(lat))
        print("cancel:", probe.call("cancel"))
    finally:
        probe.close()
        node.send_signal(2)
        node.wait(30)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
