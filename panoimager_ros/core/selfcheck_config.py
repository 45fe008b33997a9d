"""The self-check's thresholds (``selfcheck.*`` keys): configuration, below the check itself (pipeline/selfcheck.py)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from panoimager_ros.core.errors import ConfigError


@dataclass
class SelfCheckConfig:
    """Thresholds of the self-check (``selfcheck.*`` keys)."""

    enabled: bool = True  # re-render every input pose after the fit and compare it with its input
    min_psnr_db: float = 25.0  # a panorama re-rendering below this PSNR (dB) gets a warning
    min_coverage: float = 0.98  # ... or one whose covered fraction of directions is below this
    covered_alpha: float = 0.5  # a direction counts as covered (not empty) when the rendered alpha reaches this;
    #   fitted maps are semi-transparent at their own resolution (alpha 0.8-0.97 speckle on the fast preset)
    max_fit_height: int = 256  # cap on the "fit resolution" ERP height (keeps the check cheap)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.min_psnr_db) and self.min_psnr_db >= 0.0):
            raise ConfigError("selfcheck.min_psnr_db", f"must be a finite number >= 0, got {self.min_psnr_db}")
        for key in ("min_coverage", "covered_alpha"):
            val = getattr(self, key)
            if not 0.0 <= val <= 1.0:
                raise ConfigError(f"selfcheck.{key}", f"must lie in [0, 1], got {val}")
        if not isinstance(self.max_fit_height, int) or self.max_fit_height < 8:
            raise ConfigError("selfcheck.max_fit_height", f"must be an integer >= 8, got {self.max_fit_height!r}")
