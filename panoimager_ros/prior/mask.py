"""Where the panoramas show the capture rig itself (``prior.mask``): pixels that move with the camera.

A robot body or a tripod at the nadir, or fingers in a hand-held shot, appear at the same pixels
in every panorama; features there match with zero motion and pull the poses towards identity.
``MaskConfig`` names them once for all panoramas: a nadir cap (every direction within
``nadir_deg`` of straight down) and/or an ERP mask image of any 2:1 size (white = ignore).
The classical prior detects no features there; the ignore mask is exposed on the prior result
(``diagnostics.extra["ignore_mask"]``, (H, W) bool at the panorama size) for the later stages.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from panoimager_ros.core.errors import ConfigError, InputError
from panoimager_ros.geometry.erp import erp_directions


@dataclass
class MaskConfig:
    """Pixels every panorama should ignore (the capture rig)."""

    nadir_deg: float = 0.0  # ignore directions within this angle of the nadir (deg; 0 = off): a tripod, a robot's body
    image: str = ""  # path of an ERP mask image (white = ignore), any 2:1 size; "" = none
    auto_nadir_deg: float = 0.0  # with neither set, a rig the run finds at the nadir (prior/rig_check.py) is
    #   masked within this angle of straight down (deg; 0 = only warn; 20 for a tripod)

    def __post_init__(self) -> None:
        for name in ("nadir_deg", "auto_nadir_deg"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0.0 <= float(value) < 90.0:
                raise ConfigError(f"prior.mask.{name}", f"must lie in [0, 90), got {value!r}")
        if self.image and not Path(self.image).is_file():
            raise ConfigError("prior.mask.image", f"expected an ERP mask image file, {self.image!r} does not exist")

    @property
    def enabled(self) -> bool:
        """True when any pixel is masked out."""
        return float(self.nadir_deg) > 0.0 or bool(self.image)


def _load_mask_image(path: str) -> np.ndarray:
    import cv2

    img = cv2.imread(path, cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise InputError(path, "expected a readable mask image (white = ignore)")
    if img.shape[1] != 2 * img.shape[0]:
        raise InputError(path, f"expected a 2:1 ERP mask image, got {img.shape[1]}x{img.shape[0]}")
    return img


def ignore_mask(cfg: MaskConfig, height: int, width: int) -> np.ndarray | None:
    """(height, width) bool ERP mask, True = ignore; None when the config masks nothing."""
    if not cfg.enabled:
        return None
    out = np.zeros((height, width), bool)
    if float(cfg.nadir_deg) > 0.0:
        down = erp_directions(height, width)[..., 1]  # optical +y = down
        out |= down > np.cos(np.radians(float(cfg.nadir_deg)))
    if cfg.image:
        import cv2

        img = cv2.resize(_load_mask_image(cfg.image), (width, height), interpolation=cv2.INTER_NEAREST)
        out |= img >= 128
    return out


def kept_masks(cfg: MaskConfig, images: Sequence[np.ndarray]) -> list[np.ndarray | None]:
    """Per image (H, W, ...), its (H, W) bool of the directions ``cfg`` keeps (True = judged); None keeps all."""
    ignored = [ignore_mask(cfg, *np.asarray(img).shape[:2]) for img in images]
    return [None if m is None else ~m for m in ignored]
