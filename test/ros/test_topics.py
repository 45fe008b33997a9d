"""The node's image subscriptions and parameters, in-process over real rclpy + Fast DDS.

One PanoImagerNode per test (own name and topics) on this module's DDS domain, spun by a
MultiThreadedExecutor; publishers in the same process. Small frames (64x32) so that every QoS
delivers them: what is tested is which subscription the node makes, when, and what it counts.
"""

from __future__ import annotations

import os
import random
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")

from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402

DOMAIN = random.randint(100, 200)
WAIT_S = 15.0


def wait(pred: Callable[[], bool], timeout: float = WAIT_S) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.02)
    return bool(pred())


@pytest.fixture(scope="module")
def ros():
    from rclpy.context import Context
    from rclpy.executors import MultiThreadedExecutor

    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    ctx = Context()
    rclpy.init(context=ctx, domain_id=DOMAIN)
    executor = MultiThreadedExecutor(num_threads=4, context=ctx)
    helper = rclpy.create_node("topics_test_helper", context=ctx)
    executor.add_node(helper)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    yield ctx, executor, helper
    executor.shutdown()
    rclpy.try_shutdown(context=ctx)
    spinner.join(5)


@pytest.fixture(scope="module")
def stranger(ros):
    """A node in another participant, as in another process (one participant cannot hold two types on a topic)."""
    from rclpy.context import Context

    other = Context()
    rclpy.init(context=other, domain_id=DOMAIN)
    yield rclpy.create_node("topics_test_stranger", context=other)
    rclpy.try_shutdown(context=other)


@pytest.fixture
def make_node(ros, tmp_path):
    from panoimager_ros.ros.node import PanoImagerNode

    ctx, executor, _ = ros
    made: list[Any] = []

    def _make(name: str, **params: Any) -> Any:
        values = {"output_dir": str(tmp_path / name), "trigger_policy": "manual", "slam_init_timeout": 0.0, **params}
        node = PanoImagerNode(name, context=ctx, parameter_overrides=[Parameter(k, value=v) for k, v in values.items()])
        executor.add_node(node)
        made.append(node)
        return node

    yield _make
    for node in made:
        executor.remove_node(node)
        node.destroy_node()


def frames(n: int, t0: float = 1.0) -> list[Any]:
    from msg_adapters.image import numpy_to_image

    rng = np.random.default_rng(n)
    return [numpy_to_image(rng.integers(0, 256, (32, 64, 3), dtype=np.uint8), "rgb8", t0 + i, "pano") for i in range(n)]


def publish_when_matched(pub: Any, msgs: list[Any], gap_s: float = 0.05) -> None:
    assert wait(lambda: pub.get_subscription_count() > 0), "the node never matched the publisher"
    for m in msgs:
        pub.publish(m)
        time.sleep(gap_s)


def test_auto_qos_follows_a_best_effort_publisher(ros, make_node):
    from sensor_msgs.msg import Image

    node = make_node("topics_be", image_topics=["/topics_be/pano"])
    topic = node.image_topics[0]
    assert topic.sub is not None  # subscribed at once, before any publisher exists
    assert topic.choice.reliability == ReliabilityPolicy.RELIABLE
    pub = ros[2].create_publisher(Image, "/topics_be/pano", QoSProfile(depth=5, reliability=ReliabilityPolicy.BEST_EFFORT))
    assert wait(lambda: topic.choice.reliability == ReliabilityPolicy.BEST_EFFORT), topic.choice
    publish_when_matched(pub, frames(3))
    assert wait(lambda: node.core.received == 3), node.core.status_dict()
    assert node.core.dropped == 0


def test_auto_qos_takes_latched_frames_published_before_the_node(ros, make_node):
    from sensor_msgs.msg import Image

    latched = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    pub = ros[2].create_publisher(Image, "/topics_tl/pano", latched)
    for m in frames(3):
        pub.publish(m)
    node = make_node("topics_tl", image_topics=["/topics_tl/pano"])
    topic = node.image_topics[0]
    assert wait(lambda: topic.choice.durability == DurabilityPolicy.TRANSIENT_LOCAL), topic.choice
    assert wait(lambda: node.core.received == 3), node.core.status_dict()
    time.sleep(1.0)  # both subscriptions overlapped for a refresh: no frame is counted twice
    assert node.core.received == 3 and node.core.rejected == 0


def test_explicit_qos_stays(ros, make_node):
    from sensor_msgs.msg import Image

    node = make_node("topics_fixed", image_topics=["/topics_fixed/pano"], qos_image="reliable")
    ros[2].create_publisher(Image, "/topics_fixed/pano", QoSProfile(depth=5, reliability=ReliabilityPolicy.BEST_EFFORT))
    assert wait(lambda: len(node.get_publishers_info_by_topic("/topics_fixed/pano")) == 1)
    time.sleep(1.0)  # two refreshes
    assert node.image_topics[0].choice.reliability == ReliabilityPolicy.RELIABLE


