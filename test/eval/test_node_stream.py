"""The node under a real stream, CI-sized (panoimager_ros/eval/node_stream.py over Fast DDS defaults).

1920×960 raw frames at 10 Hz for 15 s into a node in its own process, on a DDS domain of the run's
own: every frame reaches keyframe selection (nothing lost at DDS level, in the decoding queue or
uncounted), and the node's services and ``~/status`` stay responsive. The bounds
(:data:`~panoimager_ros.eval.node_stream_targets.CI_BOUNDS`) are generous for a loaded 2-core
machine; the regression they guard against took services to 0.5-1.7 s and lost frames. A run
that misses is run once more (a neighbour's burst of CPU on a shared machine starves the
subscriber for a moment; a regression misses twice), and both runs are printed. The full
targets, over three runs, are ``python -m panoimager_ros.eval.node_stream_targets``.
"""

from __future__ import annotations

import os

import pytest

from panoimager_ros.eval.node_stream_targets import CI_BOUNDS, misses, run_stream

pytest.importorskip("rclpy")


RUNS = 2  # the second run only when the first misses


def _lost(r: dict) -> int:
    drops = r["drops"]
    return int(drops.get("dds_sequence_gap", 0) + drops.get("dds_sample_lost", 0) + drops.get("queue_full", 0))


@pytest.fixture(scope="module")
def stream_result() -> dict:
    os.environ.setdefault("ROS_LOG_DIR", "/tmp/panoimager_test_ros_log")
    for k in range(RUNS):
        r = run_stream(1920, "raw", 10.0, duration=15.0, job_after=0.0)
        print(f"node_stream run {k + 1}: lost {_lost(r)}, misses {misses(r, CI_BOUNDS)}, load {r.get('load_start')}")
        if _lost(r) == 0 and not misses(r, CI_BOUNDS):
            break
    return r


def test_every_frame_reaches_keyframe_selection(stream_result):
    r = stream_result
    drops = r["drops"]
    assert r["published"] >= 140, r
    assert drops.get("dds_sequence_gap", 0) == drops.get("dds_sample_lost", 0) == drops.get("queue_full", 0) == 0, r
    assert r["uncounted_losses"] == 0, r
    assert r["received"] + r["thinned"] == r["published"], r
    assert r["buffer_size"] >= 4, r  # the rotating camera gives a keyframe every 20 degrees


def test_services_and_status_stay_responsive(stream_result):
    assert misses(stream_result, CI_BOUNDS) == [], stream_result
    assert stream_result["latency_before_job"]["n"] >= 40, stream_result  # ~4 calls a second for 15 s
