"""Tests of panoimager_ros/prior/consistency.py: a wall seen by two panoramas."""

from __future__ import annotations

import numpy as np
import pytest

from panoimager_ros.core.config import make_config
from panoimager_ros.core.errors import ConfigError, InputError
from panoimager_ros.core.types import ChartGeometry, PriorDiagnostics, PriorResult, ScaleKind
from panoimager_ros.prior.consistency import ConsistencyConfig, free_space_check

H = W = 32
K = np.array([[16.0, 0.0, 15.5], [0.0, 16.0, 15.5], [0.0, 0.0, 1.0]])
WALL_Z = 3.0  # world plane z = 3, cameras on z = 0 looking along +z


CONTRA_ONLY = ConsistencyConfig(min_support=0)  # only the contradiction rule (the default)
SUPPORT_1 = ConsistencyConfig(min_support=1)
WIDE = np.array([[8.0, 0.0, 15.5], [0.0, 8.0, 15.5], [0.0, 0.0, 1.0]])  # FoV 127°: sees all of a K chart's wall


def _chart(cx: float, depth: np.ndarray | None = None, conf: float = 1.0, k: np.ndarray = K) -> ChartGeometry:
    cam_from_world = np.eye(4)
    cam_from_world[0, 3] = -cx  # camera centre at (cx, 0, 0), no rotation
    d = np.full((H, W), WALL_Z, np.float32) if depth is None else depth.astype(np.float32)
    return ChartGeometry(cam_from_world, k.copy(), d, np.full((H, W), conf, np.float32))


def _prior(*charts: ChartGeometry) -> PriorResult:
    return PriorResult(list(charts), [np.eye(4)] * len(charts), ScaleKind.METRIC, PriorDiagnostics())


def _patched(value: float) -> np.ndarray:
    d = np.full((H, W), WALL_Z, np.float32)
    d[12:20, 12:20] = value
    return d


def test_consistent_wall_keeps_everything():
    out, stats = free_space_check(_prior(_chart(0.0), _chart(0.3)), [0, 1], CONTRA_ONLY)
    assert stats["checked"] == 2 * H * W and stats["dropped"] == 0
    assert all(np.array_equal(g.confidence, np.ones((H, W), np.float32)) for g in out.charts)


def test_patch_in_front_of_the_wall_is_dropped():
    prior = _prior(_chart(0.0, _patched(1.5)), _chart(0.3))
    out, stats = free_space_check(prior, [0, 1], CONTRA_ONLY)
    conf = out.charts[0].confidence
    assert (conf[12:20, 12:20] == 0).all()  # the other panorama sees the wall through it
    outside = np.ones((H, W), bool)
    outside[12:20, 12:20] = False
    assert (conf[outside] == 1).all() and stats["dropped"] == 64
    assert np.array_equal(out.charts[0].depth, prior.charts[0].depth)  # depth is kept, only trusted less
    assert (prior.charts[0].confidence == 1).all()  # the input is not modified
    # the wall pixels of chart 1 behind the patch are not contradicted: chart 0's patch is in front of them
    assert (out.charts[1].confidence == 1).all()


def test_occluded_points_are_not_contradicted():
    # a patch BEHIND the wall (a hole in it): the other panorama's wall hides the patch, which says
    # nothing about it; but the hole says chart 0 sees through chart 1's wall there, so those wall
    # pixels of chart 1 are the contradicted ones (with two panoramas the check cannot tell who is right)
    out, stats = free_space_check(_prior(_chart(0.0, _patched(4.5)), _chart(0.3)), [0, 1], CONTRA_ONLY)
    assert (out.charts[0].confidence == 1).all()
    dropped = out.charts[1].confidence == 0
    assert stats["dropped"] == dropped.sum() > 0
    cols = np.nonzero(dropped.any(axis=0))[0]
    assert 0 <= cols.min() and cols.max() < 20  # chart 1 (0.3 m to the right) sees the hole left of centre


def test_only_other_panoramas_vote_and_support_outvotes():
    bad = _chart(0.0, _patched(1.5))
    _, same_pano = free_space_check(_prior(bad, _chart(0.3)), [0, 0], CONTRA_ONLY)
    assert same_pano["dropped"] == 0  # charts of one panorama do not check each other
    # one panorama contradicts, two support (they share the patch's claim): kept
    _, outvoted = free_space_check(_prior(bad, _chart(0.3), _chart(0.1, _patched(1.5)), _chart(-0.1, _patched(1.5))),
                                   [0, 1, 2, 3], CONTRA_ONLY)
    assert outvoted["dropped"] < 64


def test_unconfident_pixels_neither_vote_nor_get_checked():
    _, stats = free_space_check(_prior(_chart(0.0, _patched(1.5)), _chart(0.3, conf=0.2)), [0, 1], CONTRA_ONLY)
    assert stats["dropped"] == 0 and stats["checked"] == H * W
    off = ConsistencyConfig(conf_threshold=0.1, min_support=0)
    _, stats = free_space_check(_prior(_chart(0.0, _patched(1.5)), _chart(0.3, conf=0.2)), [0, 1], off)
    assert stats["dropped"] == 64