def test_a_wrong_typed_first_publisher_does_not_make_auto_give_up(ros, make_node, stranger):
    from sensor_msgs.msg import Image
    from std_msgs.msg import String

    stranger.create_publisher(String, "/topics_wrong/pano", 10)
    node = make_node("topics_wrong", image_topics=["/topics_wrong/pano"])
    topic = node.image_topics[0]
    assert wait(lambda: topic._last_foreign_warn > 0), "the foreign type was never reported"
    assert topic.sub is not None and topic.choice.msg_type is Image
    pub = ros[2].create_publisher(Image, "/topics_wrong/pano", 10)  # the right type, later
    publish_when_matched(pub, frames(3))
    assert wait(lambda: node.core.received == 3), node.core.status_dict()


def test_auto_type_follows_a_compressed_publisher(make_node, stranger):
    from sensor_msgs.msg import CompressedImage

    from msg_adapters.image import numpy_to_compressed

    named = make_node("topics_cname", image_topics=["/topics_c/pano/compressed"])
    assert named.image_topics[0].choice.msg_type is CompressedImage  # the first guess goes by the name
    node = make_node("topics_c", image_topics=["/topics_c/pano"])
    topic = node.image_topics[0]
    pub = stranger.create_publisher(CompressedImage, "/topics_c/pano", 10)
    assert wait(lambda: topic.choice.msg_type is CompressedImage and topic.sub is not None), topic.choice
    rgb = np.random.default_rng(0).integers(0, 256, (32, 64, 3), dtype=np.uint8)
    publish_when_matched(pub, [numpy_to_compressed(rgb, stamp=float(i + 1)) for i in range(3)])
    assert wait(lambda: node.core.received == 3), node.core.status_dict()


def test_parameters_are_described_validated_and_applied(make_node):
    node = make_node("params_node")
    desc = node.describe_parameter("num_panoramas")
    assert desc.read_only and "3-6" in desc.description
    assert (desc.integer_range[0].from_value, desc.integer_range[0].to_value) == (3, 6)
    assert node.describe_parameter("cooldown_s").floating_point_range[0].from_value == 0.0
    assert not node.describe_parameter("trigger_policy").read_only
    [res] = node.set_parameters([Parameter("num_panoramas", value=99)])
    assert not res.successful and node.core.cfg.num_panoramas == 4
    [res] = node.set_parameters([Parameter("trigger_policy", value="bogus")])
    assert not res.successful and "on_failure" in res.reason
    [res] = node.set_parameters([Parameter("pipeline_overrides", value=["splat.iterationz=3"])])
    assert not res.successful and "unknown key" in res.reason
    [res] = node.set_parameters([Parameter("cooldown_s", value=5)])  # an integer for a float: fine
    assert res.successful and node.core.cfg.cooldown_s == 5.0
    assert node.core.arrival_height == 256  # preset fast
    [res] = node.set_parameters([Parameter("preset", value="default")])
    assert res.successful and node.core.arrival_height == 512
    assert node.get_parameter("trigger_policy").value == "manual"
    [res] = node.set_parameters([Parameter("trigger_policy", value="on_failure")])
    assert res.successful and node.core.cfg.trigger_policy.value == "on_failure"


def test_bad_start_parameters_name_the_parameter(ros, tmp_path):
    from panoimager_ros.core.errors import ConfigError
    from panoimager_ros.ros.node import PanoImagerNode

    blocker = tmp_path / "a_file"
    blocker.write_text("")
    cases = [({"num_panoramas": 9}, "num_panoramas", "3-6"), ({"prior": "colmap"}, "prior", "classical, da3"),
             ({"output_dir": str(blocker / "out")}, "output_dir", str(blocker)),
             ({"compressed": "maybe"}, "compressed", "auto, true or false"),
             ({"preset": "turbo"}, "preset", "fast, default, quality"),
             ({"pipeline_overrides": ["splat.iterations=0"]}, "pipeline_overrides", "'splat.iterations': must be >= 1")]
    for i, (params, key, allowed) in enumerate(cases):
        overrides = [Parameter(k, value=v) for k, v in {"output_dir": str(tmp_path / "o"), **params}.items()]
        with pytest.raises(ConfigError) as info:
            PanoImagerNode(f"bad_params_{i}", context=ros[0], parameter_overrides=overrides)
        assert info.value.key == key and allowed in str(info.value)
    overrides = [Parameter("compressed", value=False), Parameter("output_dir", value=str(tmp_path / "new" / "dir"))]
    node = PanoImagerNode("bool_param", context=ros[0], parameter_overrides=overrides)
    try:
        assert node.cfg.compressed.value == "false" and (tmp_path / "new" / "dir").is_dir()
    finally:
        node.destroy_node()


# ------------------------------------------------------------------ the SLAM status topic


