"""A thread pool for the independent pieces of a stage (panoramas, pairs), results in input order.

The prior's pieces spend their time in NumPy and OpenCV, which release the GIL, so on 2 cores two
threads run them about twice as fast. Each piece owns its random generator (seeded per piece), and
results are gathered in input order, so a run is the same with any number of workers.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import TypeVar

from panoimager_ros.core.errors import ConfigError

T = TypeVar("T")
R = TypeVar("R")
MAX_AUTO_WORKERS = 4  # workers = 0 takes one per CPU core, at most this many


def resolve_workers(workers: int) -> int:
    """The thread count for a ``workers`` setting: itself when >= 1, one per core (<= 4) when 0."""
    if not isinstance(workers, int) or isinstance(workers, bool) or workers < 0:
        raise ConfigError("workers", f"must be an integer >= 0 (0 = one per CPU core), got {workers!r}")
    return workers if workers > 0 else max(1, min(os.cpu_count() or 1, MAX_AUTO_WORKERS))


def ordered_map(fn: Callable[[T], R], items: Sequence[T], workers: int) -> list[R]:
    """``[fn(x) for x in items]``, on ``resolve_workers(workers)`` threads; the first error (in input order) raises."""
    n = min(resolve_workers(workers), len(items))
    if n <= 1:
        return [fn(x) for x in items]
    with ThreadPoolExecutor(max_workers=n, thread_name_prefix="panoimager") as pool:
        futures = [pool.submit(fn, x) for x in items]
        return [f.result() for f in futures]
