"""The node's streaming targets, judged over repeated runs (BENCHMARKS.md, the node on real streams).

    .venv/bin/python -m panoimager_ros.eval.node_stream_targets --repeat 3        # the kept matrix
    .venv/bin/python -m panoimager_ros.eval.node_stream_targets --repeat 1 --duration 45 --job-after 10

Each run is one :mod:`panoimager_ros.eval.node_stream` process (Fast DDS defaults, a domain of
its own), for the two target streams: 3840×1920 JPEG at 30 Hz and 1920×960 raw at 10 Hz. A run
meets the targets when the frames reach keyframe selection at the rate it takes in
(``reached_ratio``), DDS loses nothing, every service call before and during the job answers in
time, ``~/status`` keeps its 2 Hz, and nobody else was on the run's domain. Prints one table
row per run and a verdict per run; exit 1 when any run misses.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from dataclasses import dataclass
from typing import Any

TARGET_STREAMS = ((3840, "jpeg", 30.0), (1920, "raw", 10.0))  # (width, codec, Hz) the node is held to


@dataclass(frozen=True)
class StreamTargets:
    """What one streaming run must reach."""

    min_reach: float = 0.99  # frames decoded per second before the job / the rate keyframe selection takes in
    max_dds_losses: int = 0  # DDS sequence gaps or lost samples
    max_call_ms: float = 100.0  # every service call, before and during the job
    max_status_gap_s: float = 0.6  # largest interval between ~/status messages (published at 2 Hz)


ISSUE_TARGETS = StreamTargets()  # on a quiet 2-core machine
CI_BOUNDS = StreamTargets(min_reach=0.9, max_call_ms=1000.0, max_status_gap_s=2.0)  # a loaded 2-core machine


def misses(result: dict[str, Any], targets: StreamTargets) -> list[str]:
    """The targets a node_stream result misses, one phrase each ([] = all met)."""
    out = []
    reach = result.get("reached_ratio")
    if reach is None or reach < targets.min_reach:
        out.append(f"reach {reach} < {targets.min_reach}")
    drops = result.get("drops", {})
    dds = max(drops.get("dds_sequence_gap", 0), drops.get("dds_sample_lost", 0))
    if dds > targets.max_dds_losses:
        out.append(f"{dds} DDS losses > {targets.max_dds_losses}")
    if result.get("uncounted_losses", 0) != 0:
        out.append(f"{result['uncounted_losses']} frames lost and not counted")
    for phase in ("latency_before_job", "latency_during_job"):
        lat = result.get(phase, {})
        if lat.get("n", 0) and lat["max_ms"] >= targets.max_call_ms:
            out.append(f"{phase} max {lat['max_ms']} ms >= {targets.max_call_ms:g} ms")
    gap = result.get("status_max_gap_s")
    if gap is None or gap >= targets.max_status_gap_s:
        out.append(f"status gap {gap} s >= {targets.max_status_gap_s} s")
    if not result.get("graph", {}).get("isolated", False):
        out.append(f"not isolated: {result.get('graph')}")
    return out


def run_stream(width: int, codec: str, rate: float, duration: float, job_after: float,
               extra: list[str] | None = None) -> dict[str, Any]:
    """One node_stream run in its own process; its JSON summary (RuntimeError when it printed none)."""
    cmd = [sys.executable, "-m", "panoimager_ros.eval.node_stream", "--width", str(width), "--codec", codec,
           "--rate", str(rate), "--duration", str(duration), "--job-after", str(job_after), *(extra or [])]
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False, timeout=duration + 300)
    for line in proc.stdout.splitlines():
        if line.startswith("{"):
            result: dict[str, Any] = json.loads(line)
            return result
    raise RuntimeError(f"node_stream printed no summary (rc {proc.returncode}):\n{proc.stdout}\n{proc.stderr}")


def main(argv: list[str] | None = None) -> int:
    """Run the target streams ``--repeat`` times each; print the rows and the verdicts."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--duration", type=float, default=30.0)
    p.add_argument("--job-after", type=float, default=15.0)
    a = p.parse_args(argv)
    from panoimager_ros.eval.node_stream import row

    failed = 0
    for _ in range(a.repeat):
        for width, codec, rate in TARGET_STREAMS:
            result = run_stream(width, codec, rate, a.duration, a.job_after)
            missed = misses(result, ISSUE_TARGETS)
            failed += bool(missed)
            print(row(result), "met" if not missed else "MISSED: " + "; ".join(missed), flush=True)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
