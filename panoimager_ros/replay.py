"""Replay a rosbag2 bag (mcap or sqlite3) into ROS 2, or straight into a Python sink.

* :class:`BagReplayer` reads a bag with rosbags' AnyReader and iterates
  :class:`BagRecord` (topic, msgtype, raw CDR, stamp_ns) in time order, with a topic subset,
  a start offset, a playback rate (1.0 real time, 0 as fast as possible) and looping.
* :func:`replay_direct` feeds deserialized (rosbags) messages to a :class:`ReplaySink`
  without DDS: deterministic, for tests and for the node's offline mode.
* :func:`replay_to_ros` / :func:`main` (``panoimager_replay``) publish the raw CDR bytes with
  rclpy publishers of the recorded type (``sensor_msgs/msg/Image`` -> ``sensor_msgs.msg.Image``),
  optionally with ``/clock``. rclpy is imported only there (lazily), so direct mode runs without it.

Stamps are the bag's recording times (log time), in nanoseconds or seconds as named.
"""

from __future__ import annotations

import argparse
import itertools
import signal
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterator, NamedTuple, Optional, Protocol, Sequence

from panoimager_ros.cli_checks import OneLineParser
from panoimager_ros.errors import ConfigError, InputError
from panoimager_ros.replay_checks import publishable_topics

CLOCK_TOPIC = "/clock"
CLOCK_TYPE = "rosgraph_msgs/msg/Clock"


@dataclass
class ReplayConfig:
    topics: tuple[str, ...] = ()  # topics to replay; empty = every topic of the bag
    rate: float = 1.0  # playback speed factor: 1.0 real time, 2.0 twice as fast, 0 = as fast as possible
    loop: bool = False  # start again from start_offset_s at the end of the bag
    start_offset_s: float = 0.0  # skip this many seconds from the start of the bag
    publish_clock: bool = False  # ROS only: publish rosgraph_msgs/Clock on /clock before each message
    wait_for_subscribers_s: float = 0.0  # ROS only: wait up to this long for every topic to have a subscriber
    qos_depth: int = 100  # ROS only: reliable keep-last history depth of each publisher
    latched_topics: tuple[str, ...] = ("/tf_static",)  # ROS only: topics published TRANSIENT_LOCAL (latched)
    progress_every_s: float = 2.0  # CLI: wall seconds between progress lines (0 = none)

    def validate(self) -> None:
        if not self.rate >= 0:
            raise ConfigError("rate", f"must be >= 0 (0 = as fast as possible), got {self.rate}")
        if not self.start_offset_s >= 0:
            raise ConfigError("start_offset_s", f"must be >= 0 seconds, got {self.start_offset_s}")
        if self.qos_depth < 1:
            raise ConfigError("qos_depth", f"must be >= 1, got {self.qos_depth}")
        if not self.wait_for_subscribers_s >= 0:
            raise ConfigError("wait_for_subscribers_s", f"must be >= 0 seconds, got {self.wait_for_subscribers_s}")


class BagRecord(NamedTuple):
    topic: str  # e.g. "/camera/image"
    msgtype: str  # e.g. "sensor_msgs/msg/Image"
    rawdata: bytes  # CDR bytes with encapsulation header, as recorded
    stamp_ns: int  # recording (log) time in nanoseconds


class ReplaySink(Protocol):
    """Receiver of :func:`replay_direct` (the node implements it)."""

    def on_message(self, topic: str, msgtype: str, msg: Any, stamp_s: float) -> None: ...


def resolve_bag_path(bag: str | Path) -> Path:
    """A bag directory (metadata.yaml), a .mcap / .db3 file, or a directory holding one such file."""
    path = Path(bag)
    if not path.exists():
        raise InputError(f"bag '{bag}'", "an existing rosbag2 directory or .mcap / .db3 file")
    if path.is_file():
        if path.suffix not in (".mcap", ".db3"):
            raise InputError(f"bag '{bag}'", "a .mcap or .db3 file (or a rosbag2 directory)")
        return path
    if (path / "metadata.yaml").exists():
        return path
    files = sorted([*path.glob("*.mcap"), *path.glob("*.db3")])
    if len(files) != 1:
        raise InputError(f"bag directory '{bag}'",
                         f"a metadata.yaml or exactly one .mcap / .db3 file (found {len(files)})")
    return files[0]