def test_min_support_drops_what_no_other_panorama_confirms():
    # chart 1 sees all of chart 0's wall: only the patch behind it (hidden from chart 1) is unsupported
    assert ConsistencyConfig().min_support == 0
    out, stats = free_space_check(_prior(_chart(0.0, _patched(4.5)), _chart(0.3, k=WIDE)), [0, 1], SUPPORT_1)
    conf = out.charts[0].confidence
    assert (conf[12:20, 12:20] == 0).all() and (conf[:12] == 1).all() and (conf[20:] == 1).all()
    # the narrow chart 1 (0.3 m to the right) does not see the left edge of chart 0's wall
    out, _ = free_space_check(_prior(_chart(0.0), _chart(0.3)), [0, 1], SUPPORT_1)
    conf = out.charts[0].confidence
    assert (conf[:, :2] == 0).any() and (conf[:, 8:] == 1).all()
    # a single panorama has nobody to ask: nothing is dropped
    _, alone = free_space_check(_prior(_chart(0.0), _chart(0.0)), [0, 0], SUPPORT_1)
    assert alone["dropped"] == 0


def test_bad_input_names_it():
    with pytest.raises(InputError, match="pano_index"):
        free_space_check(_prior(_chart(0.0)), [0, 1])
    with pytest.raises(ConfigError, match="rel_tol"):
        ConsistencyConfig(rel_tol=0.0)
    with pytest.raises(ConfigError, match="min_support"):
        ConsistencyConfig(min_support=-1)
    with pytest.raises(ConfigError, match="prior.consistency.conf_threshold"):
        make_config("fast", overrides=["prior.consistency.conf_threshold=2"])


def _rig(seed: int, size: int = 24):
    """18 charts of one panorama (the RINGS layout) with random confident depth and holes."""
    from scipy.ndimage import maximum_filter, minimum_filter

    from panoimager_ros.geometry.charts import ChartConfig, chart_intrinsics, chart_rotations
    from panoimager_ros.geometry.se3 import invert_pose
    from panoimager_ros.prior import consistency as C

    cfg = ChartConfig(size=size)
    rng = np.random.default_rng(seed)
    charts, depths = [], []
    for r in chart_rotations(cfg):
        world_from_chart = np.eye(4)
        world_from_chart[:3, :3], world_from_chart[:3, 3] = r, [0.2, -0.1, 0.3]
        d = np.where(rng.random((size, size)) < 0.8, rng.uniform(1.0, 4.0, (size, size)), 0.0)
        charts.append(ChartGeometry(invert_pose(world_from_chart), chart_intrinsics(cfg), d.astype(np.float32),
                                    np.ones((size, size), np.float32)))
        depths.append(C._confident(charts[-1], 0.5))
    nears = [np.where(np.isfinite(n), n, 0.0) for n in
             (minimum_filter(np.where(d > 0, d, np.inf), size=3, mode="nearest") for d in depths)]
    fars = [maximum_filter(d, size=3, mode="nearest") for d in depths]
    return charts, depths, nears, fars, rng


@pytest.mark.parametrize("seed", [0, 1])
def test_cpp_pano_votes_equal_the_per_chart_votes(seed):
    """The C++ kernel (splat/csrc/freespace.cpp) against _votes of each chart, OR-ed (its oracle)."""
    from panoimager_ros.pipeline.stages import _free_space_kernel
    from panoimager_ros.prior import consistency as C

    kernel = _free_space_kernel()
    if kernel is None:
        pytest.skip("C++ kernel not built (python -m panoimager_ros.splat.build_ext)")
    charts, depths, nears, fars, rng = _rig(seed)
    pts = rng.normal(size=(5000, 3)) * 2.0  # all around the panorama, near and far, some behind each chart
    st = C._stacked(charts, nears, fars)
    sup, con = kernel(pts, st.cam_from_world, st.k, st.near, st.far, 0.05)
    sup_ref, con_ref = C._pano_votes(pts, charts, depths, nears, fars, 0.05)
    assert 200 < int(sup_ref.sum()) and 200 < int(con_ref.sum()) and int((~sup_ref & ~con_ref).sum()) > 200
    assert np.array_equal(sup, sup_ref) and np.array_equal(con, con_ref)


def test_free_space_check_with_the_kernel_drops_the_same_pixels():
    from panoimager_ros.pipeline.stages import _free_space_kernel

    kernel = _free_space_kernel()
    if kernel is None:
        pytest.skip("C++ kernel not built (python -m panoimager_ros.splat.build_ext)")
    prior = _prior(_chart(0.0, _patched(1.5)), _chart(0.3), _chart(-0.2, _patched(5.0)))
    out0, st0 = free_space_check(prior, [0, 1, 2], SUPPORT_1)
    out1, st1 = free_space_check(prior, [0, 1, 2], SUPPORT_1, votes=kernel)
    assert st0 == st1 and st0["dropped"] > 0
    assert all(np.array_equal(a.confidence, b.confidence) for a, b in zip(out0.charts, out1.charts))
