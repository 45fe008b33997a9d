"""A capture rig at the nadir, found by its sameness: a tripod or a robot body sits at the same pixels
of every panorama, while the floor under a moving or turning camera does not.

The grey ERP band within ``CAP_DEG`` of straight down is compared between every two panoramas
(zero-normalised cross-correlation at ``HEIGHT`` rows). Measured: the ZInD tripod photos agree at a
median of 0.81, the Chester set at 0.98; the rendered scans (rotation, line, orbit, yard) at 0.15 or
less (``python -m panoimager_ros.eval.bench_rig``). Above ``AGREEMENT``, unless a mask is set, the run warns, and
with ``prior.mask.auto_nadir_deg`` > 0 masks the nadir itself and says so.
"""

from __future__ import annotations

import dataclasses
import itertools
from collections.abc import Sequence

import numpy as np

from panoimager_ros.prior.mask import MaskConfig

CAP_DEG = 25.0  # the band compared: directions within this angle of the nadir
AGREEMENT = 0.6  # median pairwise ZNCC above which the nadir is taken for a rig
HEIGHT = 64  # ERP rows the panoramas are compared at


def _nadir_band(image: np.ndarray, cap_deg: float, height: int) -> np.ndarray:
    """(rows, 2 height) float64 grey of the ERP band within ``cap_deg`` of the nadir."""
    import cv2

    small = cv2.resize(np.asarray(image), (2 * height, height), interpolation=cv2.INTER_AREA)
    grey = cv2.cvtColor(small, cv2.COLOR_RGB2GRAY).astype(np.float64)
    return grey[int(round(height * (1.0 - cap_deg / 180.0))):]


def nadir_agreement(images: Sequence[np.ndarray], cap_deg: float = CAP_DEG, height: int = HEIGHT) -> float | None:
    """Median over pairs of panoramas ((H, 2H, 3) uint8 RGB) of the ZNCC of their nadir bands; None with fewer
    than 2 panoramas. A flat band (no variance) agrees with nothing (0).
    """
    if len(images) < 2:
        return None
    bands = [b - b.mean() for b in (_nadir_band(img, cap_deg, height) for img in images)]
    scores = []
    for a, b in itertools.combinations(bands, 2):
        den = float(np.sqrt(np.sum(a * a) * np.sum(b * b)))
        scores.append(float(np.sum(a * b)) / den if den > 1e-9 else 0.0)
    return float(np.median(scores))


def rig_mask(images: Sequence[np.ndarray], mask: MaskConfig) -> tuple[MaskConfig, str | None]:
    """The mask a run uses and its warning line (None: nothing to say).

    With a mask set, or a nadir that varies, ``mask`` unchanged and no line. A rig found: masked within
    ``mask.auto_nadir_deg`` of straight down, and the line says so; with ``auto_nadir_deg`` 0, ``mask``
    unchanged and the line says how to mask it.
    """
    if mask.enabled:
        return mask, None
    agreement = nadir_agreement(images)
    if agreement is None or agreement < AGREEMENT:
        return mask, None
    found = (f"panoramas: the view within {CAP_DEG:g} deg of straight down looks alike in all {len(images)} "
             f"(median agreement {agreement:.2f} >= {AGREEMENT}): a tripod or robot body")
    auto = float(mask.auto_nadir_deg)
    if auto > 0.0:
        return (dataclasses.replace(mask, nadir_deg=auto),
                f"{found}; masked within {auto:g} deg of straight down (prior.mask.auto_nadir_deg; a larger rig: "
                "--set prior.mask.nadir_deg=30; keep it: --set prior.mask.auto_nadir_deg=0)")
    return mask, (f"{found} there is fitted as floaters that other views see; "
                  "mask it with --set prior.mask.nadir_deg=20")
