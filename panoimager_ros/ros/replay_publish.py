"""Publish a bag's records onto ROS 2 topics with rclpy (imported lazily, inside the functions).

:func:`replay_to_ros` publishes the raw CDR bytes with rclpy publishers of the recorded type
(``sensor_msgs/msg/Image`` -> ``sensor_msgs.msg.Image``), optionally with ``/clock``.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

from msg_adapters.errors import MessageError
from panoimager_ros.core.errors import InputError
from panoimager_ros.ros.replay_checks import publishable_topics
from panoimager_ros.ros.replay_reader import BagRecord, BagReplayer, ReplayConfig

CLOCK_TOPIC = "/clock"
CLOCK_TYPE = "rosgraph_msgs/msg/Clock"


class RosPublishers:
    """One rclpy publisher per topic with the recorded type, publishing raw CDR bytes."""

    def __init__(self, node: Any, topics: dict[str, str], config: ReplayConfig) -> None:
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

        from msg_adapters._ros import rclpy_class

        def qos(topic: str) -> QoSProfile:
            latched = topic in config.latched_topics
            return QoSProfile(depth=config.qos_depth, history=HistoryPolicy.KEEP_LAST,
                              reliability=ReliabilityPolicy.RELIABLE,
                              durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)

        self.node = node
        self.publishers: dict[str, Any] = {}
        for topic, msgtype in topics.items():
            try:
                cls = rclpy_class(msgtype)
            except MessageError as exc:
                node.get_logger().warning(f"skipping {topic}: {exc}")
                continue
            self.publishers[topic] = node.create_publisher(cls, topic, qos(topic))
        if not self.publishers:
            raise InputError(f"topics {sorted(topics)}", "at least one topic whose type rclpy can import")
        self.clock_pub = node.create_publisher(rclpy_class(CLOCK_TYPE), CLOCK_TOPIC, qos(CLOCK_TOPIC)) \
            if config.publish_clock else None

    def _all(self) -> list[Any]:
        return list(self.publishers.values()) + ([self.clock_pub] if self.clock_pub is not None else [])

    def wait_for_subscribers(self, timeout_s: float, stop: threading.Event) -> bool:
        """Wait until every topic (and /clock) has a matched subscriber, or timeout; True if all matched."""
        deadline = time.monotonic() + timeout_s
        while not stop.is_set():
            if all(p.get_subscription_count() > 0 for p in self._all()):
                return True
            if time.monotonic() >= deadline:
                return False
            stop.wait(0.05)
        return False

    def publish(self, rec: BagRecord) -> bool:
        """Publish one record (and /clock first); False if its topic has no publisher."""
        if self.clock_pub is not None:
            from rosgraph_msgs.msg import Clock

            from msg_adapters._ros import rclpy_class

            time_cls = rclpy_class("builtin_interfaces/msg/Time")
            sec, nanosec = divmod(rec.stamp_ns, 1_000_000_000)
            self.clock_pub.publish(Clock(clock=time_cls(sec=sec, nanosec=nanosec)))
        pub = self.publishers.get(rec.topic)
        if pub is None:
            return False
        pub.publish(rec.rawdata)
        return True

    def wait_for_acks(self, timeout_s: float) -> None:
        """Give reliable subscribers time to receive everything before shutdown."""
        from rclpy.duration import Duration

        for pub in self._all():
            if pub.get_subscription_count() > 0:
                pub.wait_for_all_acked(Duration(seconds=timeout_s))


def _progress(rec: BagRecord, count: int, total: int, start_ns: int, end_ns: int) -> str:
    return (f"[panoimager_replay] {count}/{total} messages, bag time "
            f"{(rec.stamp_ns - start_ns) * 1e-9:.2f}/{(end_ns - start_ns) * 1e-9:.2f} s ({rec.topic})")


def replay_to_ros(node: Any, replayer: BagReplayer, stop: threading.Event | None = None,
                  log: Callable[[str], None] = print) -> int:
    """Publish an opened bag through ``node``; returns the number of messages published."""
    cfg = replayer.config
    stop = stop if stop is not None else threading.Event()
    pubs = RosPublishers(node, publishable_topics(replayer.topics)[0], cfg)  # valid names, known types only
    if cfg.wait_for_subscribers_s > 0 and not pubs.wait_for_subscribers(cfg.wait_for_subscribers_s, stop):
        log(f"[panoimager_replay] not every topic has a subscriber after {cfg.wait_for_subscribers_s:.1f} s; "
            "publishing anyway")
    total, count, last_log = replayer.message_count(), 0, time.monotonic()
    for rec in replayer.play(stop):
        count += pubs.publish(rec)
        now = time.monotonic()
        if cfg.progress_every_s > 0 and now - last_log >= cfg.progress_every_s:
            log(_progress(rec, count, total, replayer.start_ns, replayer.end_ns))
            last_log = now
    pubs.wait_for_acks(2.0)
    return count
