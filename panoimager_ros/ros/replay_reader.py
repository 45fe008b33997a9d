"""Read a rosbag2 bag (mcap or sqlite3) in time order, or replay it straight into a Python sink.

* :class:`BagReplayer` reads a bag with rosbags' AnyReader and iterates
  :class:`BagRecord` (topic, msgtype, raw CDR, stamp_ns) in time order, with a topic subset,
  a start offset, a playback rate (1.0 real time, 0 as fast as possible) and looping.
* :func:`replay_direct` feeds deserialized (rosbags) messages to a :class:`ReplaySink`
  without DDS: deterministic, for tests and for the node's offline mode.

Publishing onto ROS 2 topics is replay_publish.py, the ``panoimager_replay`` command replay_cli.py.
Stamps are the bag's recording times (log time), in nanoseconds or seconds as named.
"""

from __future__ import annotations

import itertools
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple, Protocol

from panoimager_ros.core.errors import ConfigError, InputError


@dataclass
class ReplayConfig:
    """What and how fast to replay."""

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
        """Raise ConfigError naming the first out-of-range setting."""
        if not self.rate >= 0:
            raise ConfigError("rate", f"must be >= 0 (0 = as fast as possible), got {self.rate}")
        if not self.start_offset_s >= 0:
            raise ConfigError("start_offset_s", f"must be >= 0 seconds, got {self.start_offset_s}")
        if self.qos_depth < 1:
            raise ConfigError("qos_depth", f"must be >= 1, got {self.qos_depth}")
        if not self.wait_for_subscribers_s >= 0:
            raise ConfigError("wait_for_subscribers_s", f"must be >= 0 seconds, got {self.wait_for_subscribers_s}")


class BagRecord(NamedTuple):
    """One bag message as recorded."""

    topic: str  # e.g. "/camera/image"
    msgtype: str  # e.g. "sensor_msgs/msg/Image"
    rawdata: bytes  # CDR bytes with encapsulation header, as recorded
    stamp_ns: int  # recording (log) time in nanoseconds


class ReplaySink(Protocol):
    """Receiver of :func:`replay_direct` (the node implements it)."""

    def on_message(self, topic: str, msgtype: str, msg: Any, stamp_s: float) -> None:
        """Receive one deserialized message at bag time ``stamp_s``."""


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

    def __init__(self, rate: float, stop: threading.Event | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.rate = rate  # playback speed factor
        self.stop = stop if stop is not None else threading.Event()  # set to interrupt waiting
        self.clock = clock  # wall clock (seconds)
        self._origin: tuple[float, int] | None = None  # (wall s, bag ns) of the first record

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

    def __init__(self, bag: str | Path, config: ReplayConfig | None = None) -> None:
        self.config = config if config is not None else ReplayConfig()
        self.config.validate()
        self.path = resolve_bag_path(bag)
        self._reader: Any = None

    # ------------------------------------------------------------- open / close
    def open(self) -> BagReplayer:
        """Open the bag (InputError if it is unreadable or lacks a requested topic); returns self."""
        from panoimager_ros.io.bag_io import open_bag

        reader = open_bag(self.path, f"bag '{self.path}'")
        self._reader = reader
        available = sorted(self.all_topics)
        unknown = [t for t in self.config.topics if t not in available]
        if unknown:
            self.close()
            raise InputError(f"topics {unknown}", f"topics of the bag {available}")
        return self

    def close(self) -> None:
        """Close the bag."""
        if self._reader is not None:
            self._reader.close()
            self._reader = None

    def __enter__(self) -> BagReplayer:
        return self.open() if self._reader is None else self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    @property
    def reader(self) -> Any:
        """The opened rosbags reader (InputError if the replayer is not open)."""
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
        """Log time of the bag's first message, ns."""
        return int(self.reader.start_time)

    @property
    def end_ns(self) -> int:
        """Log time of the bag's last message, ns."""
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

    def play(self, stop: threading.Event | None = None,
             clock: Callable[[], float] = time.monotonic) -> Iterator[BagRecord]:
        """Like ``iter(self)`` but paced at ``config.rate``; ends early when ``stop`` is set."""
        pacer = Pacer(self.config.rate, stop, clock)
        last_ns: int | None = None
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


def replay_direct(bag: str | Path, sink: ReplaySink, config: ReplayConfig | None = None,
                  stop: threading.Event | None = None) -> int:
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
