"""The node's logic, free of rclpy: keyframe buffer, SLAM failure trigger, background jobs.

:class:`NodeCore` is driven by the ROS node's callbacks (or directly by the bag
replayer's direct mode, for fast deterministic tests). It never blocks a
callback: frames are converted and offered to a bounded keyframe buffer, and a
job runs the pipeline in a worker thread. While a job runs, new frames are
counted and dropped, not queued.
"""

from __future__ import annotations

import enum
import json
import threading
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from msg_adapters.image import IMAGE_TYPES, ImageTooLargeError, msg_to_numpy
from msg_adapters.slam_status import SlamWatchdog, interpret_status
from panoimager_ros.core.errors import CancelledError, InputError, PanoImagerError
from panoimager_ros.core.keyframes import KeyframeBuffer
from panoimager_ros.core.types import CancelToken, Panorama
from panoimager_ros.geometry.erp import check_erp_shape
from panoimager_ros.ros.config import NodeConfig, TriggerPolicy, root_topic
from panoimager_ros.ros.counters import DropReason, InputCounters, RejectReason, truncate

SHUTDOWN_GRACE_S = 3.0  # at shutdown, a job process still running this long after the cancel is terminated


class CoreState(enum.Enum):
    """State of the node, as ``~/status`` reports it."""

    IDLE = "idle"  # nothing buffered
    BUFFERING = "buffering"  # collecting keyframes
    WAITING_FOR_SLAM = "waiting_for_slam"  # buffer full, SLAM fine (on_failure policy)
    RUNNING = "running"  # a job is running (status adds :stage:fraction)
    DONE = "done"  # the last job finished
    DEGRADED = "degraded"  # the last job finished with warnings (status adds :first warning)
    FAILED = "failed"  # the last job failed (status adds :reason)
    CANCELLED = "cancelled"  # the last job was cancelled


# the outcome of the last job stays on ~/status until the next job starts
TERMINAL_STATES = (CoreState.DONE, CoreState.DEGRADED, CoreState.FAILED, CoreState.CANCELLED)


@dataclass
class JobOutcome:
    """How a job ended."""

    job_id: int
    out_dir: Path
    state: CoreState  # DONE, DEGRADED, FAILED or CANCELLED
    result: Any = None  # pipeline.PipelineResult when DONE
    error: str = ""


@dataclass
class _Job:
    job_id: int
    cancel: CancelToken
    thread: threading.Thread
    stage: str = "starting"
    fraction: float = 0.0


RunJob = Callable[[list[Panorama], CancelToken, Callable[[str, float, str], None], Path], Any]


