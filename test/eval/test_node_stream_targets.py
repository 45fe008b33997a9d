"""The streaming targets' verdict (panoimager_ros/eval/node_stream_targets.py), on made-up summaries."""

from __future__ import annotations

import copy
from typing import Any

import pytest

from panoimager_ros.eval.node_stream_targets import CI_BOUNDS, ISSUE_TARGETS, misses


def _good() -> dict[str, Any]:
    return {"reached_ratio": 1.0, "drops": {"job_running": 150}, "uncounted_losses": 0,
            "latency_before_job": {"n": 58, "max_ms": 40.0}, "latency_during_job": {"n": 60, "max_ms": 70.0},
            "status_max_gap_s": 0.52, "graph": {"isolated": True}}


def test_a_run_that_meets_everything_misses_nothing():
    assert misses(_good(), ISSUE_TARGETS) == []


@pytest.mark.parametrize(("path", "value", "phrase"), [
    (("reached_ratio",), 0.98, "reach 0.98"),
    (("reached_ratio",), None, "reach None"),
    (("drops", "dds_sequence_gap"), 1, "1 DDS losses"),
    (("drops", "dds_sample_lost"), 3, "3 DDS losses"),
    (("uncounted_losses",), 2, "2 frames lost and not counted"),
    (("latency_before_job", "max_ms"), 100.0, "latency_before_job max 100.0 ms"),
    (("latency_during_job", "max_ms"), 870.0, "latency_during_job max 870.0 ms"),
    (("status_max_gap_s",), 0.6, "status gap 0.6 s"),
    (("graph", "isolated"), False, "not isolated"),
])
def test_each_target_missed_is_named(path, value, phrase):
    r = copy.deepcopy(_good())
    d = r
    for key in path[:-1]:
        d = d[key]
    d[path[-1]] = value
    out = misses(r, ISSUE_TARGETS)
    assert len(out) == 1 and out[0].startswith(phrase), out


def test_a_phase_without_calls_is_not_judged():
    r = _good()
    r["latency_during_job"] = {"n": 0}
    assert misses(r, ISSUE_TARGETS) == []


def test_ci_bounds_are_looser_than_the_targets_but_still_bite():
    r = _good()
    r["latency_before_job"]["max_ms"] = 400.0  # a loaded machine: over the target, under the CI bound
    assert misses(r, ISSUE_TARGETS) and not misses(r, CI_BOUNDS)
    r["latency_before_job"]["max_ms"] = 1655.0  # the regression's worst call
    assert misses(r, CI_BOUNDS) == ["latency_before_job max 1655.0 ms >= 1000 ms"]
