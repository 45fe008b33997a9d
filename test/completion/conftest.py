"""Shared fixtures of the completion tests: a tiny ground-truth capture with an oracle prior."""

from __future__ import annotations

import numpy as np
import pytest

from panoimager_ros.geometry.charts import ChartConfig, decompose
from panoimager_ros.prior.oracle import OraclePrior
from panoimager_ros.synthetic.scenes import TrajectoryKind, make_capture


@pytest.fixture(scope="session")
def small_capture():
    """(capture, charts, prior): 3 orbit panoramas of 64 x 128, 18 charts of 32 px each."""
    cap = make_capture(TrajectoryKind.ORBIT, num_panos=3, height=64)
    charts = [c for p in cap.panoramas for c in decompose(p.image, p.index, ChartConfig(size=32))]
    prior = OraclePrior().estimate(cap.panoramas, charts)
    return cap, charts, prior


def rng(seed: int = 0) -> np.random.Generator:
    return np.random.default_rng(seed)
