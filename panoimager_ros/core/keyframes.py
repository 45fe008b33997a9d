"""Keyframe selection by viewpoint diversity, without poses.

For a level 360-degree camera a yaw rotation is a circular column shift of the
ERP image. Two frames are compared on small grey thumbnails: the yaw that best
aligns them (circular cross-correlation over columns, found with an FFT) and the
photometric residual left after that alignment (a cue for translation and
parallax). The viewpoint distance is

    d(a, b) = |yaw_ab| / yaw_scale_deg + residual_ab / residual_scale

and keyframes are chosen by farthest-point sampling on d, starting from the
first frame, so that near-duplicates are never picked while more diverse
frames exist. :class:`KeyframeBuffer` is the bounded online form used by the
node.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from panoimager_ros.core.errors import InputError

THUMB_HEIGHT = 32  # thumbnail rows (columns = 2x)


def thumbnail(image: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 ERP -> (32, 64) float32 zero-mean, unit-std grey thumbnail."""
    if image.ndim != 3 or image.shape[1] != 2 * image.shape[0]:
        raise InputError("keyframe image", f"expected an (H, 2H, 3) ERP image, got shape {image.shape}")
    grey = cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2GRAY).astype(np.float32)
    small = cv2.resize(grey, (2 * THUMB_HEIGHT, THUMB_HEIGHT), interpolation=cv2.INTER_AREA)
    small -= small.mean()
    std = small.std()
    return small / std if std > 1e-6 else small


def yaw_and_residual(thumb_a: np.ndarray, thumb_b: np.ndarray) -> tuple[float, float]:
    """Best circular yaw (deg, b rotated onto a) and the mean abs residual after alignment."""
    width = thumb_a.shape[1]
    corr = np.fft.irfft(np.fft.rfft(thumb_a, axis=1) * np.conj(np.fft.rfft(thumb_b, axis=1)), n=width, axis=1).sum(0)
    shift = int(np.argmax(corr))
    residual = float(np.abs(thumb_a - np.roll(thumb_b, shift, axis=1)).mean())
    yaw = shift * 360.0 / width
    return (yaw - 360.0 if yaw > 180.0 else yaw), residual


@dataclass
class DiversityMetric:
    """Distance between two thumbnails: yaw difference plus the residual after aligning the yaw."""

    yaw_scale_deg: float = 90.0  # this much yaw counts as one unit of distance
    residual_scale: float = 0.5  # this much aligned residual (thumbnail std units) counts as one unit

    def distance(self, thumb_a: np.ndarray, thumb_b: np.ndarray) -> float:
        """Diversity distance between two thumbnails (0 = the same view)."""
        yaw, res = yaw_and_residual(thumb_a, thumb_b)
        return abs(yaw) / self.yaw_scale_deg + res / self.residual_scale


def select_keyframes(images: list[np.ndarray], count: int, metric: DiversityMetric | None = None) -> list[int]:
    """Indices (sorted) of ``count`` frames chosen by farthest-point sampling on viewpoint distance."""
    if count < 1:
        raise InputError("keyframe count", f"expected at least 1, got {count}")
    if len(images) <= count:
        return list(range(len(images)))
    metric = metric or DiversityMetric()
    thumbs = [thumbnail(im) for im in images]
    chosen = [0]
    best = np.array([metric.distance(thumbs[0], t) for t in thumbs])
    while len(chosen) < count:
        nxt = int(np.argmax(best))
        chosen.append(nxt)
        best = np.minimum(best, [metric.distance(thumbs[nxt], t) for t in thumbs])
        best[chosen] = -1.0
    return sorted(chosen)


@dataclass
class KeyframeBuffer:
    """Bounded buffer keeping the most viewpoint-diverse frames of a stream.

    A frame is accepted when its yaw to every kept frame is at least
    ``min_rotation_deg`` or its aligned residual shows a new viewpoint. When the
    buffer is full, the frame whose nearest neighbour is closest is evicted
    (possibly the new one).
    """

    capacity: int = 4  # N_p keyframes kept (3-6)
    min_rotation_deg: float = 20.0  # minimum yaw between kept frames unless parallax says otherwise
    min_residual: float = 0.35  # aligned residual that counts as a new viewpoint regardless of yaw
    metric: DiversityMetric = field(default_factory=DiversityMetric)
    frames: list[tuple[float, np.ndarray]] = field(default_factory=list)  # (stamp_s, image)
    _thumbs: list[np.ndarray] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.frames)

    def clear(self) -> None:
        """Forget every buffered frame."""
        self.frames.clear()
        self._thumbs.clear()

    def offer(self, stamp_s: float, image: np.ndarray) -> bool:
        """Offer a frame; return True if it was kept."""
        th = thumbnail(image)
        for kept in self._thumbs:
            yaw, res = yaw_and_residual(kept, th)
            if abs(yaw) < self.min_rotation_deg and res < self.min_residual:
                return False
        self.frames.append((stamp_s, image))
        self._thumbs.append(th)
        if len(self.frames) > self.capacity:
            victim = self._most_redundant()
            del self.frames[victim]
            del self._thumbs[victim]
            return victim != len(self.frames)
        return True

    def _most_redundant(self) -> int:
        n = len(self._thumbs)
        d = np.full((n, n), np.inf)
        for i in range(n):
            for j in range(i + 1, n):
                d[i, j] = d[j, i] = self.metric.distance(self._thumbs[i], self._thumbs[j])
        nearest = d.min(axis=1)
        nearest[0] = np.inf  # keep the first frame: it anchors the world frame
        return int(np.argmin(nearest))

    def ordered(self) -> list[tuple[float, np.ndarray]]:
        """Kept frames in time order."""
        return sorted(self.frames, key=lambda f: f[0])
