"""Stream panoramas into the node over real DDS and measure what reaches it (BENCHMARKS.md §5.1).

    .venv/bin/python -m panoimager_ros.eval.node_stream --width 1920 --codec raw --rate 10 --duration 30
    .venv/bin/python -m panoimager_ros.eval.node_stream --matrix --duration 30   # the 8 combinations

The node runs in its own process (``python -m panoimager_ros.ros.node``) on its default parameters
except ``image_topics``, ``output_dir`` and ``trigger_policy: manual`` (so the job starts at a
known time). A camera process publishes a rotating ERP panorama (reliable, volatile, depth 10,
as image_transport does) at a fixed rate; this process calls ``~/reconstruct`` ``--job-after``
seconds in, and probes a service every 0.25 s (``~/cancel`` before the job, ``~/reconstruct``
(busy) during it), so the latency is the node's, not a busy publisher's.

Reported per run: frames published, frames the node decoded for keyframe selection
(``received`` in ``~/status``) and their rate before the job against the rate it needs
(the publishing rate, capped by ``max_frame_rate``), the frames thinned above that rate, the drops by
reason (DDS sequence gaps / sample-lost, full decoding queue, during the job), the frames lost and not
counted anywhere, the node's peak RSS (and the job child's), service latency (max, median, calls over 100 ms) before and
during the job, the largest gap between ``~/status`` messages (published at 2 Hz), and the
``uptime`` load.
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from panoimager_ros.eval.node_stream_graph import GraphWatch, pick_domain

REPO = Path(__file__).resolve().parents[2]
TOPIC = "/bench/pano"  # the image topic of a run without a run id (run ids give each run its own names)
NODE = "pano_bench"  # the node's name, likewise
AUTO_DOMAIN = -1  # --domain default: a DDS domain no other participant on this host uses (pick_domain)


@dataclass
class StreamConfig:
    """One streaming run: image size, codec, rate, duration and the node's parameters."""

    width: int = 1920  # ERP width in pixels (height = width / 2)
    codec: str = "raw"  # raw (sensor_msgs/Image rgb8) | jpeg (sensor_msgs/CompressedImage)
    rate_hz: float = 10.0  # publishing rate
    duration_s: float = 30.0  # streaming time
    job_after_s: float = 10.0  # ~/reconstruct this long into the stream (0 = no job)
    yaw_deg_per_s: float = 30.0  # camera rotation: a keyframe candidate every 20 deg
    jpeg_quality: int = 90  # JPEG quality of the compressed frames
    fastdds_profile: str = ""  # Fast DDS XML profile for both processes ("" = Fast DDS defaults)
    domain: int = AUTO_DOMAIN  # ROS_DOMAIN_ID of the run (AUTO_DOMAIN: one nobody else uses)
    node_params: list[str] = field(default_factory=list)  # extra "key:=value" node parameters
    run_id: str = ""  # suffix of the node's name and the image topic ("" = NODE and TOPIC)

    @property
    def node_name(self) -> str:
        """The node's name in this run."""
        return f"{NODE}_{self.run_id}" if self.run_id else NODE

    @property
    def topic(self) -> str:
        """The image topic of this run."""
        return f"/bench_{self.run_id}/pano" if self.run_id else TOPIC


