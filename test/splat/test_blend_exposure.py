"""Tests of panoimager_ros/splat/blend_exposure.py: the captures' levels made to agree before a blend.

Captures of one textured scene, each at a known per-channel exposure: the gains must undo those
exposures relative to the capture nearest to the view, leave clipped pixels and captures with too
little overlap out, and reach the blend (a view at a darker capture keeps its levels, a novel
view between differently exposed captures is closer to the truth than the plain blend).
"""

from __future__ import annotations

import numpy as np
import pytest

from panoimager_ros.core.errors import InputError
from panoimager_ros.eval.metrics import psnr
from panoimager_ros.splat.blend_config import PhotoBlendConfig
from panoimager_ros.splat.blend_exposure import MIN_PIXELS, nearest_reference, source_gains
from panoimager_ros.splat.photo_blend import SourcePhoto, blend_photos
from panoimager_ros.synthetic.scenes import make_capture, render_scene_erp
from panoimager_ros.synthetic.trajectories import TrajectoryKind

EXPOSURE = np.array([[1.0, 1.0, 1.0], [0.8, 0.85, 0.9], [1.15, 1.1, 1.2]])  # (n, 3)


def _views(h: int = 40, w: int = 80, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(weights (3, h, w), colours (3, h, w, 3)): one scene seen by three captures at EXPOSURE."""
    rng = np.random.default_rng(seed)
    scene = rng.uniform(0.1, 0.75, (h, w, 3))
    weights = rng.uniform(0.5, 1.0, (3, h, w))
    return weights, (scene[None] * EXPOSURE[:, None, None]).astype(np.float32)


def test_gains_undo_the_exposures_relative_to_the_nearest_capture() -> None:
    weights, colours = _views()
    gains = source_gains(weights, colours, np.array([2.0, 0.0, 2.0]), 0.1)  # capture 1 is at the view
    np.testing.assert_allclose(gains * EXPOSURE, np.tile(EXPOSURE[1], (3, 1)), rtol=2e-3)
    near_0 = source_gains(weights, colours, np.array([0.0, 2.0, 2.0]), 0.1)
    np.testing.assert_allclose(near_0[0], 1.0, atol=2e-3)  # a captured view keeps its own levels
    np.testing.assert_allclose(near_0 * EXPOSURE, np.ones((3, 3)), rtol=2e-3)


def test_clipped_pixels_are_left_out() -> None:
    weights, colours = _views()
    colours[2, :20] = 1.0  # capture 2 blown out over half the view
    gains = source_gains(weights, colours, np.array([0.0, 2.0, 2.0]), 0.1)
    np.testing.assert_allclose(gains * EXPOSURE, np.ones((3, 3)), rtol=5e-3)


def test_a_capture_with_too_little_overlap_keeps_its_level() -> None:
    weights, colours = _views()
    weights[2] = 0.0
    weights[2].flat[: MIN_PIXELS - 1] = 1.0  # seen at too few pixels to judge
    gains = source_gains(weights, colours, np.array([0.0, 2.0, 2.0]), 0.1)
    np.testing.assert_allclose(gains[2], 1.0, atol=2e-3)
    np.testing.assert_allclose(gains[1] * EXPOSURE[1], 1.0, rtol=2e-3)


def test_the_reference_leans_on_the_nearest_seen_capture() -> None:
    gains = np.array([[2.0, 2.0, 2.0], [0.5, 0.5, 0.5]])
    np.testing.assert_allclose(nearest_reference(gains, np.array([True, True]), np.array([0.0, 3.0]), 0.1), 2.0,
                               rtol=1e-3)
    np.testing.assert_allclose(nearest_reference(gains, np.array([False, True]), np.array([0.0, 3.0]), 0.1), 0.5)
    np.testing.assert_allclose(nearest_reference(gains, np.array([True, True]), np.array([1.0, 1.0]), 0.1), 1.0)
    np.testing.assert_allclose(nearest_reference(gains, np.array([False, False]), np.array([0.0, 3.0]), 0.1), 1.0)


def test_bad_shapes_are_named() -> None:
    weights, colours = _views()
    with pytest.raises(InputError, match="blend gains"):
        source_gains(weights, colours[:2], np.zeros(3), 0.1)
    with pytest.raises(InputError, match="blend gains"):
        source_gains(weights, colours, np.zeros(2), 0.1)


H = 48


@pytest.fixture(scope="module")
def capture():
    return make_capture(TrajectoryKind.ORBIT, 4, H, seed=0, radius=0.4)


def _sources(cap, exposure: np.ndarray) -> list[SourcePhoto]:
    out = []
    for p, level in zip(cap.panoramas, exposure):
        rgb, depth = render_scene_erp(cap.scene, p.world_from_cam_gt, H, 2 * H, 2)
        out.append(SourcePhoto(np.clip(rgb / 255.0 * level, 0, 1), np.asarray(depth, np.float64),
                               np.asarray(p.world_from_cam_gt, np.float64)))
    return out


def test_the_blend_takes_the_gains(capture) -> None:
    levels = np.array([[0.75, 0.8, 0.85], [1.0, 1.0, 1.0], [1.2, 1.15, 1.1], [0.9, 1.0, 1.1]])
    sources = _sources(capture, levels)
    band = slice(H // 6, H - H // 6)
    at = np.array(capture.panoramas[0].world_from_cam_gt, np.float64)  # a view at the dark capture
    rgb, depth = render_scene_erp(capture.scene, at, H, 2 * H, 2)
    truth = np.clip(rgb / 255.0 * levels[0], 0, 1)
    grey = np.full_like(truth, 0.5)
    on = blend_photos(grey, np.asarray(depth, np.float64), at, sources)
    off = blend_photos(grey, np.asarray(depth, np.float64), at, sources, PhotoBlendConfig(exposure=False))
    assert on.gains is not None and off.gains is None
    np.testing.assert_allclose(on.gains[0], 1.0, atol=0.01)  # the view keeps the capture's own levels
    np.testing.assert_allclose(on.gains[1:] * levels[1:], np.tile(levels[0], (3, 1)), rtol=0.05)
    assert psnr(truth[band], on.image[band], data_range=1.0) > psnr(truth[band], off.image[band], data_range=1.0) + 3


def test_candidates_with_other_captures_are_named(capture) -> None:
    from panoimager_ros.splat.photo_blend import blend_candidates

    sources = _sources(capture, np.ones((4, 3)))
    at = np.array(capture.panoramas[0].world_from_cam_gt, np.float64)
    depth = sources[0].depth
    with pytest.raises(InputError, match="same captures"):
        blend_candidates(np.zeros((H, 2 * H, 3)), [(depth, sources), (depth, sources[:3])], at)
    one = blend_candidates(np.zeros((H, 2 * H, 3)), [(depth, sources[:1])], at)
    assert one.gains is None  # a single capture has nothing to agree with