def test_match_qos_is_the_weakest_of_the_publishers() -> None:
    from panoimager_ros.ros.topics import match_qos

    rel, be = ReliabilityPolicy.RELIABLE, ReliabilityPolicy.BEST_EFFORT
    vol, tl = DurabilityPolicy.VOLATILE, DurabilityPolicy.TRANSIENT_LOCAL
    current = (rel, vol)
    assert match_qos([], current) == current  # no publisher: keep what we have
    assert match_qos([QoSProfile(depth=1, reliability=rel, durability=tl)], current) == (rel, tl)
    mixed = [QoSProfile(depth=1, reliability=rel, durability=tl), QoSProfile(depth=1, reliability=be, durability=vol)]
    assert match_qos(mixed, current) == (be, vol)  # the only QoS both publishers match


def test_a_best_effort_slam_status_publisher_reaches_the_node(ros, make_node):
    """qos_status auto: the subscription follows a best-effort publisher, whose LOST then counts."""
    from std_msgs.msg import String

    node = make_node("status_be", slam_status_topic="/status_be/slam")
    status = node.status_topic
    assert status.pair[0] == ReliabilityPolicy.RELIABLE  # before any publisher
    pub = ros[2].create_publisher(String, "/status_be/slam", QoSProfile(depth=5, reliability=ReliabilityPolicy.BEST_EFFORT))
    assert wait(lambda: status.pair[0] == ReliabilityPolicy.BEST_EFFORT), status.text()
    assert not node.core.slam_failed()
    assert wait(lambda: pub.get_subscription_count() > 0)
    assert wait(lambda: (pub.publish(String(data="LOST")), node.core.slam_failed())[1]), node.core.status_dict()
    assert node.core.watchdog.last_state is not None


def test_an_explicit_status_qos_stays_reliable(ros, make_node):
    from std_msgs.msg import String

    node = make_node("status_fixed", slam_status_topic="/status_fixed/slam", qos_status="reliable")
    ros[2].create_publisher(String, "/status_fixed/slam", QoSProfile(depth=5, reliability=ReliabilityPolicy.BEST_EFFORT))
    assert wait(lambda: len(node.get_publishers_info_by_topic("/status_fixed/slam")) == 1)
    time.sleep(1.0)  # two refreshes
    assert node.status_topic.pair[0] == ReliabilityPolicy.RELIABLE


# ------------------------------------------------------------------ time and parameters the node does not own


def test_the_watchdog_runs_on_the_ros_clock_under_sim_time(ros, make_node):
    """With use_sim_time the trigger clock is /clock: 6 s of sim time (well under a wall second) are
    SLAM silence beyond slam_init_timeout 5 s; the same wall time without /clock moving is not."""
    from builtin_interfaces.msg import Time
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import Image

    node = make_node("simtime", image_topics=["/simtime/pano"], slam_status_topic="/simtime/slam",
                     slam_init_timeout=5.0, use_sim_time=True)
    clock_pub = ros[2].create_publisher(Clock, "/clock", 10)

    def set_clock(sec: int) -> bool:
        clock_pub.publish(Clock(clock=Time(sec=sec)))
        return abs(node.core.clock() - sec) < 1e-6

    assert wait(lambda: set_clock(100)), node.core.clock()
    pub = ros[2].create_publisher(Image, "/simtime/pano", 10)
    publish_when_matched(pub, frames(1))
    assert wait(lambda: node.core.watchdog.first_panorama_t == 100.0), node.core.watchdog.first_panorama_t
    time.sleep(1.0)
    assert not node.core.slam_failed()  # a wall second later, sim time has not moved
    assert wait(lambda: set_clock(106))
    assert node.core.slam_failed()  # 6 sim seconds of silence since the first panorama


def test_parameters_the_node_does_not_own_are_accepted_or_refused(make_node):
    """use_sim_time toggled at run time takes effect; a qos_overrides.* parameter (declared by another
    owner) is accepted; the node's own parameters are still validated in a mixed set. Never a KeyError."""
    node = make_node("foreign_params")
    wall = node.core.clock()
    assert wall > 1e9  # the system clock (seconds since 1970)
    [res] = node.set_parameters([Parameter("use_sim_time", value=True)])
    assert res.successful, res.reason
    assert node.core.clock() < 1e9  # sim time, no /clock yet on this topic-less domain (0 or the last /clock)
    [res] = node.set_parameters([Parameter("use_sim_time", value=False)])
    assert res.successful and node.core.clock() >= wall
    node.declare_parameter("qos_overrides./foreign_params/x.reliability", "reliable")
    [res] = node.set_parameters([Parameter("qos_overrides./foreign_params/x.reliability", value="best_effort")])
    assert res.successful  # declared by someone else: not ours to refuse
    res = node.set_parameters_atomically([Parameter("use_sim_time", value=True), Parameter("num_panoramas", value=9)])
    assert not res.successful and "num_panoramas" in res.reason  # a mixed set: ours is still validated
    assert node.core.cfg.num_panoramas == 4 and not node.get_parameter("use_sim_time").value  # atomic: neither
