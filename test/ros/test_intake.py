"""panoimager_ros.ros.intake: the decoding hand-off queue, sequence gaps, duplicate filtering."""

from __future__ import annotations

import threading
from typing import Any

import numpy as np

from panoimager_ros.ros.counters import DropReason, InputCounters
from panoimager_ros.ros.intake import DuplicateWindow, FrameIntake, SequenceTracker


class SlowCore:
    """Stands in for NodeCore: records what it is offered, each offer blocking until released."""

    def __init__(self) -> None:
        self.counters = InputCounters(warn=lambda s: None)
        self.seen: list[Any] = []
        self.gate = threading.Event()
        self.entered = threading.Event()

    def on_image_msg(self, msg: Any, topic: str) -> None:
        self.entered.set()
        self.gate.wait(60)  # generous: a put that waited for the decoder would see it time out
        self.seen.append((msg, topic))


def test_intake_hands_off_in_order_and_drops_the_oldest_when_full():
    core = SlowCore()
    intake = FrameIntake(core, capacity=3)
    try:
        intake.put(0, "/a")
        assert core.entered.wait(5)  # frame 0 is being decoded
        for i in range(1, 7):  # 6 more while the decoder is busy: room for 3
            intake.put(i, "/a")
        assert core.seen == []  # every put returned while the decoder was still blocked: put never waits on it
        assert core.counters.drops == {DropReason.QUEUE_FULL: 3}
        assert intake.pending() == 4
        core.gate.set()
        assert intake.drain(5)
        assert [m for m, _ in core.seen] == [0, 4, 5, 6]  # the freshest frames survive
        assert core.counters.dropped == 3
    finally:
        intake.stop()


def test_intake_stop_ends_the_thread():
    core = SlowCore()
    core.gate.set()
    intake = FrameIntake(core, capacity=2)
    intake.put("x", "/a")
    assert intake.drain(5)
    intake.stop()
    assert not any(t.is_alive() for t in intake._threads)
    intake.put("y", "/a")  # ignored after stop
    assert [m for m, _ in core.seen] == ["x"]


def test_sequence_gaps_count_lost_samples_once():
    seq = SequenceTracker()
    assert [seq.observe(n) for n in (1, 2, 3, 6, 7, 7, 5, 10)] == [0, 0, 0, 2, 0, 0, 0, 2]
    assert seq.lost == 4
    assert seq.observe(1) == 0 and seq.observe(2) == 0  # not far enough below: a duplicate, not a restart
    assert seq.observe(11) == 0 and seq.lost == 4


def test_sequence_restart_and_unreported_numbers():
    seq = SequenceTracker()
    seq.observe(1000)
    assert seq.observe(3) == 0  # a restarted publisher counts again from here
    assert seq.observe(5) == 1
    assert seq.observe(0) == 0 and seq.observe((1 << 64) - 1) == 0  # "not supported" markers
    assert seq.observe(9, single_publisher=False) == 0 and seq.lost == 1  # two publishers: no attribution


def test_duplicate_window_remembers_recent_stamps():
    w = DuplicateWindow(size=3)
    assert w.first_time((1, 0)) and not w.first_time((1, 0))
    for k in range(2, 5):
        assert w.first_time((k, 0))
    assert w.first_time((1, 0))  # forgotten after 3 newer stamps


def test_several_workers_decode_at_once():
    core = SlowCore()
    entered: list[int] = []
    lock = threading.Lock()
    both = threading.Barrier(2, timeout=5)

    def on_image_msg(msg: Any, topic: str) -> None:
        with lock:
            entered.append(msg)
        both.wait()  # only returns when two frames are in decoding together
        core.seen.append((msg, topic))

    core.on_image_msg = on_image_msg
    intake = FrameIntake(core, capacity=4, workers=2)
    try:
        intake.put(1, "/a")
        intake.put(2, "/a")
        assert intake.drain(5)
        assert sorted(m for m, _ in core.seen) == [1, 2]
    finally:
        intake.stop()


def test_rate_thinner_bounds_the_frames_let_through():
    from panoimager_ros.ros.intake import RateThinner

    thin = RateThinner(max_hz=10.0)
    stamps = [100.0 + i / 30.0 for i in range(90)]  # 3 s of a 30 Hz camera
    passed = [s for s in stamps if thin.admit(s)]
    assert len(passed) == 30 and thin.thinned == 60
    assert max(b - a for a, b in zip(passed, passed[1:])) < 0.11
    exact = RateThinner(max_hz=10.0)
    jitter = np.random.default_rng(0).uniform(-0.004, 0.004, 50)
    assert all(exact.admit(200.0 + i / 10.0 + j) for i, j in enumerate(jitter))  # a 10 Hz camera: all pass
    assert exact.admit(1.0)  # a looping bag: the stamp goes back, the frame passes
    every = RateThinner(max_hz=0.0)
    assert all(every.admit(5.0) for _ in range(3))