def frame_pool(cfg: StreamConfig, steps: int = 36) -> list[Any]:
    """``steps`` messages of one panorama at yaw 0, 10, 20... deg (re-stamped as they are sent)."""
    from msg_adapters.image import ImageCodec, numpy_to_compressed, numpy_to_image
    from panoimager_ros.synthetic.scenes import make_capture
    from panoimager_ros.synthetic.trajectories import TrajectoryKind

    small = make_capture(TrajectoryKind.ORBIT, num_panos=1, height=256).panoramas[0].image
    base = cv2.resize(small, (cfg.width, cfg.width // 2), interpolation=cv2.INTER_CUBIC)
    pool = []
    for k in range(steps):
        img = np.ascontiguousarray(np.roll(base, k * cfg.width // steps, axis=1))
        pool.append(numpy_to_image(img, "rgb8", 0.0, "pano") if cfg.codec == "raw"
                    else numpy_to_compressed(img, 0.0, "pano", ImageCodec.JPEG, cfg.jpeg_quality))
    return pool


def _rss_mb(pid: int) -> float:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return 0.0


def child_pids(pid: int) -> list[int]:
    """PIDs of the direct children of ``pid`` (from /proc; [] when it is gone)."""
    out: list[int] = []
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            out += [int(c) for c in (task / "children").read_text().split()]
        except OSError:
            continue
    return out


class Probe:
    """This process's ROS side: ~/status subscriber and service clients (the publisher has its own process)."""

    def __init__(self, cfg: StreamConfig) -> None:
        import rclpy
        from rclpy.executors import MultiThreadedExecutor
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        from std_msgs.msg import String
        from std_srvs.srv import Trigger

        rclpy.init(domain_id=cfg.domain)
        self.node = rclpy.create_node("pano_bench_probe")
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.statuses: list[tuple[float, dict[str, Any]]] = []
        def on_status(m: Any) -> None:
            self.statuses.append((time.monotonic(), json.loads(m.data)))

        self.node.create_subscription(String, f"/{cfg.node_name}/status", on_status, latched)
        self.clients = {s: self.node.create_client(Trigger, f"/{cfg.node_name}/{s}")
                        for s in ("reconstruct", "cancel")}
        self.request = Trigger.Request
        self.executor = MultiThreadedExecutor(num_threads=2)
        self.executor.add_node(self.node)
        threading.Thread(target=self.executor.spin, daemon=True).start()
        gc.collect()
        gc.freeze()  # a full collection here stalled this probe's own calls by ~130 ms (seen), measured as latency

    def call(self, service: str, timeout: float = 10.0) -> tuple[bool, str, float]:
        """Call a Trigger service: (success, message, seconds to the answer)."""
        done = threading.Event()
        t0 = time.perf_counter()
        future = self.clients[service].call_async(self.request())
        future.add_done_callback(lambda _f: done.set())
        if not done.wait(timeout):
            return False, "timeout", timeout
        resp = future.result()
        return resp.success, resp.message, time.perf_counter() - t0

    def close(self) -> None:
        """Shut this process's ROS side down."""
        import rclpy

        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown()


def start_node(cfg: StreamConfig, out_dir: Path, env: dict[str, str], log_path: Path) -> subprocess.Popen:
    """Start the node (manual trigger, on TOPIC) in its own process, its output in ``log_path``."""
    params = [f"image_topics:=['{cfg.topic}']", f"output_dir:={out_dir}", "trigger_policy:=manual", *cfg.node_params]
    cmd = [sys.executable, "-m", "panoimager_ros.ros.node", "--ros-args", "-r", f"__node:={cfg.node_name}"]
    for p in params:
        cmd += ["-p", p]
    with open(log_path, "w") as log:
        return subprocess.Popen(cmd, env=env, cwd=REPO, stdout=log, stderr=subprocess.STDOUT)


def publish(cfg: StreamConfig) -> int:
    """The publisher process: wait for the node's subscription, stream, print the count as JSON."""
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import CompressedImage, Image

    pool = frame_pool(cfg)
    rclpy.init(domain_id=cfg.domain)
    node = rclpy.create_node("pano_bench_camera")
    pub = node.create_publisher(Image if cfg.codec == "raw" else CompressedImage, cfg.topic,
                                QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
    deadline = time.monotonic() + 60
    while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
        time.sleep(0.05)
    print("START", flush=True)
    steps, t0, i = len(pool), time.monotonic(), 0
    while time.monotonic() - t0 < cfg.duration_s:
        msg = pool[int(i / cfg.rate_hz * cfg.yaw_deg_per_s / (360.0 / steps)) % steps]
        msg.header.stamp = node.get_clock().now().to_msg()
        pub.publish(msg)
        i += 1
        delay = t0 + i / cfg.rate_hz - time.monotonic()
        if delay > 0:
            time.sleep(delay)
    print(json.dumps({"published": i, "stream_s": time.monotonic() - t0}), flush=True)
    time.sleep(2.0)  # keep the writer alive while reliable repairs finish
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


def _stream(cfg: StreamConfig, probe: Probe, camera: subprocess.Popen, node_pid: int) -> dict[str, Any]:
    """Wait for the camera process to start; sample latency and RSS; trigger the job. Returns the samples."""
    stop = threading.Event()
    watch = GraphWatch(frozenset({cfg.node_name, "pano_bench_probe", "pano_bench_camera"}), cfg.topic)
    samples: dict[str, Any] = {"lat": [], "rss": [], "child_rss": [], "job_start": None, "graph": watch}
    assert camera.stdout is not None
    line = camera.stdout.readline()
    if not line.startswith("START"):
        raise RuntimeError(f"the camera process did not start: {line!r}")
    samples["t0"] = t0 = time.monotonic()

    def sample() -> None:
        k = 0
        while not stop.wait(0.25):
            if k % 8 == 0:  # the graph every 2 s: anyone else on this run's domain or topic
                watch.sample(probe.node)
            k += 1
            phase = "job" if samples["job_start"] is not None else "before"
            t_call = time.monotonic() - t0
            _, msg, dt = probe.call("reconstruct" if phase == "job" else "cancel")
            samples["lat"].append((phase, dt, msg, t_call))
            samples["rss"].append(_rss_mb(node_pid))
            samples["child_rss"].append(sum(_rss_mb(c) for c in child_pids(node_pid)))

    threading.Thread(target=sample, daemon=True).start()
    if cfg.job_after_s > 0:
        time.sleep(max(0.0, t0 + cfg.job_after_s - time.monotonic()))
        samples["job_start"] = time.monotonic()
        samples["job_reply"] = probe.call("reconstruct")[1]
    out, _ = camera.communicate(timeout=cfg.duration_s + 120)
    stop.set()
    samples.update(json.loads(out.strip().splitlines()[-1]))
    return samples


def _latency(lat: list[tuple[str, float, str, float]], phase: str) -> dict[str, Any]:
    calls = [(dt * 1e3, t_call) for p, dt, _, t_call in lat if p == phase]
    if not calls:
        return {"n": 0}
    ms = sorted(x for x, _ in calls)
    slow = [(i, round(x, 1), round(t, 2)) for i, (x, t) in enumerate(calls) if x > 100]
    return {"n": len(ms), "median_ms": round(statistics.median(ms), 1), "max_ms": round(ms[-1], 1),
            "over_100ms": len(slow), "slow_calls": slow}  # slow: (index in phase, ms, s after stream start)


def summarize(cfg: StreamConfig, probe: Probe, s: dict[str, Any], load: tuple[str, str]) -> dict[str, Any]:
    """The run's figures: received and needed rates, drops, memory and latencies."""
    final = probe.statuses[-1][1] if probe.statuses else {}
    # the last ~/status before the job: frames received by then, against frames published by then
    # (without a job: the last one before the stream ended, not the idle seconds after it)
    end = s["job_start"] if s["job_start"] is not None else s["t0"] + s["stream_s"]
    before = [(t, st) for t, st in probe.statuses if t <= end]
    got_before = before[-1][1].get("received") if before else None
    t_before = (before[-1][0] if before else time.monotonic()) - s["t0"]
    times = [t for t, _ in probe.statuses if t >= s["t0"]]
    drops = final.get("drops", {})
    received = final.get("received", 0)
    thinned = final.get("thinned", 0)
    uncounted = s["published"] - received - thinned - drops.get("queue_full", 0) - max(
        drops.get("dds_sequence_gap", 0), drops.get("dds_sample_lost", 0))
    max_rate = _param(cfg, "max_frame_rate", 10.0)
    needed_hz = min(cfg.rate_hz, max_rate) if max_rate > 0 else cfg.rate_hz  # what keyframe selection takes in
    reached_hz = got_before / t_before if got_before is not None and t_before > 0 else None
    return {
        "config": asdict(cfg), "published": s["published"], "published_hz": round(s["published"] / s["stream_s"], 2),
        "received": received, "received_ratio": round(received / max(1, s["published"]), 4),
        "received_hz_before_job": round(reached_hz, 2) if reached_hz is not None else None,
        "needed_hz": needed_hz, "reached_ratio": round(reached_hz / needed_hz, 3) if reached_hz else None,
        "thinned": thinned,
        "published_before_job": int(round(t_before * cfg.rate_hz)), "received_before_job": got_before,
        "drops": drops, "dropped": final.get("dropped"), "uncounted_losses": uncounted,
        "rejects": final.get("rejects", {}), "buffer_size": final.get("buffer_size"), "state": final.get("state"),
        "node_rss_max_mb": round(max(s["rss"], default=0.0), 1),
        "job_child_rss_max_mb": round(max(s["child_rss"], default=0.0), 1),
        "latency_before_job": _latency(s["lat"], "before"), "latency_during_job": _latency(s["lat"], "job"),
        "status_max_gap_s": round(max(np.diff(times), default=0.0), 3) if len(times) > 1 else None,
        "job_reply": s.get("job_reply"), "load_start": load[0], "load_end": load[1],
        "graph": s["graph"].summary(),
        "t0_monotonic": round(s["t0"], 3),
        "job_start_s": round(s["job_start"] - s["t0"], 2) if s["job_start"] else None,
    }


def run(cfg: StreamConfig) -> dict[str, Any]:
    """One streaming run against a node in its own process; returns the summary.

    ``cfg.domain == AUTO_DOMAIN`` takes a domain no other participant uses, and an empty
    ``cfg.run_id`` becomes this process's id, so the run's node and topic names are its own.
    """
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    if cfg.domain == AUTO_DOMAIN:
        cfg = replace(cfg, domain=pick_domain())
    if not cfg.run_id:
        cfg = replace(cfg, run_id=str(os.getpid()))
    env = dict(os.environ, ROS_DOMAIN_ID=str(cfg.domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               PYTHONUNBUFFERED="1", PYTHONPATH=os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]))
    if cfg.fastdds_profile:
        env["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(Path(cfg.fastdds_profile).resolve())
    os.environ.update({k: env[k] for k in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE")})
    if cfg.fastdds_profile:
        os.environ["FASTRTPS_DEFAULT_PROFILES_FILE"] = env["FASTRTPS_DEFAULT_PROFILES_FILE"]
    tmp = Path(tempfile.mkdtemp(prefix="node_stream_"))
    node = start_node(cfg, tmp / "out", env, tmp / "node.log")
    probe = Probe(cfg)
    camera: subprocess.Popen | None = None
    try:
        if not all(c.wait_for_service(timeout_sec=60) for c in probe.clients.values()):
            raise RuntimeError(f"node services not up:\n{(tmp / 'node.log').read_text()}")
        load0 = _load()
        camera = subprocess.Popen([sys.executable, "-m", "panoimager_ros.eval.node_stream", "--publish-only",
                                   *_cli_args(cfg)], env=env, cwd=REPO, stdout=subprocess.PIPE, text=True)
        samples = _stream(cfg, probe, camera, node.pid)
        time.sleep(2.0)  # let the last frames and a status message arrive
        result = summarize(cfg, probe, samples, (load0, _load()))
        result["node_log"] = str(tmp / "node.log")
        probe.call("cancel")
        return result
    finally:
        if camera is not None and camera.poll() is None:
            camera.kill()
        probe.close()
        node.send_signal(2)
        try:
            node.wait(30)
        except subprocess.TimeoutExpired:
            node.kill()


def _param(cfg: StreamConfig, key: str, default: float) -> float:
    for p in cfg.node_params:
        if p.split(":=", 1)[0] == key:
            return float(p.split(":=", 1)[1])
    return default


def _load() -> str:
    return " ".join(Path("/proc/loadavg").read_text().split()[:3])


def _cli_args(cfg: StreamConfig) -> list[str]:
    return ["--width", str(cfg.width), "--codec", cfg.codec, "--rate", str(cfg.rate_hz), "--duration",
            str(cfg.duration_s), "--job-after", str(cfg.job_after_s), "--fastdds-profile", cfg.fastdds_profile,
            "--domain", str(cfg.domain), "--run-id", cfg.run_id, *sum((["--param", x] for x in cfg.node_params), [])]


def row(r: dict[str, Any]) -> str:
    """One markdown table row of a run's summary."""
    c, lb, lj = r["config"], r["latency_before_job"], r["latency_during_job"]
    return (f"| {c['width']}x{c['width'] // 2} {c['codec']} | {c['rate_hz']:g} | {r['published_hz']:.1f} | "
            f"{r['received_hz_before_job']} / {r['needed_hz']:g} = {r['reached_ratio']} | {r['thinned']} | "
            f"{json.dumps(r['drops'])} | {r['uncounted_losses']} | "
            f"{r['node_rss_max_mb']:.0f} ({r['job_child_rss_max_mb']:.0f}) | "
            f"{lb.get('max_ms')} / {lj.get('max_ms')} ({lb.get('over_100ms', 0) + lj.get('over_100ms', 0)}) | "
            f"{r['status_max_gap_s']} | {r['load_start']} | {'yes' if r['graph']['isolated'] else 'NO'} |")


def main(argv: list[str] | None = None) -> int:
    """Run the streaming benchmark (or, with --publish-only, be its publisher)."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--width", type=int, default=1920)
    p.add_argument("--codec", choices=["raw", "jpeg"], default="raw")
    p.add_argument("--rate", type=float, default=10.0)
    p.add_argument("--duration", type=float, default=30.0)
    p.add_argument("--job-after", type=float, default=10.0)
    p.add_argument("--fastdds-profile", default="")
    p.add_argument("--domain", type=int, default=AUTO_DOMAIN,
                   help="ROS_DOMAIN_ID (default: one on which no other participant is discovered)")
    p.add_argument("--run-id", default="", help=argparse.SUPPRESS)  # the camera process: the run's names
    p.add_argument("--param", action="append", default=[], help="extra node parameter key:=value")
    p.add_argument("--matrix", action="store_true", help="1920 and 3840 wide, raw and jpeg, 10 and 30 Hz")
    p.add_argument("--publish-only", action="store_true", help=argparse.SUPPRESS)  # the camera process
    a = p.parse_args(argv)
    combos = [(w, c, r) for w in (1920, 3840) for c in ("raw", "jpeg") for r in (10.0, 30.0)] if a.matrix \
        else [(a.width, a.codec, a.rate)]
    for w, c, r in combos:
        cfg = StreamConfig(width=w, codec=c, rate_hz=r, duration_s=a.duration, job_after_s=a.job_after,
                           fastdds_profile=a.fastdds_profile, domain=a.domain, node_params=a.param,
                           run_id=a.run_id)
        if a.publish_only:
            return publish(cfg)
        if a.matrix:  # one process per run: rclpy is initialised once per process
            subprocess.run([sys.executable, "-m", "panoimager_ros.eval.node_stream", *_cli_args(cfg)], check=False)
            continue
        result = run(cfg)
        print(json.dumps(result, sort_keys=True), flush=True)
        print(row(result), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
