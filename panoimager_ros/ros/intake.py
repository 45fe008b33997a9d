"""From DDS callbacks to the keyframe buffer, off the executor (ROS-free).

The node's image callbacks only hand each message to :class:`FrameIntake` (a few
microseconds); decoding threads convert it (decode, pixel cap, downscale on arrival)
and offers it to :class:`~panoimager_ros.ros.logic.NodeCore`. Decoding (OpenCV) releases
the GIL, so the executor keeps answering services and publishing ``~/status`` while large
frames stream in. The queue is bounded: when it is full the oldest waiting frame is dropped
and counted (``drops.queue_full``).

:class:`SequenceTracker` turns the publication sequence numbers of the messages of one
topic into a count of frames DDS lost (``drops.dds_sequence_gap``).
"""

from __future__ import annotations

import collections
import os
import sys
import threading
from dataclasses import dataclass, field
from typing import Any

from panoimager_ros.ros.counters import DropReason

DECODE_NICENESS = 2  # decoding threads yield the CPU to the executor (services, ~/status)


def lower_thread_priority(niceness: int) -> None:
    """Raise the calling thread's niceness by ``niceness`` (Linux: threads are tasks); no-op elsewhere."""
    if not sys.platform.startswith("linux"):
        return
    try:
        tid = threading.get_native_id()
        os.setpriority(os.PRIO_PROCESS, tid, os.getpriority(os.PRIO_PROCESS, tid) + niceness)
    except OSError:
        pass


class FrameIntake:
    """A bounded hand-off queue with ``workers`` decoding threads feeding ``core.on_image_msg``.

    With several workers, frames decoded at the same time may reach the core out of order
    (by a frame or so); the keyframe buffer keeps frames by stamp, so that does not matter.
    """

    def __init__(self, core: Any, capacity: int, workers: int = 1, name: str = "panoimager-decode") -> None:
        self.core = core  # a NodeCore (or anything with on_image_msg(msg, topic) and counters)
        self.capacity = max(1, capacity)  # frames waiting for decoding
        self._queue: collections.deque[tuple[Any, str]] = collections.deque()
        self._cond = threading.Condition()
        self._busy = 0  # frames being decoded
        self._stopped = False
        self._threads = [threading.Thread(target=self._run, name=f"{name}-{i}", daemon=True)
                         for i in range(max(1, workers))]
        for t in self._threads:
            t.start()

    def put(self, msg: Any, topic: str) -> None:
        """Queue one message (never blocks); a full queue drops its oldest frame."""
        with self._cond:
            if self._stopped:
                return
            if len(self._queue) >= self.capacity:
                self._queue.popleft()
                self.core.counters.drop(DropReason.QUEUE_FULL)
            self._queue.append((msg, topic))
            self._cond.notify()

    def _run(self) -> None:
        lower_thread_priority(DECODE_NICENESS)
        while True:
            with self._cond:
                while not self._queue and not self._stopped:
                    self._cond.wait()
                if self._stopped:
                    return
                msg, topic = self._queue.popleft()
                self._busy += 1
            try:
                self.core.on_image_msg(msg, topic)  # never raises
            finally:
                with self._cond:
                    self._busy -= 1
                    self._cond.notify_all()

    def drain(self, timeout: float) -> bool:
        """Wait until every queued frame has been offered; True if the queue is empty and idle."""
        with self._cond:
            return self._cond.wait_for(lambda: not self._queue and not self._busy, timeout)

    def pending(self) -> int:
        """Frames waiting or being decoded."""
        with self._cond:
            return len(self._queue) + self._busy

    def stop(self, timeout: float = 5.0) -> None:
        """Stop the decoding threads (waiting frames are dropped), waiting up to ``timeout`` s."""
        with self._cond:
            self._stopped = True
            self._queue.clear()
            self._cond.notify_all()
        for t in self._threads:
            t.join(timeout)


RESTART_GAP = 256  # a sequence number this far below the last one means the publisher restarted


@dataclass
class SequenceTracker:
    """Counts publication sequence numbers skipped on one topic (meaningful with one publisher).

    A number at or below the last one seen (a duplicate while subscriptions are switched) is
    not a loss; one far below it (a restarted publisher) starts the count again from there.
    """

    last: int | None = None  # the highest sequence number seen since the last restart
    lost: int = 0  # numbers skipped so far
    _lock: threading.Lock = field(default_factory=threading.Lock)

    def observe(self, seq: int, single_publisher: bool = True) -> int:
        """Record ``seq``; returns how many numbers it skipped (0 unless one publisher and a gap)."""
        if seq <= 0 or seq >= (1 << 63):  # 0 / max: the middleware does not report sequence numbers
            return 0
        with self._lock:
            last = self.last
            if last is None or seq < last - RESTART_GAP:  # the first message, or a restarted publisher
                self.last = seq
                return 0
            if seq <= last:  # a duplicate (switching subscriptions) or reordered
                return 0
            self.last = seq
            if not single_publisher:
                return 0
            self.lost += seq - last - 1
            return seq - last - 1


@dataclass
class DuplicateWindow:
    """Recent header stamps of one topic: drops the copies two overlapping subscriptions deliver."""

    size: int = 64  # stamps remembered
    _seen: collections.OrderedDict = field(default_factory=collections.OrderedDict)
    _lock: threading.Lock = field(default_factory=threading.Lock)

    def first_time(self, key: tuple[int, int]) -> bool:
        """True the first time ``key`` ((sec, nanosec) of the header stamp) is seen."""
        with self._lock:
            if key in self._seen:
                return False
            self._seen[key] = None
            while len(self._seen) > self.size:
                self._seen.popitem(last=False)
            return True


@dataclass
class RateThinner:
    """Lets through at most ``max_hz`` frames per second of one topic, by header stamp (0 = all).

    Keyframe selection needs a frame every few degrees of motion, not every frame of a 30 Hz
    camera: thinning before decoding bounds the decoding work by ``max_hz``, whatever the
    camera rate. A frame passes when its stamp is at least 0.9 / ``max_hz`` after the last
    one passed (the slack keeps a camera at exactly ``max_hz`` whole under stamp jitter); a
    stamp going backwards (a looping bag) passes and restarts the count.
    """

    max_hz: float = 0.0  # frames per second let through (0 = every frame)
    passed: int = 0  # frames let through
    thinned: int = 0  # frames held back (not a loss: there was a fresher candidate)
    _last: float | None = None
    _lock: threading.Lock = field(default_factory=threading.Lock)

    def admit(self, stamp_s: float) -> bool:
        """True if a frame stamped ``stamp_s`` is within the rate cap (False: thinned, and counted)."""
        with self._lock:
            if self.max_hz > 0 and self._last is not None and 0 <= stamp_s - self._last < 0.9 / self.max_hz:
                self.thinned += 1
                return False
            self._last = stamp_s
            self.passed += 1
            return True