class Pacer:
    """Sleeps so that bag time advances ``rate`` times faster than wall time (rate 0: no waiting)."""

    def __init__(self, rate: float, stop: Optional[threading.Event] = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.rate = rate  # playback speed factor
        self.stop = stop if stop is not None else threading.Event()  # set to interrupt waiting
        self.clock = clock  # wall clock (seconds)
        self._origin: Optional[tuple[float, int]] = None  # (wall s, bag ns) of the first record

    def reset(self) -> None:
        """Forget the time origin (the next record plays at once)."""
        self._origin = None

    def wait_until(self, stamp_ns: int) -> bool:
        """Wait for the wall time of ``stamp_ns``; False when stopped."""
        if self.stop.is_set():
            return False
        if self.rate <= 0:
            return True
        if self._origin is None:
            self._origin = (self.clock(), stamp_ns)
            return True
        wall0, bag0 = self._origin
        delay = wall0 + (stamp_ns - bag0) * 1e-9 / self.rate - self.clock()
        if delay > 0:
            return not self.stop.wait(delay)
        return True


class BagReplayer:
    """Time-ordered access to one rosbag2 bag (mcap or sqlite3) through rosbags' AnyReader.

    Use as a context manager: ``with BagReplayer(path, cfg) as bag: for rec in bag: ...``.
    """

    def __init__(self, bag: str | Path, config: Optional[ReplayConfig] = None) -> None:
        self.config = config if config is not None else ReplayConfig()
        self.config.validate()
        self.path = resolve_bag_path(bag)
        self._reader: Any = None

    # ------------------------------------------------------------- open / close
    def open(self) -> "BagReplayer":
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore

        reader = AnyReader([self.path], default_typestore=get_typestore(Stores.ROS2_JAZZY))
        try:
            reader.open()
        except Exception as exc:  # rosbags raises several reader error types
            raise InputError(f"bag '{self.path}'", f"a readable rosbag2 bag ({exc})") from exc
        self._reader = reader
        available = sorted(self.all_topics)
        unknown = [t for t in self.config.topics if t not in available]
        if unknown:
            self.close()
            raise InputError(f"topics {unknown}", f"topics of the bag {available}")
        return self

    def close(self) -> None:
        if self._reader is not None:
            self._reader.close()
            self._reader = None

    def __enter__(self) -> "BagReplayer":
        return self.open() if self._reader is None else self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    @property
    def reader(self) -> Any:
        if self._reader is None:
            raise InputError(f"bag '{self.path}'", "an opened BagReplayer (use open() or a with block)")
        return self._reader

    # ------------------------------------------------------------------- queries
    @property
    def all_topics(self) -> dict[str, str]:
        """Every topic of the bag -> its message type."""
        return {c.topic: c.msgtype for c in self.reader.connections}

    @property
    def topics(self) -> dict[str, str]:
        """The selected topics -> message type."""
        chosen = set(self.config.topics)
        return {t: m for t, m in self.all_topics.items() if not chosen or t in chosen}

    @property
    def start_ns(self) -> int:
        return int(self.reader.start_time)

    @property
    def end_ns(self) -> int:
        return int(self.reader.end_time)

    def message_count(self) -> int:
        """Messages on the selected topics (whole bag, ignoring the start offset)."""
        return sum(c.msgcount for c in self.reader.connections if c.topic in self.topics)

    # ----------------------------------------------------------------- iteration
    def records_once(self) -> Iterator[BagRecord]:
        """One pass over the selected topics from the start offset, in time order."""
        conns = [c for c in self.reader.connections if c.topic in self.topics]
        if not conns:
            return
        start = self.start_ns + int(round(self.config.start_offset_s * 1e9))
        for conn, stamp_ns, raw in self.reader.messages(connections=conns, start=start):
            yield BagRecord(conn.topic, conn.msgtype, bytes(raw), int(stamp_ns))

    def __iter__(self) -> Iterator[BagRecord]:
        """All passes (one, or endless with ``loop``), without pacing."""
        for _ in itertools.count():
            n = 0
            for rec in self.records_once():
                n += 1
                yield rec
            if not self.config.loop or n == 0:
                return

    def play(self, stop: Optional[threading.Event] = None,
             clock: Callable[[], float] = time.monotonic) -> Iterator[BagRecord]:
        """Like ``iter(self)`` but paced at ``config.rate``; ends early when ``stop`` is set."""
        pacer = Pacer(self.config.rate, stop, clock)
        last_ns: Optional[int] = None
        for rec in self:
            if last_ns is not None and rec.stamp_ns < last_ns:
                pacer.reset()  # a new loop pass
            last_ns = rec.stamp_ns
            if not pacer.wait_until(rec.stamp_ns):
                return
            yield rec

    def deserialize(self, rec: BagRecord) -> Any:
        """Raw CDR -> rosbags message (types from the bag, else the Jazzy typestore)."""
        return self.reader.deserialize(rec.rawdata, rec.msgtype)


def replay_direct(bag: str | Path, sink: ReplaySink, config: Optional[ReplayConfig] = None,
                  stop: Optional[threading.Event] = None) -> int:
    """Deliver the bag's messages (rosbags classes) to ``sink`` in time order; returns the count.

    Without ``config`` it runs as fast as possible (rate 0), one pass.
    """
    cfg = config if config is not None else ReplayConfig(rate=0.0)
    count = 0
    with BagReplayer(bag, cfg) as replayer:
        for rec in replayer.play(stop):
            sink.on_message(rec.topic, rec.msgtype, replayer.deserialize(rec), rec.stamp_ns * 1e-9)
            count += 1
    return count


# --------------------------------------------------------------------- ROS 2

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
            except InputError as exc:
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


def replay_to_ros(node: Any, replayer: BagReplayer, stop: Optional[threading.Event] = None,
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


def parse_args(argv: Optional[Sequence[str]] = None) -> tuple[Path, ReplayConfig, bool]:
    """CLI arguments -> (bag path, config, list_only)."""
    p = OneLineParser(prog="panoimager_replay", description="Replay a rosbag2 bag (mcap / sqlite3).")
    p.add_argument("bag", help="bag directory, .mcap or .db3 file")
    p.add_argument("--topics", nargs="+", default=[], help="topics to replay (default: all)")
    p.add_argument("--rate", type=float, default=1.0, help="speed factor; 0 = as fast as possible")
    p.add_argument("--loop", action="store_true", help="replay forever")
    p.add_argument("--start-offset", type=float, default=0.0, help="seconds to skip from the bag start")
    p.add_argument("--clock", action="store_true", help="publish /clock (rosgraph_msgs/msg/Clock)")
    p.add_argument("--wait-for-subscribers", type=float, default=0.0, metavar="SEC",
                   help="wait up to SEC for every topic to have a subscriber before publishing")
    p.add_argument("--qos-depth", type=int, default=100, help="reliable keep-last depth")
    p.add_argument("--progress", type=float, default=2.0, metavar="SEC", help="seconds between progress lines")
    p.add_argument("--list", action="store_true", help="print the topics and exit")
    a = p.parse_args(argv)
    cfg = ReplayConfig(topics=tuple(a.topics), rate=a.rate, loop=a.loop, start_offset_s=a.start_offset,
                       publish_clock=a.clock, wait_for_subscribers_s=a.wait_for_subscribers,
                       qos_depth=a.qos_depth, progress_every_s=a.progress)
    return Path(a.bag), cfg, a.list


def main(argv: Optional[Sequence[str]] = None) -> int:
    """``panoimager_replay BAG [--topics ...] [--rate R] [--loop] [--start-offset S] [--clock]``."""
    bag, cfg, list_only = parse_args(argv)
    try:
        replayer = BagReplayer(bag, cfg).open()
    except (InputError, ConfigError) as exc:
        print(f"panoimager_replay: {exc}", file=sys.stderr)
        return 2
    with replayer:
        if list_only:
            for topic, msgtype in sorted(replayer.topics.items()):
                print(f"{topic}\t{msgtype}")
            return 0
        ok, skipped = publishable_topics(replayer.topics)
        if not ok:
            print(f"panoimager_replay: bag '{replayer.path}': no topic can be published ({'; '.join(skipped)})",
                  file=sys.stderr)
            return 2
        for reason in skipped:
            print(f"[panoimager_replay] skipping {reason}", flush=True)
        return _run_ros(replayer)


def _stop_on_signals(stop: threading.Event) -> Callable[[], None]:
    """SIGINT/SIGTERM set ``stop``, so the replay loop ends between messages; a second one interrupts hard.

    rclpy's own SIGINT handler is not used: it shuts the context down at once, and a publish then in
    flight fails with an RCLError traceback. Returns a function that restores the previous handlers."""
    previous = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}

    def on_signal(_signum: int, _frame: Any) -> None:
        stop.set()
        signal.signal(signal.SIGINT, signal.default_int_handler)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)

    def restore() -> None:
        for sig, handler in previous.items():
            signal.signal(sig, handler)

    for sig in previous:
        signal.signal(sig, on_signal)
    return restore


def _run_ros(replayer: BagReplayer) -> int:
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.signals import SignalHandlerOptions

    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    stop = threading.Event()
    restore = _stop_on_signals(stop)
    node = None
    count = 0
    try:
        node = rclpy.create_node("panoimager_replay")
        print(f"[panoimager_replay] {replayer.path}: {len(replayer.topics)} topics, "
              f"{replayer.message_count()} messages, rate {replayer.config.rate}", flush=True)
        count = replay_to_ros(node, replayer, stop=stop, log=lambda s: print(s, flush=True))
        print(f"[panoimager_replay] {'interrupted' if stop.is_set() else 'done'}: {count} messages published",
              flush=True)
    except (KeyboardInterrupt, ExternalShutdownException):
        print("[panoimager_replay] interrupted", flush=True)
    except InputError as exc:
        print(f"panoimager_replay: {exc}", file=sys.stderr)
        return 2
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
        restore()
    return 0


if __name__ == "__main__":
    sys.exit(main())
