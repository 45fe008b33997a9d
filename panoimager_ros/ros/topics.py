"""One image topic of the node: its subscription, chosen type and QoS, kept in line with the graph.

* The subscription exists from the start: with ``compressed: auto`` it takes the type the
  graph already shows, else the most likely one (``CompressedImage`` for a topic whose last
  name is ``compressed``, ``Image`` otherwise), so the first frame is not missed.
* ``qos_image: auto`` matches the publishers (``get_publishers_info_by_topic``): reliable
  when they all are (best effort otherwise, the only QoS that matches them), transient
  local when they all are (volatile otherwise). Before any publisher shows, it subscribes
  reliable and volatile (what bag players and large-image drivers use).
* :meth:`ImageTopic.refresh` (on a timer) re-reads the graph. When the QoS should change,
  the new subscription is created before the old one is destroyed (one refresh later), and
  the copies the two deliver meanwhile are dropped by header stamp. When the type should
  change, the old subscription goes first (a participant cannot hold both types on one
  topic); it could not match the publishers of the other type, so nothing is lost. A publisher
  of another type is reported (throttled) and never makes the topic give up: once a
  right-typed publisher appears, the subscription follows it.
* Each message is thinned to ``max_frame_rate`` (by header stamp) and handed to the
  :class:`~panoimager_ros.ros.intake.FrameIntake`; DDS losses are counted from publication
  sequence gaps and from the sample-lost event.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.event_handler import SubscriptionEventCallbacks, UnsupportedEventTypeError
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import CompressedImage, Image

from msg_adapters.image import COMPRESSED_IMAGE_MSGTYPE, IMAGE_MSGTYPE
from panoimager_ros.ros.config import CompressedMode, ImageQos, NodeConfig
from panoimager_ros.ros.counters import DropReason, InputCounters
from panoimager_ros.ros.intake import DuplicateWindow, FrameIntake, RateThinner, SequenceTracker

TYPE_NAMES = {Image: IMAGE_MSGTYPE, CompressedImage: COMPRESSED_IMAGE_MSGTYPE}
WRONG_TYPE_WARN_EVERY_S = 30.0  # a topic of another type is reported at most this often
DEDUP_AFTER_SWITCH_S = 3.0  # copies from the old subscription are dropped this long after a switch


@dataclass(frozen=True)
class Choice:
    """Message type and QoS chosen for an image topic."""

    msg_type: type  # Image or CompressedImage
    reliability: ReliabilityPolicy
    durability: DurabilityPolicy

    def text(self) -> str:
        """The choice in words, for the log."""
        return f"{self.msg_type.__name__}, {self.reliability.name.lower()}, {self.durability.name.lower()}"


def guess_type(topic: str, mode: CompressedMode) -> type:
    """Message type of ``topic`` before the graph says: by mode, else by its name."""
    if mode is CompressedMode.TRUE:
        return CompressedImage
    if mode is CompressedMode.FALSE:
        return Image
    return CompressedImage if topic.rstrip("/").rsplit("/", 1)[-1] == "compressed" else Image


def explicit_qos(kind: ImageQos) -> tuple[ReliabilityPolicy, DurabilityPolicy] | None:
    """The (reliability, durability) ``kind`` fixes, or None for ``auto`` (match the publisher)."""
    if kind is ImageQos.RELIABLE:
        return ReliabilityPolicy.RELIABLE, DurabilityPolicy.VOLATILE
    if kind in (ImageQos.BEST_EFFORT, ImageQos.SENSOR_DATA):
        return ReliabilityPolicy.BEST_EFFORT, DurabilityPolicy.VOLATILE
    return None


def choose(infos: list[Any], current: Choice, cfg: NodeConfig) -> tuple[Choice, list[str]]:
    """The subscription the publishers ``infos`` call for; also the foreign types seen on the topic."""
    by_type = {name: cls for cls, name in TYPE_NAMES.items()}
    ours = [i for i in infos if i.topic_type in by_type]
    foreign = sorted({i.topic_type for i in infos if i.topic_type not in by_type})
    msg_type = current.msg_type
    if cfg.compressed is CompressedMode.AUTO and ours:
        counts = {t: sum(i.topic_type == t for i in ours) for t in {i.topic_type for i in ours}}
        msg_type = by_type[max(sorted(counts), key=lambda t: counts[t])]
    fixed = explicit_qos(cfg.qos_image)
    if fixed is not None:
        return Choice(msg_type, *fixed), foreign
    matching = [i.qos_profile for i in ours if by_type[i.topic_type] is msg_type]
    return Choice(msg_type, *match_qos(matching, (current.reliability, current.durability))), foreign


QosPair = tuple[ReliabilityPolicy, DurabilityPolicy]


def match_qos(profiles: list[Any], current: QosPair) -> QosPair:
    """The (reliability, durability) that matches every publisher QoS in ``profiles``: reliable only
    when they all are, transient local only when they all are; ``current`` when there is none.
    """
    if not profiles:
        return current
    reliable = all(q.reliability == ReliabilityPolicy.RELIABLE for q in profiles)
    latched = all(q.durability == DurabilityPolicy.TRANSIENT_LOCAL for q in profiles)
    return (ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
            DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


def type_name(msg_type: type) -> str:
    """``std_msgs/msg/String`` for rclpy's ``std_msgs.msg.String`` (the graph's name of a type)."""
    return f"{msg_type.__module__.split('.', 1)[0]}/msg/{msg_type.__name__}"


class StatusTopic:
    """The SLAM status subscription; with ``qos_status: auto`` its QoS follows the publishers (as an image
    topic's does), so a best-effort status publisher matches. A switch creates the new subscription
    before the old one goes (one refresh later); a status both deliver meanwhile arrives twice, which
    the watchdog takes as the same state again.
    """

    def __init__(self, node: Any, topic: str, msg_type: type, kind: ImageQos, callback: Callable[[Any], None],
                 log: Callable[[str], None]) -> None:
        self.node, self.topic, self.msg_type, self.kind = node, topic, msg_type, kind
        self.callback, self.log = callback, log
        self.pair: QosPair = explicit_qos(kind) or (ReliabilityPolicy.RELIABLE, DurabilityPolicy.VOLATILE)
        self._retired: list[Any] = []
        self.sub = self._subscribe(self.pair)
        log(f"subscribed to {topic} as {msg_type.__name__}, {self.text()} (qos_status {kind.value})")

    def text(self) -> str:
        """The subscription's QoS in words."""
        return f"{self.pair[0].name.lower()}, {self.pair[1].name.lower()}"

    def _subscribe(self, pair: QosPair) -> Any:
        qos = qos_profile_sensor_data if self.kind is ImageQos.SENSOR_DATA else QoSProfile(
            depth=10, history=HistoryPolicy.KEEP_LAST, reliability=pair[0], durability=pair[1])
        return self.node.create_subscription(self.msg_type, self.topic, self.callback, qos,
                                             callback_group=MutuallyExclusiveCallbackGroup())

    def refresh(self) -> None:
        """Re-read the graph; switch the QoS when the publishers call for another (``auto`` only)."""
        for old in self._retired:
            self.node.destroy_subscription(old)
        self._retired.clear()
        if explicit_qos(self.kind) is not None:
            return
        infos = self.node.get_publishers_info_by_topic(self.node.resolve_topic_name(self.topic))
        wanted = match_qos([i.qos_profile for i in infos if i.topic_type == type_name(self.msg_type)], self.pair)
        if wanted == self.pair:
            return
        was, new_sub = self.text(), self._subscribe(wanted)
        self._retired.append(self.sub)
        self.sub, self.pair = new_sub, wanted
        self.log(f"{self.topic}: switched to {self.text()} (was {was}; publishers: {len(infos)})")

    def destroy(self) -> None:
        """Destroy the subscriptions."""
        for sub in [*self._retired, self.sub]:
            self.node.destroy_subscription(sub)
        self._retired.clear()


class ImageTopic:
    """The subscription of one image topic (see the module docstring)."""

    def __init__(self, node: Any, topic: str, cfg: NodeConfig, intake: FrameIntake, counters: InputCounters,
                 log: Callable[[str], None], warn: Callable[[str], None]) -> None:
        self.node, self.topic, self.cfg = node, topic, cfg
        self.intake, self.counters, self.log, self.warn = intake, counters, log, warn
        self.sequence = SequenceTracker()
        self.dedup = DuplicateWindow()
        self.thinner = RateThinner(cfg.max_frame_rate)
        self._dedup_until = 0.0
        self._retired: list[Any] = []  # old subscriptions, destroyed at the next refresh
        self._last_foreign_warn = -1e18
        start = Choice(guess_type(topic, cfg.compressed), *(explicit_qos(cfg.qos_image)
                       or (ReliabilityPolicy.RELIABLE, DurabilityPolicy.VOLATILE)))
        self.choice, self.sub = start, None
        self.refresh(initial=start)

    def qos(self, choice: Choice) -> QoSProfile:
        """The subscription's QoS profile for ``choice``."""
        if self.cfg.qos_image is ImageQos.SENSOR_DATA:
            return qos_profile_sensor_data
        return QoSProfile(depth=self.cfg.qos_depth, history=HistoryPolicy.KEEP_LAST,
                          reliability=choice.reliability, durability=choice.durability)

    def _subscribe(self, choice: Choice) -> Any:
        events = SubscriptionEventCallbacks(message_lost=self._on_lost)
        group = MutuallyExclusiveCallbackGroup()
        try:
            return self.node.create_subscription(choice.msg_type, self.topic, self._on_message, self.qos(choice),
                                                 callback_group=group, event_callbacks=events)
        except UnsupportedEventTypeError:  # a middleware without the sample-lost event: sequence gaps still count
            return self.node.create_subscription(choice.msg_type, self.topic, self._on_message, self.qos(choice),
                                                 callback_group=group)

    def refresh(self, initial: Choice | None = None) -> None:
        """Follow the graph: switch type / QoS without a gap; report foreign publishers."""
        for old in self._retired:
            self.node.destroy_subscription(old)
        self._retired.clear()
        infos = self.node.get_publishers_info_by_topic(self.node.resolve_topic_name(self.topic))
        wanted, foreign = choose(infos, initial or self.choice, self.cfg)
        if foreign:
            self._warn_foreign(f"{self.topic} has publishers of type {foreign}; expected sensor_msgs/msg/Image or "
                               f"CompressedImage (subscribed as {self.choice.msg_type.__name__}, waiting for one)")
        if self.sub is not None and wanted == self.choice:
            return  # nothing to change
        if self.sub is not None and wanted.msg_type is not self.choice.msg_type:
            # one participant cannot hold two subscriptions of different types on a topic, and rclpy
            # destroys one only once the executor lets go of it: the new one follows at the next
            # refresh. The old one could not match the other type's publishers: nothing is lost.
            self.node.destroy_subscription(self.sub)
            self.sub = None
            self.log(f"{self.topic}: publishers use {wanted.msg_type.__name__}, not {self.choice.msg_type.__name__}")
            self.choice = wanted
            return
        try:
            new_sub = self._subscribe(wanted)
        except Exception as exc:  # noqa: BLE001 - e.g. this process publishes another type on the topic: retry later
            self._warn_foreign(f"{self.topic}: cannot subscribe as {wanted.msg_type.__name__} yet ({exc})")
            return
        why = f"publishers: {len(infos)}" if infos else "no publisher yet"
        if self.sub is not None:  # same type, new QoS: the old one goes at the next refresh
            self._retired.append(self.sub)
            self._dedup_until = time.monotonic() + DEDUP_AFTER_SWITCH_S
            self.log(f"{self.topic}: switched to {wanted.text()} (was {self.choice.text()}; {why})")
        else:
            self.log(f"subscribed to {self.topic} as {wanted.text()} (qos_image {self.cfg.qos_image.value}; {why})")
        self.sub, self.choice = new_sub, wanted

    def _warn_foreign(self, text: str) -> None:
        if time.monotonic() - self._last_foreign_warn > WRONG_TYPE_WARN_EVERY_S:
            self._last_foreign_warn = time.monotonic()
            self.warn(text)

    def _on_message(self, msg: Any, info: Any) -> None:
        stamp = msg.header.stamp
        first = self.dedup.first_time((int(stamp.sec), int(stamp.nanosec)))  # remembered at all times
        if not first and time.monotonic() < self._dedup_until:
            return
        seq = _info_value(info, "publication_sequence_number")
        if seq is not None and self.sub is not None:
            gap = self.sequence.observe(seq, single_publisher=self.sub.get_publisher_count() == 1)
            self.counters.drop(DropReason.DDS_SEQUENCE_GAP, gap)
        self.thinner.max_hz = self.cfg.max_frame_rate  # a live parameter
        if self.thinner.admit(int(stamp.sec) + 1e-9 * int(stamp.nanosec)):
            self.intake.put(msg, self.topic)

    def _on_lost(self, status: Any) -> None:
        self.counters.drop(DropReason.DDS_SAMPLE_LOST, int(getattr(status, "total_count_change", 0)))

    def destroy(self) -> None:
        """Destroy every subscription of this topic."""
        for sub in [*self._retired, self.sub]:
            if sub is not None:
                self.node.destroy_subscription(sub)
        self._retired.clear()
        self.sub = None


def _info_value(info: Any, key: str) -> int | None:
    try:
        value = info[key] if isinstance(info, dict) else getattr(info, key)
    except (KeyError, AttributeError, TypeError):
        return None
    return int(value) if value is not None else None
