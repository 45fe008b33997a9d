"""The fit's step policy: which views a step draws, and when a flat loss ends the fit.

:class:`ViewOrder` draws views in a seeded random order, reshuffled every epoch (one pass over
the views); with one view per step it makes exactly the numpy calls of the original loop, so the
default fit is unchanged. :class:`ConvergenceTracker` averages the total loss over each epoch
and says when ``splat.convergence`` asks the fit to stop (see :class:`.config.ConvergenceStop`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from panoimager_ros.splat.config import ConvergenceStop


class ViewOrder:
    """Views drawn without replacement from a permutation, a new one when it runs out."""

    def __init__(self, rng: np.random.Generator, n_views: int) -> None:
        self.rng = rng
        self.n_views = n_views
        self.order: list[int] = []

    def draw(self, b: int) -> list[int]:
        """The next b (<= n_views) distinct view indices.

        When the permutation runs out mid-step, the views already drawn for this step are put at the
        end of the new epoch (drawn last), so a step never renders a view twice and every epoch still
        renders each view once.
        """
        picked: list[int] = []
        for _ in range(b):
            if not self.order:
                self.order = list(self.rng.permutation(self.n_views))
                if picked:  # pop() takes from the back: the already drawn ones go to the front
                    self.order = [k for k in self.order if k in picked] + [k for k in self.order if k not in picked]
            picked.append(int(self.order.pop()))
        return picked


@dataclass
class ConvergenceTracker:
    """Epoch means of the total loss and the stop rule of ``splat.convergence``."""

    cfg: ConvergenceStop
    n_views: int  # views per epoch
    start_step: int  # an epoch is compared with the previous one only when that one closed at step >= this - 1
    epoch_means: list[float] = field(default_factory=list)  # mean total loss of each closed epoch
    epoch_end_steps: list[int] = field(default_factory=list)  # the step that closed each epoch
    flat: int = 0  # consecutive judged epochs that improved by less than the tolerance
    _sum: float = 0.0
    _count: int = 0
    _resets: int = 0  # opacity resets seen when the last epoch closed
    _judge_next: bool = False  # whether the next closed epoch may be compared with the last

    def add(self, total: float, n: int, step: int, resets: int) -> bool:
        """Add a good step's mean total loss over its n views; True when the fit should stop now."""
        self._sum += total * n
        self._count += n
        if self._count < self.n_views:
            return False
        mean = self._sum / self._count
        self._sum, self._count = 0.0, 0
        comparable = self._judge_next and resets == self._resets
        if comparable:
            prev = self.epoch_means[-1]
            gain = (prev - mean) / max(abs(prev), 1e-12)
            self.flat = self.flat + 1 if gain < self.cfg.tolerance else 0
        else:
            self.flat = 0
        self.epoch_means.append(mean)
        self.epoch_end_steps.append(step)
        self._resets = resets
        self._judge_next = math.isfinite(mean) and step + 1 >= self.start_step  # a reference for the next
        return self.cfg.enabled and self.flat >= self.cfg.patience

    def reason(self, step: int) -> str:
        """The stop_reason of a convergence stop at this step."""
        return (f"converged at step {step + 1}: the epoch mean total loss improved by less than "
                f"{self.cfg.tolerance:g} (relative) for {self.flat} epochs")
