"""Tests of panoimager_ros/core/keyframes.py: yaw from circular shifts, diversity selection, online buffer."""

from __future__ import annotations

import numpy as np
import pytest

from panoimager_ros.core.errors import InputError
from panoimager_ros.core.keyframes import KeyframeBuffer, select_keyframes, thumbnail, yaw_and_residual


def _pano(seed: int, h: int = 64) -> np.ndarray:
    rng = np.random.default_rng(seed)
    base = rng.random((8, 16, 3))
    import cv2

    return (cv2.resize(base, (2 * h, h), interpolation=cv2.INTER_CUBIC).clip(0, 1) * 255).astype(np.uint8)


def test_thumbnail_shape_and_bad_input() -> None:
    assert thumbnail(_pano(0)).shape == (32, 64)
    with pytest.raises(InputError, match="^keyframe image:"):
        thumbnail(np.zeros((10, 10, 3), np.uint8))


def test_yaw_known_value_from_column_shift() -> None:
    p = _pano(1)
    shifted = np.roll(p, p.shape[1] // 4, axis=1)  # 90 deg
    yaw, res = yaw_and_residual(thumbnail(shifted), thumbnail(p))
    assert abs(abs(yaw) - 90.0) < 360.0 / 64 + 1e-9
    assert res < 0.05


def test_select_keyframes_skips_duplicates() -> None:
    a, b, c = _pano(1), _pano(2), _pano(3)
    frames = [a, a.copy(), a.copy(), b, b.copy(), c]
    picked = select_keyframes(frames, 3)
    assert sorted({0, 1, 2}.intersection(picked)) == [0]
    assert 5 in picked and len(set(picked) & {3, 4}) == 1
    assert select_keyframes(frames[:2], 4) == [0, 1]


def test_buffer_rejects_near_duplicates_and_stays_bounded() -> None:
    buf = KeyframeBuffer(capacity=3, min_rotation_deg=20.0)
    assert buf.offer(0.0, _pano(1))
    assert not buf.offer(0.1, _pano(1))  # same view
    for i, s in enumerate([2, 3, 4, 5, 6]):
        buf.offer(1.0 + i, _pano(s))
    assert len(buf) == 3
    assert buf.ordered()[0][0] == 0.0  # the anchor frame is kept
    stamps = [s for s, _ in buf.ordered()]
    assert stamps == sorted(stamps)
    buf.clear()
    assert len(buf) == 0
