"""The fit profile: every part is timed, the wrappers come off again, and the parts add up."""

from __future__ import annotations

import pytest
import torch

from panoimager_ros.eval import profile_fit as P
from panoimager_ros.splat import losses, rasterize_cpp, rasterize_ref, train

TINY = ["max_pano_height=32", "charts.size=16", "completion.num_targets=2", "completion.size=16",
        "completion.pano_height=16", "splat.iterations=6", "splat.init_budget=400", "splat.max_gaussians=800",
        "splat.densify.start_iter=2", "output.render_height=16"]


def test_profile_times_every_part_and_restores_the_code() -> None:
    before = (train._render, rasterize_ref.project_gaussians, losses.color_term, torch.Tensor.backward,
              rasterize_cpp._CompositeCpp.__dict__["backward"])
    r = P.profile("fast", "line", 3, 32, TINY)
    after = (train._render, rasterize_ref.project_gaussians, losses.color_term, torch.Tensor.backward,
             rasterize_cpp._CompositeCpp.__dict__["backward"])
    assert before == after  # nothing stays wrapped
    parts = {p["part"]: p for p in r["step_parts"]}
    assert set(P.STEP_PARTS) | {"other"} == set(parts)
    assert r["steps"] == 6
    for name in ("projection", "composite", "L_c", "backward: losses", "backward: projection", "optimizer"):
        assert parts[name]["wall_ms"] > 0, name
    assert sum(p["share"] for p in parts.values()) == pytest.approx(1.0, abs=1e-6)
    assert parts["other"]["share"] > -0.05  # the timed parts do not overlap (no double counting)
    assert "| step part |" in P.markdown(r)


def test_a_renamed_function_fails_loudly() -> None:
    with pytest.raises(AttributeError, match="has no attribute 'no_such_function'"):
        P.Timers().wrap(train, "no_such_function", "x")
