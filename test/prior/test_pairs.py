"""prior/pairs.py: the a-contrario significance of a pair model."""

from __future__ import annotations

import math

import pytest

from panoimager_ros.prior.pairs import log10_nfa


def _exact(n: int, k: int, sample: int, p: float, hypotheses: int) -> float:
    m, j = n - sample, k - sample
    tail = sum(math.comb(m, x) * p ** x * (1 - p) ** (m - x) for x in range(j, m + 1))
    return math.log10(hypotheses) + math.log10(tail)


@pytest.mark.parametrize("rotation", [False, True])
def test_matches_the_exact_binomial_tail_on_small_counts(rotation: bool) -> None:
    thr = math.radians(0.5)
    p = (1 - math.cos(thr)) / 2 if rotation else math.sin(thr)
    for n, k in ((40, 12), (120, 30), (300, 9)):
        assert log10_nfa(n, k, 5, thr, 1000, rotation) == pytest.approx(_exact(n, k, 5, p, 1000), abs=1e-9)


def test_thousands_of_matches_do_not_overflow() -> None:
    """A rotation scan at 1024x512 gives thousands of matches; comb() * p**x overflowed a float there."""
    thr = math.radians(0.5)
    strong = log10_nfa(6000, 3000, 5, thr, 200_000, rotation=False)
    weak = log10_nfa(6000, 120, 5, thr, 200_000, rotation=False)  # about the chance count (m p = 52)
    assert math.isfinite(strong) and strong < -1000  # overwhelmingly significant
    assert weak < log10_nfa(6000, 60, 5, thr, 200_000, rotation=False)  # more inliers, less likely by chance
    assert log10_nfa(6000, 60, 5, thr, 200_000, rotation=False) > 0  # at the chance level: not significant
    assert log10_nfa(6000, 5, 5, thr, 200_000, rotation=False) == math.inf  # no inlier beyond the sample
