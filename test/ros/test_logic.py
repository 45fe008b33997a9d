"""panoimager_ros.ros.logic: keyframe buffering, triggers, worker-thread jobs, status (no rclpy, fake job)."""

from __future__ import annotations

import json
import threading
import time
import types
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from panoimager_ros.core.types import CancelToken, Panorama
from panoimager_ros.io.atomic import atomic_dir
from panoimager_ros.ros.config import NodeConfig, TriggerPolicy
from panoimager_ros.ros.logic import CoreState, JobOutcome, NodeCore

H = 64  # panorama rows (columns = 2 H)
YAW_STEP_PX = 2 * H // 4  # 90 degrees of yaw
WAIT_S = 5.0  # generous bound for a worker thread to react (shared CI cores)


@pytest.fixture(scope="module")
def typestore():
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


def base_pano(seed: int = 0) -> np.ndarray:
    """A smooth random (H, 2H, 3) uint8 ERP image."""
    rng = np.random.default_rng(seed)
    small = rng.random((6, 12, 3)).astype(np.float32)
    return (cv2.resize(small, (2 * H, H), interpolation=cv2.INTER_CUBIC).clip(0, 1) * 255).astype(np.uint8)


def yawed(shift_px: int, seed: int = 0) -> np.ndarray:
    """The base panorama seen after a yaw rotation: a circular column shift."""
    return np.ascontiguousarray(np.roll(base_pano(seed), shift_px, axis=1))


