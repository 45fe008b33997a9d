import numpy as np
import pytest

from panoimager_ros.completion.config import CompletionConfig, CompletionKind
from panoimager_ros.completion.stage import run_completion
from panoimager_ros.core.errors import CancelledError, InputError
from panoimager_ros.core.types import CancelToken


def test_run_completion_shapes_progress_and_diagnostics(small_capture):
    cap, charts, prior = small_capture
    cfg = CompletionConfig(size=32, num_targets=4, views_per_position=2, pano_height=16)
    calls = []
    res = run_completion(cap.panoramas, charts, prior, cfg, progress=lambda s, f, m: calls.append((s, f)))
    assert len(res.targets) == 4 and len(res.completed_panoramas) == 2
    for v in res.targets:
        assert v.image.shape == (32, 32, 3) and v.image.dtype == np.uint8
        assert v.proxy_depth.shape == (32, 32) and np.all(np.isfinite(v.proxy_depth))
        assert 0.0 <= v.pixel_reliability.min() and v.pixel_reliability.max() <= 1.0
        assert 0.0 <= v.omega <= 1.0 and 0.0 < v.coverage <= 1.0
    assert res.completed_panoramas[0].shape == (16, 32, 3)
    d = res.diagnostics
    assert len(d["coverage"]) == 4 and len(d["time_per_target_s"]) == 4
    assert d["mean_omega"] == pytest.approx(np.mean([v.omega for v in res.targets]))
    assert calls[-1] == ("completion", 1.0) and all(s == "completion" for s, _ in calls)


def test_none_backend_keeps_holes(small_capture):
    cap, charts, prior = small_capture
    cfg = CompletionConfig(size=32, num_targets=2, backend=CompletionKind.NONE, pano_height=16)
    res = run_completion(cap.panoramas, charts, prior, cfg)
    for v in res.targets:
        assert np.all(v.pixel_reliability[v.proxy_depth == 0] == 0)


def test_cancel_between_targets(small_capture):
    cap, charts, prior = small_capture
    token = CancelToken()
    token.cancel()
    with pytest.raises(CancelledError, match="^cancelled at completion target 0$"):
        run_completion(cap.panoramas, charts, prior, CompletionConfig(size=32, num_targets=2), cancel=token)


def test_mismatched_inputs_raise(small_capture):
    cap, charts, prior = small_capture
    with pytest.raises(InputError, match=r"^prior\.pano_world_from_cam:"):
        run_completion(cap.panoramas[:1], charts, prior, CompletionConfig(size=32, num_targets=2))