@dataclass
class NodeCore:
    """The node's rclpy-free logic: keyframe buffer, SLAM failure trigger and one background job."""

    cfg: NodeConfig
    run_job: RunJob  # (panoramas, cancel, progress, out_dir) -> result; writes out_dir atomically
    on_done: Callable[[JobOutcome], None] = lambda outcome: None  # publish results (called in the worker)
    log: Callable[[str], None] = print
    clock: Callable[[], float] = time.monotonic  # the trigger clock (s): watchdog times and the cooldown
    warn: Callable[[str], None] | None = None  # throttled rejection warnings (default: log)
    arrival_height: int = 0  # frames are downscaled to this many rows as they are decoded (0 = full size)
    buffer: KeyframeBuffer = field(init=False)
    watchdog: SlamWatchdog = field(init=False)
    counters: InputCounters = field(init=False)  # rejected messages and dropped frames, per reason
    received: int = 0  # image messages that reached the decoder (valid or not, during a job or not)
    last_error: str = ""  # the latest error of any kind (rejected message or job failure)
    state: CoreState = CoreState.IDLE
    last_regime: dict[str, str] | None = None  # the last finished job's motion regime (label, implication)
    last_frames: dict[str, Any] | None = None  # the last job's map frame: scale/up sources, odometry agreement
    _job_error: str = ""  # why the last job failed (status "failed:<reason>")
    _job: _Job | None = None
    _next_job_id: int = 1
    _last_job_end: float = -1e18
    _new_frames_since_job: int = 0
    _lock: threading.RLock = field(default_factory=threading.RLock)

    def __post_init__(self) -> None:
        self.buffer = KeyframeBuffer(capacity=self.cfg.num_panoramas, min_rotation_deg=self.cfg.min_rotation_deg)
        self.watchdog = SlamWatchdog(self.cfg.slam_init_timeout if self.cfg.slam_init_timeout > 0 else 1e12)
        self.counters = InputCounters(warn=self.warn or self.log)
        self._next_job_id = next_free_job_id(Path(self.cfg.output_dir))

    @property
    def dropped(self) -> int:
        """Frames lost before the keyframe buffer (DDS losses, full decoding queue, during a job)."""
        return self.counters.dropped

    @property
    def rejected(self) -> int:
        """Messages received but unusable."""
        return self.counters.rejected

    # ------------------------------------------------------------ inputs
    def on_image_msg(self, msg: Any, topic: str, t: float | None = None) -> None:
        """Image / CompressedImage callback: convert and buffer; never raises.

        ``t`` (seconds on the trigger clock) defaults to ``clock()``, read under the lock.
        """
        with self._lock:
            self.received += 1
            if self._job is not None:  # not buffered anyway: spare the job the decoding work
                t = self.clock() if t is None else t
                self.watchdog.on_panorama(t)
                self.counters.drop(DropReason.JOB_RUNNING)
                return
        try:
            image = msg_to_numpy(msg, topic, self.arrival_height, self.cfg.max_decoded_pixels)
            stamp = float(msg.header.stamp.sec) + 1e-9 * float(msg.header.stamp.nanosec)
        except ImageTooLargeError as exc:
            self._reject(str(exc), RejectReason.TOO_LARGE)
            return
        except Exception as exc:  # noqa: BLE001 - any malformed message (a TypeError from a None field too) is rejected
            self._reject(f"{topic}: {exc}")
            return
        self.on_panorama(image, stamp, t, source=topic)

    def on_panorama(self, image: np.ndarray, stamp: float, t: float | None = None,
                    source: str = "panorama") -> None:
        """Offer one ERP frame ((H, 2H, 3) uint8 RGB); a malformed one is counted in ``rejected``."""
        try:
            check_erp_shape(image, f"{source} at {stamp:.3f}s")
            if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
                raise InputError(f"{source} at {stamp:.3f}s",
                                 f"expected (H, 2H, 3) uint8 RGB, got {image.dtype} {image.shape}")
        except PanoImagerError as exc:
            self._reject(str(exc), RejectReason.NOT_ERP)  # the error names the source and the stamp
            return
        with self._lock:
            # read the clock under the lock: callbacks of other threads must reach the watchdog in
            # time order, or it takes an earlier time for a looping bag and resets
            t = self.clock() if t is None else t
            self.watchdog.on_panorama(t)
            if self._job is not None:
                self.counters.drop(DropReason.JOB_RUNNING)
                return
            try:
                kept = self.buffer.offer(stamp, image)
            except PanoImagerError as exc:
                self._reject(f"panorama at {stamp:.3f}s: {exc}", RejectReason.BUFFER)
                return
            if kept:
                self._new_frames_since_job += 1
            if self.state is CoreState.IDLE and kept:
                self.state = CoreState.BUFFERING
        self.check_trigger(t)

    def on_status_msg(self, msg: Any, t: float | None = None) -> None:
        """SLAM status callback; never raises. ``t`` defaults to ``clock()``, read under the lock."""
        try:
            state = interpret_status(msg, self.cfg.slam_status_type, self.cfg.slam_failure_states,
                                     self.cfg.slam_diagnostic_name or None)
        except Exception as exc:  # noqa: BLE001 - PanoImagerError, or a TypeError from a malformed field
            self._reject(f"{self.cfg.slam_status_topic}: {exc}", RejectReason.STATUS)
            return
        with self._lock:
            t = self.clock() if t is None else t
            self.watchdog.on_status(state, t)
        self.check_trigger(t)

    def on_message(self, topic: str, msgtype: str, msg: Any, stamp_s: float) -> None:
        """ReplaySink protocol (replay direct mode): route by topic, with bag time as the clock."""
        name = root_topic(topic)  # a bag records /camera/...; the default names are relative
        if name in {root_topic(t) for t in self.cfg.image_topics} and msgtype in IMAGE_TYPES:
            self.on_image_msg(msg, topic, stamp_s)
        elif name == root_topic(self.cfg.slam_status_topic):
            self.on_status_msg(msg, stamp_s)

    def _reject(self, text: str, reason: RejectReason = RejectReason.MALFORMED) -> None:
        self.counters.reject(reason, text)  # counts, truncates, warns with a throttle
        with self._lock:
            self.last_error = truncate(text)

    # ------------------------------------------------------------ triggering
    def slam_failed(self, t: float | None = None) -> bool:
        """True when the SLAM watchdog says SLAM has failed at time ``t`` (default: now)."""
        return self.watchdog.failed(self.clock() if t is None else t)

    def check_trigger(self, t: float | None = None) -> int | None:
        """Start a job if the on_failure policy says so; returns the job id if one started."""
        with self._lock:
            t = self.clock() if t is None else t
            if self._job is not None or len(self.buffer) < self.cfg.num_panoramas:
                return None
            if self.cfg.trigger_policy is not TriggerPolicy.ON_FAILURE:
                return None
            if not self.slam_failed(t):
                if self.state in (CoreState.IDLE, CoreState.BUFFERING):
                    self.state = CoreState.WAITING_FOR_SLAM
                return None
            if self._new_frames_since_job == 0 or self.clock() - self._last_job_end < self.cfg.cooldown_s:
                return None
            return self._start_job()

    def request_reconstruct(self) -> tuple[bool, str]:
        """The ~/reconstruct service: start now, or say why not. Returns at once."""
        with self._lock:
            if self._job is not None:
                return False, f"busy: job {self._job.job_id} is running"
            need = min(3, self.cfg.num_panoramas)
            if len(self.buffer) < need:
                return False, f"only {len(self.buffer)} panoramas buffered, need {need}"
            job_id = self._start_job()
        return True, f"job {job_id} started"

    def cancel(self) -> tuple[bool, str]:
        """Cancel the running job: (accepted, message for ~/cancel)."""
        with self._lock:
            if self._job is None:
                return False, "no job is running"
            self._job.cancel.cancel()
            return True, f"cancelling job {self._job.job_id}"

    def reset(self) -> tuple[bool, str]:
        """Empty the keyframe buffer: (accepted, message for ~/reset)."""
        with self._lock:
            n = len(self.buffer)
            self.buffer.clear()
            self.watchdog.reset()
            self._new_frames_since_job = 0
            if self._job is None and self.state not in TERMINAL_STATES:
                self.state = CoreState.IDLE
        return True, f"cleared {n} buffered panoramas"

    # ------------------------------------------------------------ jobs
    def _start_job(self) -> int:
        job_id = self._next_job_id
        self._next_job_id += 1
        frames = self.buffer.ordered()
        panos = [Panorama(img, stamp, i) for i, (stamp, img) in enumerate(frames)]
        token = CancelToken()
        out_dir = Path(self.cfg.output_dir) / f"job_{job_id}"
        thread = threading.Thread(target=self._worker, args=(job_id, panos, token, out_dir),
                                  name=f"panoimager-job-{job_id}", daemon=True)
        self._job = _Job(job_id, token, thread)
        self._new_frames_since_job = 0
        self.state = CoreState.RUNNING
        self.log(f"job {job_id} started with {len(panos)} panoramas -> {out_dir}")
        thread.start()
        return job_id

    def _progress(self, stage: str, fraction: float, message: str) -> None:
        with self._lock:
            if self._job is not None:
                self._job.stage, self._job.fraction = stage, float(fraction)

    def _worker(self, job_id: int, panos: list[Panorama], token: CancelToken, out_dir: Path) -> None:
        try:
            result = self.run_job(panos, token, self._progress, out_dir)
            reasons = job_reasons(result)
            outcome = JobOutcome(job_id, out_dir, CoreState.DEGRADED if reasons else CoreState.DONE, result,
                                 error=truncate(str(reasons[0])) if reasons else "")
        except CancelledError as exc:
            outcome = JobOutcome(job_id, out_dir, CoreState.CANCELLED, error=str(exc))
        except Exception as exc:  # noqa: BLE001 - a pipeline failure must never kill the node
            outcome = JobOutcome(job_id, out_dir, CoreState.FAILED, error=truncate(f"{type(exc).__name__}: {exc}"))
            self.log(f"job {job_id} failed: {outcome.error}\n{traceback.format_exc()}")
        try:
            if outcome.state in (CoreState.DONE, CoreState.DEGRADED):
                self.on_done(outcome)
        except Exception as exc:  # noqa: BLE001 - nor a failure to publish its result
            outcome = JobOutcome(job_id, out_dir, CoreState.FAILED, error=f"publishing failed: {exc}")
        with self._lock:
            self.state = outcome.state
            self._job_error = outcome.error
            self.last_regime = outcome.result.get("regime") if isinstance(outcome.result, dict) else None
            if isinstance(outcome.result, dict) and outcome.result.get("frames") is not None:
                self.last_frames = outcome.result["frames"]
            if outcome.state is CoreState.FAILED:
                self.last_error = outcome.error
            self._last_job_end = self.clock()  # the cooldown runs on the injected clock
            self._job = None
        self.log(f"job {job_id} {outcome.state.value}{': ' + outcome.error if outcome.error else ''}")

    def wait(self, timeout: float | None = None) -> bool:
        """Block until the running job (if any) ends; True if none is running afterwards."""
        job = self._job
        if job is not None:
            job.thread.join(timeout)
        return self._job is None

    def shutdown(self, timeout: float = 30.0, grace_s: float = SHUTDOWN_GRACE_S) -> None:
        """Cancel a running job and wait for it (its partial output is removed by atomic_dir).

        A job process that has not stopped ``grace_s`` after the cancellation is terminated
        (job_process reads the token's ``grace_s``): Ctrl-C ends the node within seconds even
        when the job is starved of CPU between two cancellation checks.
        """
        with self._lock:
            if self._job is not None:
                self._job.cancel.grace_s = grace_s  # type: ignore[attr-defined]
        self.cancel()
        self.wait(timeout)

    # ------------------------------------------------------------ status
    def status_text(self) -> str:
        """The state in words (with the job's stage while one runs)."""
        with self._lock:
            job = self._job
            if job is not None:
                return f"running:{job.stage}:{job.fraction:.2f}"
            if self.state in (CoreState.FAILED, CoreState.DEGRADED):
                return f"{self.state.value}:{self._job_error}"
            return self.state.value

    def status_dict(self) -> dict[str, Any]:
        """Everything ``~/status`` reports, as a dict."""
        with self._lock:
            return {
                "state": self.status_text(),
                "buffer_size": len(self.buffer),
                "buffer_capacity": self.cfg.num_panoramas,
                "received": self.received,
                "dropped": self.dropped,
                "rejected": self.rejected,
                **self.counters.status(),
                "last_job_id": self._next_job_id - 1,
                "slam_failed": self.slam_failed(),
                "last_error": self.last_error,
                "regime": self.last_regime,  # the last job's motion regime: label + what it implies
                "frames": self.last_frames,  # the last map's frame: where its scale came from, odometry agreement
            }

    def status_json(self) -> str:
        """``status_dict`` as the JSON string ``~/status`` publishes."""
        return json.dumps(self.status_dict(), sort_keys=True)


def job_reasons(result: Any) -> list[str]:
    """Why a finished job's map is degraded (node_job.job_verdict), or [] when it passed."""
    if not isinstance(result, dict):
        return []
    reasons = result.get("degraded_reasons", result.get("warnings"))
    return list(reasons or [])


def next_free_job_id(out_dir: Path) -> int:
    """1 + the highest N of the ``job_N`` / ``job_N.partial`` folders already in ``out_dir``: never overwrite."""
    ids = [0]
    if out_dir.is_dir():
        for p in out_dir.glob("job_*"):
            digits = p.name[4:].split(".", 1)[0]
            if digits.isdigit():
                ids.append(int(digits))
    return max(ids) + 1