def views(n: int) -> list[np.ndarray]:
    """``n`` clearly different viewpoints (yaw steps of 360/n degrees, all >= 60 deg apart)."""
    return [yawed(i * (2 * H) // n) for i in range(n)]


class FakeJob:
    """A run_job stand-in: writes a file through atomic_dir, then waits on ``release`` checking the token."""

    def __init__(self, hold: bool = False, error: Exception | None = None) -> None:
        self.started = threading.Event()  # set when the job is inside its output folder
        self.release = threading.Event()  # the job finishes once this is set (set at once unless hold)
        if not hold:
            self.release.set()
        self.error = error  # raised from inside the job when set
        self.calls: list[list[Panorama]] = []

    def __call__(self, panos: list[Panorama], cancel: CancelToken, progress: Any, out_dir: Path) -> dict[str, Any]:
        self.calls.append(panos)
        with atomic_dir(out_dir) as tmp:
            (tmp / "frames.json").write_text(json.dumps([p.stamp for p in panos]))
            progress("fake", 0.5, "half way")
            self.started.set()
            while not self.release.wait(0.01):
                cancel.raise_if_cancelled("fake job")
            cancel.raise_if_cancelled("fake job")
            if self.error is not None:
                raise self.error
        return {"stamps": [p.stamp for p in panos]}


def make_core(tmp_path: Path, job: FakeJob, **cfg: Any) -> tuple[NodeCore, list[JobOutcome]]:
    outcomes: list[JobOutcome] = []
    defaults: dict[str, Any] = dict(output_dir=str(tmp_path / "out"), cooldown_s=0.0, slam_init_timeout=5.0)
    defaults.update(cfg)
    core = NodeCore(NodeConfig(**defaults), run_job=job, on_done=outcomes.append, log=lambda s: None)
    return core, outcomes


def image_msg(ts: Any, rgb: np.ndarray, stamp_s: float, encoding: str = "rgb8", data: np.ndarray | None = None) -> Any:
    h, w = rgb.shape[:2]
    sec = int(stamp_s)
    header = ts.types["std_msgs/msg/Header"](
        stamp=ts.types["builtin_interfaces/msg/Time"](sec=sec, nanosec=int(round((stamp_s - sec) * 1e9))),
        frame_id="pano_optical")
    payload = np.ascontiguousarray(rgb).reshape(-1) if data is None else data
    return ts.types["sensor_msgs/msg/Image"](header=header, height=h, width=w, encoding=encoding, is_bigendian=0,
                                            step=3 * w, data=payload)


def status_msg(ts: Any, text: str) -> Any:
    return ts.types["std_msgs/msg/String"](data=text)


def feed(core: NodeCore, images: list[np.ndarray], t0: float = 0.0) -> None:
    for i, img in enumerate(images):
        core.on_panorama(img, stamp=100.0 + t0 + i, t=t0 + i)


def wait_for(pred: Any, timeout: float = WAIT_S) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.005)
    return bool(pred())


# ------------------------------------------------------------------ buffer


def test_buffer_is_bounded_and_keeps_diverse_views(tmp_path):
    core, _ = make_core(tmp_path, FakeJob(), trigger_policy=TriggerPolicy.MANUAL, num_panoramas=4)
    feed(core, views(8))  # 45-degree steps: all diverse, more than the capacity
    assert len(core.buffer) == 4
    assert core.status_dict()["buffer_size"] == 4
    kept = [img for _, img in core.buffer.ordered()]
    assert any(np.array_equal(k, views(8)[0]) for k in kept)  # the first frame anchors the world frame


def test_near_duplicates_are_rejected(tmp_path):
    core, _ = make_core(tmp_path, FakeJob(), trigger_policy=TriggerPolicy.MANUAL)
    rng = np.random.default_rng(1)
    core.on_panorama(yawed(0), 1.0, t=0.0)
    noisy = np.clip(yawed(0).astype(np.int16) + rng.integers(-2, 3, (H, 2 * H, 3)), 0, 255).astype(np.uint8)
    core.on_panorama(noisy, 2.0, t=1.0)  # same viewpoint, sensor noise
    core.on_panorama(yawed(2), 3.0, t=2.0)  # ~6 degrees of yaw < min_rotation_deg
    assert len(core.buffer) == 1
    core.on_panorama(yawed(YAW_STEP_PX), 4.0, t=3.0)  # 90 degrees: a new viewpoint
    assert len(core.buffer) == 2
    assert core.state is CoreState.BUFFERING
    assert core.rejected == 0  # a duplicate is not a malformed message


# ------------------------------------------------------------------ triggers


def test_on_failure_triggers_only_when_slam_failed_and_buffer_full(tmp_path, typestore):
    job = FakeJob()
    core, outcomes = make_core(tmp_path, job, slam_init_timeout=0.0)  # watchdog silence off
    core.on_status_msg(status_msg(typestore, "TRACKING"), t=0.0)
    feed(core, views(4), t0=0.1)
    assert len(core.buffer) == 4
    assert core.state is CoreState.WAITING_FOR_SLAM and not job.calls
    core.on_status_msg(status_msg(typestore, "INITIALIZING"), t=5.0)
    assert wait_for(lambda: core.state is CoreState.DONE)
    assert len(job.calls) == 1 and len(job.calls[0]) == 4
    assert [o.state for o in outcomes] == [CoreState.DONE]
    assert outcomes[0].result == {"stamps": sorted(p.stamp for p in job.calls[0])}
    assert (tmp_path / "out" / "job_1" / "frames.json").exists()
    assert not (tmp_path / "out" / "job_1.partial").exists()


def test_on_failure_does_not_trigger_with_partial_buffer(tmp_path, typestore):
    job = FakeJob()
    core, _ = make_core(tmp_path, job, slam_init_timeout=0.0)
    core.on_status_msg(status_msg(typestore, "LOST"), t=0.0)
    feed(core, views(3), t0=0.1)
    assert core.slam_failed(3.0)
    assert core.check_trigger(10.0) is None and not job.calls
    assert core.state is CoreState.BUFFERING


def test_lost_then_no_retrigger_without_new_frames(tmp_path, typestore):
    job = FakeJob()
    core, _ = make_core(tmp_path, job, slam_init_timeout=0.0)
    core.on_status_msg(status_msg(typestore, "LOST"), t=0.0)
    feed(core, views(4), t0=0.1)
    assert wait_for(lambda: core.state is CoreState.DONE)
    assert core.check_trigger(20.0) is None  # same frames: no second job
    assert len(job.calls) == 1


def test_cooldown_blocks_a_second_automatic_job(tmp_path, typestore):
    job = FakeJob()
    core, _ = make_core(tmp_path, job, slam_init_timeout=0.0, cooldown_s=1000.0)
    core.on_status_msg(status_msg(typestore, "LOST"), t=0.0)
    feed(core, views(4), t0=0.1)
    assert wait_for(lambda: core.state is CoreState.DONE)
    core.on_panorama(yawed(YAW_STEP_PX // 2), 200.0, t=10.0)  # a new diverse frame (45 degrees)
    assert core.check_trigger(11.0) is None
    assert len(job.calls) == 1



def test_cooldown_runs_on_the_injected_clock(tmp_path, typestore):
    """The time since the last job is read from ``core.clock`` (not the process's monotonic clock)."""
    now = [100.0]
    job = FakeJob()
    core, _ = make_core(tmp_path, job, slam_init_timeout=0.0, cooldown_s=30.0)
    core.clock = lambda: now[0]
    core.on_status_msg(status_msg(typestore, "LOST"), t=0.0)
    feed(core, views(4), t0=0.1)
    assert wait_for(lambda: core.state is CoreState.DONE)  # the job ended at clock 100
    core.on_panorama(yawed(YAW_STEP_PX // 2), 200.0, t=10.0)  # a new diverse frame
    now[0] = 129.0
    assert core.check_trigger(11.0) is None  # 29 s of the 30 s cooldown
    now[0] = 130.5
    assert core.check_trigger(12.0) == 2 and core.wait(WAIT_S)
    assert len(job.calls) == 2

def test_watchdog_silence_trigger_with_explicit_times(tmp_path):
    job = FakeJob()
    core, _ = make_core(tmp_path, job, slam_init_timeout=5.0)
    feed(core, views(4))  # t = 0..3, no SLAM status at all
    assert core.state is CoreState.WAITING_FOR_SLAM
    assert not core.slam_failed(4.9)
    assert core.check_trigger(4.9) is None and not job.calls
    assert core.slam_failed(5.0)
    assert core.check_trigger(5.5) == 1
    assert wait_for(lambda: core.state is CoreState.DONE)
    assert len(job.calls) == 1


def test_manual_policy_never_triggers_by_itself(tmp_path, typestore):
    job = FakeJob()
    core, _ = make_core(tmp_path, job, trigger_policy=TriggerPolicy.MANUAL)
    core.on_status_msg(status_msg(typestore, "LOST"), t=0.0)
    feed(core, views(4), t0=0.1)
    assert core.slam_failed(100.0)
    assert core.check_trigger(100.0) is None
    assert not job.calls and core.state is CoreState.BUFFERING


# ------------------------------------------------------------------ services


def test_request_reconstruct_needs_three_then_busy(tmp_path):
    job = FakeJob(hold=True)
    core, outcomes = make_core(tmp_path, job, trigger_policy=TriggerPolicy.MANUAL)
    feed(core, views(4)[:2])
    assert core.request_reconstruct() == (False, "only 2 panoramas buffered, need 3")
    feed(core, views(4)[2:], t0=2.0)
    assert core.request_reconstruct() == (True, "job 1 started")
    assert not job.release.is_set() and not outcomes  # answered while the job is held: it runs in a worker
    ok, msg = core.request_reconstruct()
    assert not ok and msg.startswith("busy")
    assert job.started.wait(WAIT_S)
    assert core.status_text().startswith("running:fake:0.50")
    job.release.set()
    assert core.wait(WAIT_S)
    assert core.state is CoreState.DONE and core.status_text() == "done"
    assert len(outcomes) == 1 and outcomes[0].job_id == 1


def test_frames_during_a_job_are_dropped(tmp_path):
    job = FakeJob(hold=True)
    core, _ = make_core(tmp_path, job, trigger_policy=TriggerPolicy.MANUAL)
    feed(core, views(4))
    assert core.request_reconstruct()[0]
    assert job.started.wait(WAIT_S)
    feed(core, views(8)[1::2], t0=10.0)  # four new diverse frames while the job runs
    assert core.dropped == 4
    assert len(core.buffer) == 4
    assert core.status_dict()["dropped"] == 4
    core.on_panorama(np.zeros((H, H, 3), np.uint8), 50.0, t=20.0)  # malformed: rejected, not dropped
    assert core.rejected == 1 and core.dropped == 4
    job.release.set()
    assert core.wait(WAIT_S)
    assert len(job.calls[0]) == 4


def test_cancel_leaves_no_job_folder(tmp_path):
    job = FakeJob(hold=True)
    core, outcomes = make_core(tmp_path, job, trigger_policy=TriggerPolicy.MANUAL)
    assert core.cancel() == (False, "no job is running")
    feed(core, views(4))
    assert core.request_reconstruct()[0]
    assert job.started.wait(WAIT_S)
    assert (tmp_path / "out" / "job_1.partial").exists()  # the job really was writing
    ok, msg = core.cancel()
    assert ok and "job 1" in msg
    assert core.wait(WAIT_S)
    assert core.state is CoreState.CANCELLED and core.status_text() == "cancelled"
    assert not outcomes  # nothing is published for a cancelled job
    out = tmp_path / "out"
    assert not out.exists() or not any(out.iterdir())  # neither job_1 nor job_1.partial


def test_failing_job_reports_reason_and_next_job_runs(tmp_path):
    job = FakeJob(error=RuntimeError("the prior diverged"))
    core, outcomes = make_core(tmp_path, job, trigger_policy=TriggerPolicy.MANUAL)
    feed(core, views(4))
    assert core.request_reconstruct() == (True, "job 1 started")
    assert core.wait(WAIT_S)
    assert core.state is CoreState.FAILED
    assert core.status_text() == "failed:RuntimeError: the prior diverged"
    assert core.status_dict()["state"].startswith("failed:")
    assert core.last_error == "RuntimeError: the prior diverged"
    core.on_panorama(np.zeros((H, H, 3), np.uint8), 50.0, t=20.0)  # a later malformed frame...
    assert core.status_text() == "failed:RuntimeError: the prior diverged"  # ...keeps the job's reason
    assert "2:1" in core.last_error
    assert not (tmp_path / "out" / "job_1").exists() and not (tmp_path / "out" / "job_1.partial").exists()
    job.error = None
    assert core.request_reconstruct() == (True, "job 2 started")
    assert core.wait(WAIT_S)
    assert core.state is CoreState.DONE
    assert [o.job_id for o in outcomes] == [2]
    assert (tmp_path / "out" / "job_2" / "frames.json").exists()


def test_on_done_failure_marks_job_failed(tmp_path):
    def bad_publish(outcome: JobOutcome) -> None:
        raise RuntimeError("publisher gone")

    cfg = NodeConfig(output_dir=str(tmp_path / "out"), trigger_policy=TriggerPolicy.MANUAL)
    core = NodeCore(cfg, run_job=FakeJob(), on_done=bad_publish, log=lambda s: None)
    feed(core, views(4))
    assert core.request_reconstruct()[0]
    assert core.wait(WAIT_S)
    assert core.state is CoreState.FAILED and "publisher gone" in core.status_text()


# ------------------------------------------------------------------ malformed input


def test_malformed_messages_are_counted_never_raised(tmp_path, typestore):
    job = FakeJob()
    core, _ = make_core(tmp_path, job, trigger_policy=TriggerPolicy.MANUAL)
    topic = core.cfg.image_topics[0]
    good = views(4)[0]
    square = np.ascontiguousarray(good[:, :H])  # 1:1, not ERP
    cases = [
        image_msg(typestore, good, 1.0, encoding="yuv422"),  # unsupported encoding
        image_msg(typestore, square, 2.0),  # not 2:1
        image_msg(typestore, good, 3.0, data=np.zeros(17, np.uint8)),  # truncated garbage payload
        object(),  # not an image at all
        typestore.types["sensor_msgs/msg/CompressedImage"](  # undecodable JPEG
            header=image_msg(typestore, good, 4.0).header, format="jpeg", data=np.arange(64, dtype=np.uint8)),
    ]
    for i, msg in enumerate(cases, start=1):
        core.on_image_msg(msg, topic, t=float(i))
        assert core.rejected == i
        assert core.last_error.startswith(topic)
    assert "yuv422" not in core.last_error  # last_error follows the latest rejection
    core.on_status_msg(object(), t=10.0)  # a status without .data
    assert core.rejected == len(cases) + 1
    assert len(core.buffer) == 0
    core.on_image_msg(image_msg(typestore, good, 11.0), topic, t=11.0)  # a good one still works
    assert len(core.buffer) == 1 and core.rejected == len(cases) + 1
    status = json.loads(core.status_json())
    assert status["rejected"] == len(cases) + 1 and status["last_error"]


def test_rejection_reasons_name_the_problem(tmp_path, typestore):
    core, _ = make_core(tmp_path, FakeJob(), trigger_policy=TriggerPolicy.MANUAL)
    topic = core.cfg.image_topics[0]
    core.on_image_msg(image_msg(typestore, views(4)[0], 1.0, encoding="yuv422"), topic)
    assert "yuv422" in core.last_error
    core.on_image_msg(image_msg(typestore, np.ascontiguousarray(views(4)[0][:, :H]), 2.0), topic)
    assert core.last_error.startswith(topic) and "2:1" in core.last_error and f"{H}x{H}" in core.last_error


def test_on_message_routes_by_topic_and_type(tmp_path, typestore):
    core, _ = make_core(tmp_path, FakeJob(), slam_init_timeout=0.0)
    topic = core.cfg.image_topics[0]
    core.on_message(core.cfg.slam_status_topic, "std_msgs/msg/String", status_msg(typestore, "TRACKING"), 1.0)
    for i, img in enumerate(views(3)):
        core.on_message(topic, "sensor_msgs/msg/Image", image_msg(typestore, img, 2.0 + i), 2.0 + i)
    core.on_message("/other/topic", "sensor_msgs/msg/Image", image_msg(typestore, views(4)[3], 9.0), 9.0)
    assert len(core.buffer) == 3 and core.rejected == 0
    assert not core.slam_failed(9.0)
    core.on_message(core.cfg.slam_status_topic, "std_msgs/msg/String", status_msg(typestore, "LOST"), 10.0)
    assert core.slam_failed(10.0)


# ------------------------------------------------------------------ reset / status


def test_reset_clears_buffer_and_watchdog(tmp_path, typestore):
    core, _ = make_core(tmp_path, FakeJob(), trigger_policy=TriggerPolicy.MANUAL)
    core.on_status_msg(status_msg(typestore, "LOST"), t=0.0)
    feed(core, views(3), t0=0.1)
    assert core.slam_failed(3.0)
    assert core.reset() == (True, "cleared 3 buffered panoramas")
    assert len(core.buffer) == 0 and core.state is CoreState.IDLE
    assert not core.slam_failed(3.0)
    assert core.request_reconstruct() == (False, "only 0 panoramas buffered, need 3")


def test_status_json_fields(tmp_path):
    core, _ = make_core(tmp_path, FakeJob(), trigger_policy=TriggerPolicy.MANUAL, num_panoramas=5)
    core.clock = lambda: 2.0  # status_dict evaluates the watchdog at clock(): keep it on the feed's time line
    feed(core, views(4)[:2])
    status = json.loads(core.status_json())
    assert status == {
        "state": "buffering", "buffer_size": 2, "buffer_capacity": 5, "dropped": 0, "rejected": 0,
        "last_job_id": 0, "slam_failed": False, "last_error": "", "received": 0, "drops": {}, "rejects": {},
        "regime": None, "frames": None,
    }


def test_shutdown_cancels_running_job(tmp_path):
    job = FakeJob(hold=True)
    core, _ = make_core(tmp_path, job, trigger_policy=TriggerPolicy.MANUAL)
    feed(core, views(4))
    assert core.request_reconstruct()[0]
    assert job.started.wait(WAIT_S)
    core.shutdown(timeout=WAIT_S)
    assert core.state is CoreState.CANCELLED
    assert not (tmp_path / "out" / "job_1.partial").exists()


def test_replay_direct_into_core(tmp_path, typestore):
    """A bag replayed in direct mode (bag time as clock) triggers a job on SLAM failure."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    from panoimager_ros.ros.replay_reader import replay_direct

    bag = tmp_path / "bag"
    with Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        cam = w.add_connection("/camera/pano/image_raw", "sensor_msgs/msg/Image", typestore=typestore)
        st = w.add_connection("/slam/status", "std_msgs/msg/String", typestore=typestore)
        for i, img in enumerate(views(4)):
            t = 10.0 + i
            w.write(cam, int(t * 1e9), typestore.serialize_cdr(image_msg(typestore, img, t), "sensor_msgs/msg/Image"))
            text = "TRACKING" if i < 3 else "LOST"
            w.write(st, int((t + 0.25) * 1e9), typestore.serialize_cdr(status_msg(typestore, text), "std_msgs/msg/String"))
    job = FakeJob()
    core, outcomes = make_core(tmp_path, job, slam_init_timeout=0.0)
    assert replay_direct(bag, core) == 8
    assert core.wait(WAIT_S)
    assert core.state is CoreState.DONE and len(outcomes) == 1
    assert [p.stamp for p in job.calls[0]] == pytest.approx([10.0, 11.0, 12.0, 13.0])
    assert [p.index for p in job.calls[0]] == [0, 1, 2, 3]



def test_concurrent_callbacks_never_reset_the_watchdog(tmp_path, typestore):
    """Image and status callbacks run in different executor threads; their clock readings must
    reach the watchdog in order, or it takes them for a looping bag and forgets a LOST status."""
    def slow_clock() -> float:
        now = time.monotonic()
        time.sleep(0.0005)  # widen the window between reading the clock and taking the lock
        return now

    core, _ = make_core(tmp_path, FakeJob(), trigger_policy=TriggerPolicy.MANUAL)
    core.clock = slow_clock
    resets = []
    original_reset = core.watchdog.reset
    core.watchdog.reset = lambda: (resets.append(1), original_reset())  # type: ignore[method-assign]
    lost = status_msg(typestore, "LOST")
    image = image_msg(typestore, views(4)[0], 1.0)
    topic = core.cfg.image_topics[0]

    def images() -> None:
        for _ in range(40):
            core.on_image_msg(image, topic)

    def statuses() -> None:
        for _ in range(40):
            core.on_status_msg(lost)

    threads = [threading.Thread(target=images), threading.Thread(target=statuses)]
    for th in threads:
        th.start()
    for th in threads:
        th.join(30)
    assert resets == []
    assert core.slam_failed() and core.rejected == 0


# ------------------------------------------------------------------ lifecycle and loss accounting


@pytest.mark.parametrize("error, warnings, state, text", [
    (None, [], CoreState.DONE, "done"),
    (None, ["prior: 1 of 4 panoramas unregistered"], CoreState.DEGRADED, "degraded:prior: 1 of 4 panoramas unregistered"),
    (RuntimeError("the prior diverged"), [], CoreState.FAILED, "failed:RuntimeError: the prior diverged"),
])
def test_job_outcome_stays_on_status_until_the_next_job(tmp_path, error, warnings, state, text):
    class Job(FakeJob):
        def __call__(self, *args: Any) -> dict[str, Any]:
            return {**super().__call__(*args), "warnings": warnings}

    core, _ = make_core(tmp_path, Job(error=error), trigger_policy=TriggerPolicy.ON_FAILURE, slam_init_timeout=1.0,
                        cooldown_s=1000.0)
    feed(core, views(4))  # SLAM silent for 3 s > 1 s: failed; the buffer is full: a job runs
    assert core.wait(WAIT_S) and core._next_job_id == 2
    assert core.state is state and core.status_text() == text
    feed(core, views(8)[1::2], t0=10.0)  # new frames, and the 2 Hz tick, keep the outcome visible
    core.on_status_msg(types.SimpleNamespace(data="TRACKING"), t=14.0)
    core.check_trigger(14.0)
    core.reset()
    assert core.status_text() == text
    core.cfg.cooldown_s = 0.0
    job_started = threading.Event()
    core.log = lambda line: job_started.set() if line.startswith("job 2 started") else None
    feed(core, views(4), t0=20.0)  # SLAM silent again: the next job starts and replaces the outcome
    assert job_started.is_set() and core.wait(WAIT_S)
    assert core.status_dict()["last_job_id"] == 2


def test_rejections_are_counted_per_reason_throttled_and_truncated(tmp_path, typestore):
    warned: list[str] = []
    now = [0.0]
    cfg = NodeConfig(output_dir=str(tmp_path / "out"), trigger_policy=TriggerPolicy.MANUAL)
    core = NodeCore(cfg, run_job=FakeJob(), log=lambda s: None, warn=warned.append)
    core.counters.clock = lambda: now[0]
    topic = cfg.image_topics[0]
    long_encoding = "x" * 10_000
    for i in range(20):
        now[0] = 0.1 * i  # 20 rejections in 2 s
        core.on_image_msg(image_msg(typestore, views(4)[0], 1.0 + i, encoding=long_encoding), topic)
    core.on_panorama(np.zeros((H, H, 3), np.uint8), 50.0, t=2.0)
    core.on_status_msg(object(), t=2.0)
    assert core.counters.status()["rejects"] == {"malformed": 20, "not_erp": 1, "status": 1}
    assert core.rejected == 22
    assert len(warned) == 3  # one per reason within the throttle window
    assert all(len(w) < 500 for w in warned) and len(core.last_error) < 400
    assert "more characters" in warned[0]
    now[0] = 6.0
    core.on_image_msg(image_msg(typestore, views(4)[0], 99.0, encoding=long_encoding), topic)
    assert len(warned) == 4 and "19 more malformed rejections" in warned[-1]


def test_too_large_images_are_refused_and_frames_downscaled_on_arrival(tmp_path, typestore):
    cfg = NodeConfig(output_dir=str(tmp_path / "out"), trigger_policy=TriggerPolicy.MANUAL,
                     max_decoded_pixels=2 * H * H - 1)
    core = NodeCore(cfg, run_job=FakeJob(), log=lambda s: None, arrival_height=H // 2)
    core.on_image_msg(image_msg(typestore, views(4)[0], 1.0), cfg.image_topics[0])
    assert core.counters.status()["rejects"] == {"too_large": 1} and "max_decoded_pixels" in core.last_error
    core.cfg.max_decoded_pixels = 2 * H * H
    core.on_image_msg(image_msg(typestore, views(4)[0], 2.0), cfg.image_topics[0])
    assert [img.shape for _, img in core.buffer.ordered()] == [(H // 2, H, 3)]
    assert core.received == 2  # both reached the decoder


def test_drops_sum_reasons_counting_dds_losses_once():
    from panoimager_ros.ros.counters import DropReason, InputCounters

    c = InputCounters(warn=lambda s: None)
    c.drop(DropReason.DDS_SEQUENCE_GAP, 3)
    c.drop(DropReason.DDS_SAMPLE_LOST, 2)  # the same losses, seen by the middleware's event
    c.drop(DropReason.QUEUE_FULL)
    c.drop(DropReason.JOB_RUNNING, 4)
    c.drop(DropReason.QUEUE_FULL, 0)
    assert c.dropped == 3 + 1 + 4
    assert c.status()["drops"] == {"dds_sample_lost": 2, "dds_sequence_gap": 3, "job_running": 4, "queue_full": 1}


def test_job_ids_continue_after_existing_folders(tmp_path):
    out = tmp_path / "out"
    (out / "job_3").mkdir(parents=True)
    (out / "job_7.partial").mkdir()
    (out / "job_x").mkdir()
    core, _ = make_core(tmp_path, FakeJob(), trigger_policy=TriggerPolicy.MANUAL)
    feed(core, views(4))
    assert core.request_reconstruct() == (True, "job 8 started")
    assert core.wait(WAIT_S)
    assert (out / "job_8" / "frames.json").exists() and (out / "job_3").is_dir()


@pytest.mark.parametrize("result, state, text", [
    ({"warnings": ["prior: weak parallax"], "degraded_reasons": [],
      "regime": {"label": "weak_parallax", "implication": "weak parallax"}}, CoreState.DONE, "done"),
    ({"warnings": ["prior: weak parallax", "self-check: panorama 2 re-renders at 18.0 dB"],
      "degraded_reasons": ["self-check: panorama 2 re-renders at 18.0 dB"],
      "regime": {"label": "weak_parallax", "implication": "weak parallax"}},
     CoreState.DEGRADED, "degraded:self-check: panorama 2 re-renders at 18.0 dB"),
])
def test_regime_note_alone_is_not_degraded_and_shows_on_status(tmp_path, result, state, text):
    class Job(FakeJob):
        def __call__(self, *args: Any) -> dict[str, Any]:
            return {**super().__call__(*args), **result}

    core, _ = make_core(tmp_path, Job(), trigger_policy=TriggerPolicy.ON_FAILURE, slam_init_timeout=1.0)
    feed(core, views(4))
    assert core.wait(WAIT_S)
    assert core.state is state and core.status_text() == text
    assert core.status_dict()["regime"] == result["regime"]


def test_job_verdict_separates_the_regime_note_from_failures():
    from panoimager_ros.pipeline.selfcheck import SelfCheckResult
    from panoimager_ros.prior.regime import MotionRegime, RegimeResult
    from panoimager_ros.ros.job import job_verdict

    regime = RegimeResult(MotionRegime.WEAK_PARALLAX, [0.1, 0.2], 0.15)
    failed = "self-check: panorama 1 re-renders at 12.0 dB"
    result = types.SimpleNamespace(regime=regime, selfcheck=SelfCheckResult(warnings=[failed], failing=[1]),
                                   warnings=[f"prior: {regime.implication}", "pipeline: panoramas [3] dropped", failed])
    verdict = job_verdict(result)
    assert verdict["regime"] == {"label": "weak_parallax", "implication": regime.implication}
    assert verdict["degraded_reasons"] == [failed, "pipeline: panoramas [3] dropped"]
    clean = types.SimpleNamespace(regime=regime, selfcheck=SelfCheckResult(), warnings=[f"prior: {regime.implication}"])
    assert job_verdict(clean)["degraded_reasons"] == []
