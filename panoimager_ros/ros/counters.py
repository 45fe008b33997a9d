"""Counters of the node's input losses (ROS-free): rejected messages and dropped frames, per reason.

* A *rejected* message was received but is unusable (undecodable, not ERP, too large...).
  Each reason warns at most once per ``warn_every_s`` (with the count it left out), and the
  text it echoes is truncated to ``MAX_ECHO`` characters.
* A *dropped* frame was (or must have been) sent but never reached the keyframe buffer:
  lost by DDS (publication sequence gaps, or the middleware's sample-lost event), pushed
  out of the full decoding queue, or arriving while a job runs.

``dropped`` in ``~/status`` is the sum over the reasons, counting the DDS losses once: the
larger of the sequence-gap count and the sample-lost count (both see the same losses).
"""

from __future__ import annotations

import enum
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

MAX_ECHO = 300  # characters of a rejected message's error text kept in logs and last_error


class RejectReason(enum.Enum):
    """Why an input message was rejected."""

    MALFORMED = "malformed"  # fields inconsistent, unsupported encoding or codec, undecodable data
    TOO_LARGE = "too_large"  # more pixels than max_decoded_pixels (a decompression bomb, say)
    NOT_ERP = "not_erp"  # decoded, but not an (H, 2H, 3) equirectangular RGB panorama
    BUFFER = "buffer"  # the keyframe buffer refused it
    STATUS = "status"  # an unusable SLAM status message


class DropReason(enum.Enum):
    """Why a frame was lost before the keyframe buffer."""

    DDS_SEQUENCE_GAP = "dds_sequence_gap"  # publication sequence numbers skipped (one publisher)
    DDS_SAMPLE_LOST = "dds_sample_lost"  # the middleware's sample-lost event
    QUEUE_FULL = "queue_full"  # the decoding queue was full: the oldest waiting frame went
    JOB_RUNNING = "job_running"  # arrived while a job ran (by design: not buffered)


def truncate(text: str, limit: int = MAX_ECHO) -> str:
    """``text`` cut to ``limit`` characters, saying how much was cut."""
    return text if len(text) <= limit else f"{text[:limit]}... ({len(text) - limit} more characters)"


@dataclass
class InputCounters:
    """Thread-safe counts of rejected messages and dropped frames, with throttled warnings."""

    warn: Callable[[str], None] = print  # where throttled warnings go
    warn_every_s: float = 5.0  # at most one warning per reason per this many seconds
    clock: Callable[[], float] = time.monotonic
    rejects: dict[RejectReason, int] = field(default_factory=dict)
    drops: dict[DropReason, int] = field(default_factory=dict)
    last_error: str = ""  # the latest rejection (truncated)
    _last_warn: dict[RejectReason, float] = field(default_factory=dict)
    _unwarned: dict[RejectReason, int] = field(default_factory=dict)
    _lock: threading.Lock = field(default_factory=threading.Lock)

    def reject(self, reason: RejectReason, text: str) -> None:
        """Count one rejected message and warn (throttled per reason)."""
        text = truncate(text)
        with self._lock:
            self.rejects[reason] = self.rejects.get(reason, 0) + 1
            self.last_error = text
            now = self.clock()
            if now - self._last_warn.get(reason, -1e18) < self.warn_every_s:
                self._unwarned[reason] = self._unwarned.get(reason, 0) + 1
                return
            skipped = self._unwarned.pop(reason, 0)
            self._last_warn[reason] = now
        more = f" ({skipped} more {reason.value} rejections since the last warning)" if skipped else ""
        self.warn(f"rejected message ({reason.value}): {text}{more}")

    def drop(self, reason: DropReason, count: int = 1) -> None:
        """Count ``count`` lost frames of ``reason``."""
        if count <= 0:
            return
        with self._lock:
            self.drops[reason] = self.drops.get(reason, 0) + count

    @property
    def rejected(self) -> int:
        """Rejected messages, all reasons."""
        return sum(self.rejects.values())

    @property
    def dropped(self) -> int:
        """Frames lost, the DDS losses counted once (see the module docstring)."""
        d = self.drops
        dds = max(d.get(DropReason.DDS_SEQUENCE_GAP, 0), d.get(DropReason.DDS_SAMPLE_LOST, 0))
        return dds + d.get(DropReason.QUEUE_FULL, 0) + d.get(DropReason.JOB_RUNNING, 0)

    def status(self) -> dict[str, dict[str, int]]:
        """The counts by reason, for ``~/status``."""
        with self._lock:
            return {"drops": {r.value: n for r, n in sorted(self.drops.items(), key=lambda x: x[0].value)},
                    "rejects": {r.value: n for r, n in sorted(self.rejects.items(), key=lambda x: x[0].value)}}
