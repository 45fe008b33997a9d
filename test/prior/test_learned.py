"""Tests of the learned features (panoimager_ros/prior/learned.py) on a small synthetic pair, CPU, seconds.

They need the wheels of requirements-learned.txt (installed by ``make``); without them they skip.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from panoimager_ros.prior import learned as lf
from panoimager_ros.prior import learned_pairs as lp
from panoimager_ros.prior.classical_config import ClassicalConfig
from panoimager_ros.prior.relpose import PairModel


def _textured_erp(h: int, seed: int) -> np.ndarray:
    """A 2:1 ERP of random filled shapes (corners and blobs for any detector)."""
    rng = np.random.default_rng(seed)
    img = np.full((h, 2 * h, 3), 128, np.uint8)
    for _ in range(400):
        c = tuple(int(v) for v in rng.integers(0, 256, 3))
        x, y = int(rng.integers(0, 2 * h)), int(rng.integers(0, h))
        s = int(rng.integers(3, h // 10))
        if rng.random() < 0.5:
            cv2.rectangle(img, (x, y), (x + s, y + s), c, -1)
        else:
            cv2.circle(img, (x, y), s // 2 + 1, c, -1)
    return img


@pytest.fixture(scope="module")
def xfeat() -> None:
    why = lf.unavailable(lf.XFEAT)
    if why is not None:
        pytest.skip(why)


def test_a_yawed_copy_is_matched_and_its_yaw_recovered(xfeat: None) -> None:
    """Rolling an ERP by a quarter of its width is a 90 deg yaw: the learned pair finds that rotation,
    far above the chance level, and its matches index the SIFT bearings followed by the learned ones."""
    a = _textured_erp(192, 0)
    b = np.roll(a, a.shape[1] // 4, axis=1)
    cfg = ClassicalConfig(matcher=lp.Matcher.XFEAT, learned=lp.LearnedConfig(max_keypoints=256, face_px=160,
                                                                             ransac_iterations=500))
    params = lp._extract_params(cfg, lf.XFEAT)
    fa, fb = lf.extract(a, params), lf.extract(b, params)
    assert len(fa) >= 100 and len(fb) >= 100
    assert set(np.unique(fa.face_of)) <= {0, 1, 2, 3, 4}  # the nadir face is dropped
    assert np.allclose(np.linalg.norm(fa.bearings, axis=1), 1.0)
    edge, rec = lp.learned_pair(fa, fb, 0, 1, (7, 11), cfg)
    assert edge is not None, rec.rejected
    assert rec.features == lf.XFEAT and rec.chance_inliers is not None
    assert rec.inliers >= 4 * max(rec.chance_inliers, 1)
    assert edge.pose.model is PairModel.ROTATION
    yaw = np.degrees(np.arctan2(edge.pose.R[0, 2], edge.pose.R[2, 2]))
    assert abs(abs(yaw) - 90.0) < 1.0, yaw
    m = edge.matches[edge.pose.inliers] - np.array([7, 11])
    assert np.all(m >= 0)
    assert np.median(np.degrees(np.arccos(np.clip(np.sum((fa.bearings[m[:, 0]] @ edge.pose.R.T) * fb.bearings[m[:, 1]],
                                                          axis=1), -1, 1)))) < 1.0


def test_unrelated_images_are_not_a_pair(xfeat: None) -> None:
    cfg = ClassicalConfig(matcher=lp.Matcher.XFEAT, learned=lp.LearnedConfig(max_keypoints=256, face_px=160,
                                                                             ransac_iterations=500))
    params = lp._extract_params(cfg, lf.XFEAT)
    fa, fb = lf.extract(_textured_erp(192, 1), params), lf.extract(_textured_erp(192, 2), params)
    edge, rec = lp.learned_pair(fa, fb, 0, 1, (0, 0), cfg)
    assert edge is None and rec.rejected


def test_faces_take_the_configured_width_from_a_large_photo_and_never_upsample_a_small_one() -> None:
    """The defaults (768 px faces) are reached from a photo that resolves them (3500 px: a face's centre pixel is
    ~0.1 deg, finer than 768 px over 100 deg), while a 1024 px panorama gives faces no wider than it resolves
    (an upsampled face adds no detail, only cost); five faces, the nadir dropped."""
    from panoimager_ros.prior.feature_charts import FeatureParams, face_size

    p = lf.LearnedParams(lf.XFEAT)  # the LearnedConfig defaults, as learned_pairs passes them
    assert (p.face_px, p.max_keypoints) == (lp.LearnedConfig().face_px, lp.LearnedConfig().max_keypoints)
    big = np.zeros((1750, 3500, 3), np.uint8)
    faces, k, rots = lf._faces(big, p)
    assert len(faces) == len(rots) == 5 and faces[0].shape == (p.face_px, p.face_px, 3)
    small = np.zeros((512, 1024, 3), np.uint8)
    faces, k, _ = lf._faces(small, p)
    native = face_size(1024, FeatureParams(fov_deg=p.fov_deg))
    assert native < p.face_px and faces[0].shape[:2] == (native, native)
    # the face's centre pixel subtends about one ERP pixel: the focal length matches W / 2 pi
    assert k[0, 0] == pytest.approx(1024 / (2 * np.pi), rel=0.01)


def test_loading_the_models_leaves_autograd_on(xfeat: None) -> None:
    import torch

    assert torch.is_grad_enabled()  # the fixture loaded the models once already
    lf._load(lf.XFEAT)
    assert torch.is_grad_enabled()  # a later Gaussian fit in the same process still has gradients


def test_torch_threads_are_shared_out_among_the_workers_and_given_back() -> None:
    """2 workers on 4 torch threads get 2 each, 3 on 2 get 1 (never 0), and the count is restored after."""
    import torch

    old = torch.get_num_threads()
    try:
        torch.set_num_threads(4)
        with lf.threads_per_worker(2) as each:
            assert each == 2 == torch.get_num_threads()
        assert torch.get_num_threads() == 4
        torch.set_num_threads(2)
        with pytest.raises(RuntimeError, match="inside"), lf.threads_per_worker(3) as each:
            assert each == 1 == torch.get_num_threads()
            raise RuntimeError("inside")
        assert torch.get_num_threads() == 2  # restored after an error too
    finally:
        torch.set_num_threads(old)
