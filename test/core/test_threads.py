"""The ordered thread map: input order, the first error, the worker count."""

from __future__ import annotations

import time

import pytest

from panoimager_ros.core.errors import ConfigError
from panoimager_ros.core.threads import MAX_AUTO_WORKERS, ordered_map, resolve_workers


def test_results_come_in_input_order_whatever_finishes_first() -> None:
    def slow_first(x: int) -> int:
        time.sleep(0.02 * (5 - x))
        return x * x

    assert ordered_map(slow_first, [0, 1, 2, 3, 4], 3) == [0, 1, 4, 9, 16]
    assert ordered_map(slow_first, [], 2) == []


def test_the_first_error_in_input_order_raises() -> None:
    def boom(x: int) -> int:
        if x in (1, 3):
            raise ValueError(f"item {x}")
        return x

    with pytest.raises(ValueError, match="item 1"):
        ordered_map(boom, [0, 1, 2, 3], 2)


def test_worker_counts() -> None:
    assert resolve_workers(3) == 3
    assert 1 <= resolve_workers(0) <= MAX_AUTO_WORKERS
    for bad in (-1, 1.5, True):
        with pytest.raises(ConfigError, match="workers"):
            resolve_workers(bad)  # type: ignore[arg-type]
