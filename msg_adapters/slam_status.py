"""Interpret a SLAM system's health messages, and a watchdog for silent failures.

Kinds of status message (:class:`SlamStatusType`):

* STRING (std_msgs/String): a tracking state name; names in ``failure_states`` mean failure
  (ORB-SLAM3 style ``NOT_INITIALIZED`` / ``INITIALIZING`` / ``LOST``);
* BOOL (std_msgs/Bool): true = tracking OK;
* ODOMETRY (nav_msgs/Odometry): a null pose (quaternion all zeros) or a pose covariance
  diagonal >= 9999 means lost (rtabmap's convention);
* DIAGNOSTICS (diagnostic_msgs/DiagnosticArray): level ERROR (2) or STALE (3) on the named
  status (or on any status when no name is given) means failure.

Some systems (stella_vslam) signal failure only by going silent; :class:`SlamWatchdog` turns
"no OK status for ``timeout_s`` while panoramas keep arriving" into a failure. It is a pure
state machine fed with explicit times (seconds), so it is tested without sleeping.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence
from typing import Any

from msg_adapters._ros import msg_type_name
from msg_adapters.errors import AdapterConfigError, MessageError

__all__ = ["SlamStatusType", "SlamState", "FailureReason", "interpret_status", "SlamWatchdog", "msg_type_name",
           "DEFAULT_FAILURE_STATES", "LOST_COVARIANCE"]

DEFAULT_FAILURE_STATES: tuple[str, ...] = ("NOT_INITIALIZED", "INITIALIZING", "LOST")
LOST_COVARIANCE = 9999.0  # rtabmap publishes this variance on the diagonal when odometry is lost
_DIAG_ERROR, _DIAG_STALE = 2, 3


class SlamStatusType(enum.Enum):
    """Message kind of the SLAM health topic."""

    STRING = "string"  # std_msgs/String tracking state
    BOOL = "bool"  # std_msgs/Bool, true = OK
    ODOMETRY = "odometry"  # nav_msgs/Odometry, null pose / huge covariance = lost
    DIAGNOSTICS = "diagnostics"  # diagnostic_msgs/DiagnosticArray


class SlamState(enum.Enum):
    """Tracking state read from one SLAM status message."""

    OK = "ok"  # tracking
    FAILED = "failed"  # the SLAM system says it is lost / not initialised
    UNKNOWN = "unknown"  # the message says nothing about tracking (empty string, missing status)


class FailureReason(enum.Enum):
    """Why the watchdog says SLAM has failed."""

    NONE = "none"  # not failed
    REPORTED = "reported"  # the latest status was FAILED
    SILENT = "silent"  # no status at all for timeout_s while panoramas arrive
    NO_VALID_STATUS = "no_valid_status"  # statuses arrive, but none OK for timeout_s


def _string_state(msg: Any, failure_states: Sequence[str]) -> SlamState:
    text = str(msg.data).strip().upper()
    if not text:
        return SlamState.UNKNOWN
    return SlamState.FAILED if text in {s.strip().upper() for s in failure_states} else SlamState.OK


def _odometry_state(msg: Any) -> SlamState:
    pwc = msg.pose
    q = pwc.pose.orientation
    quat = [float(q.x), float(q.y), float(q.z), float(q.w)]
    if not all(math.isfinite(v) for v in quat) or all(v == 0.0 for v in quat):
        return SlamState.FAILED
    cov = [float(c) for c in pwc.covariance]
    diag = [cov[i * 7] for i in range(6)] if len(cov) >= 36 else []
    if any(not math.isfinite(d) or d >= LOST_COVARIANCE for d in diag):
        return SlamState.FAILED
    return SlamState.OK


def _level(raw: Any) -> int:
    """DiagnosticStatus.level: bytes of length 1 in rclpy, int in rosbags."""
    if isinstance(raw, (bytes, bytearray)):
        return raw[0] if raw else 0
    return int(raw)


def _diagnostics_state(msg: Any, name: str | None) -> SlamState:
    statuses = [s for s in msg.status if name is None or s.name == name or name in s.name]
    if not statuses:
        return SlamState.UNKNOWN
    worst = max(_level(s.level) for s in statuses)
    return SlamState.FAILED if worst in (_DIAG_ERROR, _DIAG_STALE) else SlamState.OK


def interpret_status(msg: Any, kind: SlamStatusType, failure_states: Sequence[str] = DEFAULT_FAILURE_STATES,
                     diagnostic_name: str | None = None) -> SlamState:
    """SLAM status message of ``kind`` (rclpy or rosbags class) -> :class:`SlamState`.

    Args:
        msg: the status message.
        kind: which message kind it is.
        failure_states: STRING only, state names (case-insensitive) that mean failure.
        diagnostic_name: DIAGNOSTICS only, the status to watch (exact name or a substring of it,
            e.g. ``"rtabmap"``); None watches the worst of all statuses.
    """
    try:
        if kind is SlamStatusType.STRING:
            return _string_state(msg, failure_states)
        if kind is SlamStatusType.BOOL:
            return SlamState.OK if bool(msg.data) else SlamState.FAILED
        if kind is SlamStatusType.ODOMETRY:
            return _odometry_state(msg)
        if kind is SlamStatusType.DIAGNOSTICS:
            return _diagnostics_state(msg, diagnostic_name)
    except AttributeError as exc:
        raise MessageError(f"SLAM status message {type(msg).__name__}",
                         f"a message matching status kind {kind.value} ({exc})") from exc
    raise AdapterConfigError("slam_status_type",
                             f"unknown kind {kind!r}; expected one of {[k.value for k in SlamStatusType]}")


class SlamWatchdog:
    """Decides whether SLAM has failed, from status states and panorama arrivals (times in seconds).

    Failure when the latest status is FAILED, or when panoramas arrive but no OK status came for
    ``timeout_s`` seconds (since the last OK, or since the first panorama if none was OK yet).
    Without panoramas after the last OK, silence is not a failure (nothing is being mapped).
    A time earlier than the last one seen (a looping bag) resets the watchdog.
    """

    def __init__(self, timeout_s: float) -> None:
        if not (timeout_s > 0 and math.isfinite(timeout_s)):
            raise AdapterConfigError("slam_timeout_s", f"must be a finite number > 0, got {timeout_s}")
        self.timeout_s = float(timeout_s)
        self.reset()

    def reset(self) -> None:
        """Forget every event."""
        self.last_state: SlamState | None = None  # latest state received
        self.last_status_t: float | None = None  # time of the latest status of any state
        self.last_ok_t: float | None = None  # time of the latest OK status
        self.first_panorama_t: float | None = None  # first panorama since the last reset
        self.last_panorama_t: float | None = None  # latest panorama
        self._latest_t = -math.inf

    def _advance(self, t: float) -> None:
        if t < self._latest_t:
            self.reset()
        self._latest_t = t

    def on_status(self, state: SlamState, t: float) -> None:
        """Record a status message's state at time ``t`` (seconds)."""
        self._advance(t)
        self.last_state = state
        self.last_status_t = t
        if state is SlamState.OK:
            self.last_ok_t = t

    def on_panorama(self, t: float) -> None:
        """Record a panorama's arrival at time ``t`` (seconds)."""
        self._advance(t)
        if self.first_panorama_t is None:
            self.first_panorama_t = t
        self.last_panorama_t = t

    def reason(self, t: float) -> FailureReason:
        """Why SLAM counts as failed at time ``t`` (``FailureReason.NONE`` if it does not)."""
        if self.last_state is SlamState.FAILED:
            return FailureReason.REPORTED
        if self.last_panorama_t is None or self.first_panorama_t is None:
            return FailureReason.NONE
        if self.last_ok_t is None:
            silent_for = t - self.first_panorama_t
        elif self.last_panorama_t > self.last_ok_t:
            silent_for = t - self.last_ok_t
        else:
            return FailureReason.NONE
        if silent_for < self.timeout_s:
            return FailureReason.NONE
        recent_status = self.last_status_t is not None and t - self.last_status_t < self.timeout_s
        return FailureReason.NO_VALID_STATUS if recent_status else FailureReason.SILENT

    def failed(self, t: float) -> bool:
        """True when SLAM counts as failed at time ``t``."""
        return self.reason(t) is not FailureReason.NONE
