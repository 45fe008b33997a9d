"""Service latency of ~/reconstruct while a job runs (node in a subprocess, real DDS).

    .venv/bin/python tools/measure_node_latency.py

Reuses the process helpers of test/test_node.py; the job runs 400 splat iterations so that
40 calls 0.2 s apart all land while it is busy.
"""
import statistics, sys, tempfile, time
from pathlib import Path
REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO)); sys.path.insert(0, str(REPO / "test"))
import test_node as tn
tn.FAST_OVERRIDES = [o for o in tn.FAST_OVERRIDES if not o.startswith("splat.iterations")] + ["splat.iterations=400"]
import rclpy, os, threading
from rclpy.context import Context
from rclpy.executors import MultiThreadedExecutor
from panoimager_ros.bench.scenes import make_capture
from panoimager_ros.bench.trajectories import TrajectoryKind
tmp = Path(tempfile.mkdtemp())
node = tn.start_node("pano_lat", tmp, {"trigger_policy": "manual", "slam_init_timeout": "0",
                                       "image_topics": f"['{tn.MANUAL_IMAGE_TOPIC}']"})
os.environ.update(ROS_DOMAIN_ID=str(tn.DOMAIN), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
ctx = Context(); rclpy.init(context=ctx, domain_id=tn.DOMAIN)
rn = rclpy.create_node("lat_probe", context=ctx)
ex = MultiThreadedExecutor(num_threads=2, context=ctx); ex.add_node(rn)
probe = tn.Probe(rn, "pano_lat")
threading.Thread(target=ex.spin, daemon=True).start()
try:
    tn.ready(node, probe)
    cap = make_capture(TrajectoryKind.ORBIT, 4, 64)
    tn.publish_images(rn, [p.image for p in cap.panoramas])
    assert probe.wait_status(lambda s: s["buffer_size"] == 4, 10)
    idle = [probe.call("reset")[2] for _ in range(0)]
    print("start:", probe.call("reconstruct"))
    lat, stages = [], []
    for _ in range(40):
        ok, msg, dt = probe.call("reconstruct")
        if ok or not msg.startswith("busy"):
            break
        lat.append(dt); stages.append(probe.status["state"].split(":")[1] if ":" in probe.status["state"] else probe.status["state"])
        time.sleep(0.2)
    ms = sorted(x * 1e3 for x in lat)
    print(f"busy calls while running: n={len(ms)} min {ms[0]:.1f} ms median {statistics.median(ms):.1f} ms "
          f"max {ms[-1]:.1f} ms; stages seen {sorted(set(stages))}")
    for st in sorted(set(stages)):
        xs = sorted(l * 1e3 for l, s2 in zip(lat, stages) if s2 == st)
        print(f"  {st}: n={len(xs)} median {statistics.median(xs):.1f} max {xs[-1]:.1f} ms")
    print("over 100 ms:", sum(x > 0.1 for x in lat), "of", len(lat))
    print("cancel:", probe.call("cancel"))
finally:
    ex.shutdown(); rn.destroy_node(); rclpy.try_shutdown(context=ctx)
    print("sigint:", node.sigint(20))
