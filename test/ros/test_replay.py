"""panoimager_ros.ros.replay_cli: bag iteration, direct mode, and a real DDS replay in a subprocess."""

from __future__ import annotations

import os
import random
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from msg_adapters.image import image_to_numpy, numpy_to_image
from panoimager_ros.core.errors import ConfigError, InputError
from panoimager_ros.ros.replay_cli import main
from panoimager_ros.ros.replay_reader import BagReplayer, Pacer, ReplayConfig, replay_direct

REPO = Path(__file__).resolve().parents[2]
T0_NS = 1_700_000_000 * 10**9  # first image stamp
N_IMAGES = 6
DT_NS = 100_000_000  # 0.1 s between images; each status 0.05 s after its image


def write_bag(path: Path, storage: str = "mcap") -> list[tuple[str, str, int]]:
    """Image + String bag; returns the expected (topic, msgtype, stamp_ns) sequence in time order."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    expected = []
    with Writer(path, version=9, storage_plugin=plugin) as w:
        cam = w.add_connection("/cam/image", "sensor_msgs/msg/Image", typestore=ts)
        status = w.add_connection("/slam/status", "std_msgs/msg/String", typestore=ts)
        for i in range(N_IMAGES):
            t = T0_NS + i * DT_NS
            stamp = ts.types["builtin_interfaces/msg/Time"](sec=t // 10**9, nanosec=t % 10**9)
            img = numpy_to_image(np.full((4, 6, 3), 10 * i, np.uint8), "rgb8", stamp, "cam",
                                 msg_cls=ts.types["sensor_msgs/msg/Image"])
            w.write(cam, t, ts.serialize_cdr(img, "sensor_msgs/msg/Image"))
            s = ts.types["std_msgs/msg/String"](data=f"TRACKING {i}")
            w.write(status, t + DT_NS // 2, ts.serialize_cdr(s, "std_msgs/msg/String"))
            expected += [("/cam/image", "sensor_msgs/msg/Image", t),
                         ("/slam/status", "std_msgs/msg/String", t + DT_NS // 2)]
    return expected


@pytest.fixture(scope="module", params=["mcap", "sqlite3"])
def bag(request, tmp_path_factory):
    path = tmp_path_factory.mktemp(f"bag_{request.param}") / "bag"
    return path, write_bag(path, request.param)


@pytest.fixture(scope="module")
def mcap_bag(tmp_path_factory):
    """One mcap bag for the subprocess tests (the storage does not matter once records are read)."""
    path = tmp_path_factory.mktemp("bag_dds") / "bag"
    return path, write_bag(path, "mcap")


class ListSink:
    def __init__(self, stop_after: int = 0, stop: threading.Event | None = None) -> None:
        self.got: list[tuple[str, str, object, float]] = []
        self.stop_after, self.stop = stop_after, stop

    def on_message(self, topic: str, msgtype: str, msg: object, stamp_s: float) -> None:
        self.got.append((topic, msgtype, msg, stamp_s))
        if self.stop is not None and len(self.got) >= self.stop_after:
            self.stop.set()


# ------------------------------------------------------------------ direct mode


def test_direct_mode_delivers_everything_in_order(bag):
    path, expected = bag
    sink = ListSink()
    assert replay_direct(path, sink) == len(expected)
    assert [(t, m) for t, m, _, _ in sink.got] == [(t, m) for t, m, _ in expected]
    for (topic, _, msg, stamp_s), (_, _, stamp_ns) in zip(sink.got, expected):
        assert stamp_s == pytest.approx(stamp_ns * 1e-9, abs=1e-6)
        assert type(msg).__msgtype__ == ("sensor_msgs/msg/Image" if topic == "/cam/image" else "std_msgs/msg/String")
    images = [msg for topic, _, msg, _ in sink.got if topic == "/cam/image"]
    assert [int(image_to_numpy(m)[0, 0, 0]) for m in images] == [10 * i for i in range(N_IMAGES)]
    assert [msg.data for t, _, msg, _ in sink.got if t == "/slam/status"] == [f"TRACKING {i}" for i in range(N_IMAGES)]


def test_topic_subset_and_start_offset(bag):
    path, expected = bag
    sink = ListSink()
    cfg = ReplayConfig(topics=("/cam/image",), rate=0.0, start_offset_s=0.25)
    replay_direct(path, sink, cfg)
    want = [s for t, _, s in expected if t == "/cam/image" and s >= T0_NS + 250_000_000]
    assert [round(s * 1e9) for _, _, _, s in sink.got] == pytest.approx(want, abs=1000)
    assert {t for t, _, _, _ in sink.got} == {"/cam/image"}


def test_bag_path_forms(bag, tmp_path):
    path, expected = bag
    storage_file = next(p for p in path.iterdir() if p.suffix in (".mcap", ".db3"))
    bare_dir = tmp_path / "bare"
    bare_dir.mkdir()
    shutil.copy(storage_file, bare_dir / storage_file.name)
    for form in (storage_file, bare_dir):
        with BagReplayer(form, ReplayConfig(rate=0.0)) as replayer:
            assert replayer.topics == {"/cam/image": "sensor_msgs/msg/Image", "/slam/status": "std_msgs/msg/String"}
            assert [r.stamp_ns for r in replayer] == [s for _, _, s in expected]


def test_loop_repeats_until_stopped(bag):
    path, expected = bag
    stop = threading.Event()
    sink = ListSink(stop_after=2 * len(expected) + 3, stop=stop)
    replay_direct(path, sink, ReplayConfig(rate=0.0, loop=True), stop=stop)
    stamps = [round(s * 1e9) for _, _, _, s in sink.got]
    assert len(stamps) == 2 * len(expected) + 3
    assert stamps[: len(expected)] == pytest.approx(stamps[len(expected): 2 * len(expected)], abs=1000)


def test_errors(bag, tmp_path):
    path, _ = bag
    with pytest.raises(InputError, match="existing rosbag2"):
        BagReplayer(tmp_path / "missing")
    with pytest.raises(InputError, match="/slam/status"):  # lists the bag's topics
        BagReplayer(path, ReplayConfig(topics=("/nope",))).open()
    with pytest.raises(ConfigError, match="rate"):
        BagReplayer(path, ReplayConfig(rate=-1.0))
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="metadata.yaml"):
        BagReplayer(tmp_path / "empty")


class _FakeStop(threading.Event):
    """Records the waits asked by the Pacer and advances a fake clock instead of sleeping."""

    def __init__(self) -> None:
        super().__init__()
        self.now = 0.0
        self.waits: list[float] = []

    def wait(self, timeout=None):
        self.waits.append(timeout)
        self.now += timeout
        return False


def test_pacer_known_delays():
    stop = _FakeStop()
    pacer = Pacer(rate=2.0, stop=stop, clock=lambda: stop.now)
    for stamp_ns in (0, 1_000_000_000, 3_000_000_000):
        assert pacer.wait_until(stamp_ns)
    assert stop.waits == pytest.approx([0.5, 1.0])  # bag gaps of 1 s and 2 s at twice real time
    assert Pacer(rate=0.0, stop=stop).wait_until(10**12)  # no waiting at rate 0
    stop.set()
    assert not pacer.wait_until(4_000_000_000)


def test_real_time_rate(bag):
    path, expected = bag
    duration_s = (expected[-1][2] - expected[0][2]) * 1e-9
    t = time.monotonic()
    replay_direct(path, ListSink(), ReplayConfig(rate=4.0))
    assert time.monotonic() - t >= 0.9 * duration_s / 4.0


def test_recorded_cdr_deserializes_in_rclpy(bag):
    """The raw bytes the replayer publishes are the CDR that rclpy reads."""
    pytest.importorskip("rclpy")
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import Image
    from std_msgs.msg import String

    path, _ = bag
    with BagReplayer(path, ReplayConfig(rate=0.0)) as replayer:
        recs = list(replayer)
    img = deserialize_message(recs[0].rawdata, Image)
    assert (img.width, img.height, img.encoding, img.header.frame_id) == (6, 4, "rgb8", "cam")
    assert deserialize_message(recs[1].rawdata, String).data == "TRACKING 0"


def test_cli_list(bag, capsys):
    path, _ = bag
    assert main([str(path), "--list"]) == 0
    out = capsys.readouterr().out
    assert "/cam/image\tsensor_msgs/msg/Image" in out and "/slam/status\tstd_msgs/msg/String" in out
    assert main([str(path / "nothing_here"), "--list"]) == 2


# ------------------------------------------------------------------ real DDS


def _ros_env(domain: int) -> dict[str, str]:
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), env.get("PYTHONPATH", "")])
    return env


def test_dds_replay_in_subprocess(mcap_bag):
    rclpy = pytest.importorskip("rclpy")
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import Image
    from std_msgs.msg import String

    path, expected = mcap_bag
    domain = random.randint(100, 200)
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain)
    node = rclpy.create_node("replay_test_listener", context=ctx)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    got: dict[str, list] = {"/cam/image": [], "/slam/status": [], "/clock": []}
    qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    node.create_subscription(Image, "/cam/image", lambda m: got["/cam/image"].append(m), qos)
    node.create_subscription(String, "/slam/status", lambda m: got["/slam/status"].append(m), qos)
    node.create_subscription(Clock, "/clock", lambda m: got["/clock"].append(m), qos)
    proc = subprocess.Popen([sys.executable, "-m", "panoimager_ros.ros.replay_cli", str(path), "--rate", "0", "--clock",
                             "--wait-for-subscribers", "15"], env=_ros_env(domain), cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.monotonic() + 25.0
        while time.monotonic() < deadline and sum(len(v) for v in got.values()) < 2 * len(expected):
            executor.spin_once(timeout_sec=0.1)
        out, _ = proc.communicate(timeout=15)
    finally:
        if proc.poll() is None:
            proc.kill()
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
    assert proc.returncode == 0, out
    assert f"done: {len(expected)} messages published" in out
    assert [int(image_to_numpy(m)[0, 0, 0]) for m in got["/cam/image"]] == [10 * i for i in range(N_IMAGES)]
    assert [m.data for m in got["/slam/status"]] == [f"TRACKING {i}" for i in range(N_IMAGES)]
    img_stamps = [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in got["/cam/image"]]
    assert img_stamps == [s for t, _, s in expected if t == "/cam/image"]
    clock_ns = [m.clock.sec * 10**9 + m.clock.nanosec for m in got["/clock"]]
    assert clock_ns == [s for _, _, s in expected]  # one /clock per message, before it


def test_sigint_stops_cleanly(mcap_bag):
    pytest.importorskip("rclpy")
    path, _ = mcap_bag
    proc = subprocess.Popen([sys.executable, "-m", "panoimager_ros.ros.replay_cli", str(path), "--rate", "0.05", "--loop"],
                            env=_ros_env(random.randint(100, 200)), cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.monotonic() + 20.0
        line = ""
        while time.monotonic() < deadline and "messages, rate" not in line:
            line = proc.stdout.readline()
        assert "messages, rate" in line  # started publishing
        time.sleep(0.3)
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, out
    assert "interrupted" in out and "Traceback" not in out
