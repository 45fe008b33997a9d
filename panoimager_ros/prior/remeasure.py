"""The classical prior's depth measured again under corrected poses (the pose pass, pipeline/pose_pass.py).

The plane sweep triangulates each panorama's depth from the poses the prior solved. Where those
poses are off (pairs explained by a rotation alone pin their centres together, BENCHMARKS §8.3)
the swept depth is off with them, and a fit that corrects the poses is still anchored to, and
initialised from, depth that fits the old ones. :func:`remeasure_depth` sweeps again with the
corrected poses, over the depth range of the prior's own confident depth, and rebuilds every
chart's geometry; nothing else of the prior changes.

Only depth the prior triangulated is measured again: a prior without
``pano_triangulated_depth`` (a learned prior, supplied depth, or the oracle) and a scan the
prior declared a pure rotation (no depth was measured; its baselines are below the prior's own
bound) are returned as they are.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np

from panoimager_ros.core.types import Chart, Panorama, PriorResult
from panoimager_ros.prior.classical import ClassicalConfig, chart_geometry
from panoimager_ros.prior.planesweep import sweep_depths

MIN_CONFIDENT_PIXELS = 200  # fewer confident depth pixels than this: no range to sweep over, nothing re-measured


def depth_range(prior: PriorResult, conf_threshold: float, margin: float) -> tuple[float, float] | None:
    """(near, far) of the sweep: the 2nd / 98th percentiles of the confident depth, widened by ``margin``."""
    d = confident_pano_depth(prior, conf_threshold)
    if d.size < MIN_CONFIDENT_PIXELS:
        return None
    lo, hi = np.percentile(d, [2.0, 98.0])
    return float(lo) / margin, float(hi) * margin


def confident_pano_depth(prior: PriorResult, conf_threshold: float) -> np.ndarray:  # -> (M,) ray depth
    """The panorama depth values with confidence >= ``conf_threshold`` (finite, > 0), all panoramas together."""
    if prior.pano_depth is None or prior.pano_confidence is None:
        return np.zeros(0)
    vals = [d[(c >= conf_threshold) & (d > 0) & np.isfinite(d)]
            for d, c in zip(prior.pano_depth, prior.pano_confidence)]
    return np.concatenate(vals) if vals else np.zeros(0)


def measured_by_sweep(prior: PriorResult) -> bool:
    """True when the prior's depth was triangulated from its poses (and so follows their errors)."""
    return prior.pano_triangulated_depth is not None and not prior.diagnostics.pure_rotation


def remeasure_depth(prior: PriorResult, panoramas: Sequence[Panorama], charts: Sequence[Chart],
                    cfg: ClassicalConfig, conf_threshold: float = 0.5) -> PriorResult | None:
    """The prior with its depth swept again under ``prior.pano_world_from_cam``, or None (see the module doc).

    ``panoramas`` are the registered ones the prior was run on (index = position), ``charts``
    parallel to ``prior.charts``. The result's ``diagnostics.extra["remeasured_depth"]`` holds the
    range swept and the confident fraction before and after.
    """
    if not measured_by_sweep(prior) or len(panoramas) < 2:
        return None
    rng = depth_range(prior, conf_threshold, cfg.depth_range_margin)
    if rng is None:
        return None
    poses = [np.asarray(p, np.float64) for p in prior.pano_world_from_cam]
    depth, conf, tri = sweep_depths([p.image for p in panoramas], poses, rng[0], rng[1], cfg.sweep(), cfg.workers)
    geos = [chart_geometry(c, poses[c.pano_index], depth[c.pano_index], conf[c.pano_index]) for c in charts]
    assert prior.pano_confidence is not None  # depth_range needs it
    extra = dict(prior.diagnostics.extra)
    extra["remeasured_depth"] = {
        "range": [round(rng[0], 6), round(rng[1], 6)],
        "confident_before": _confident_fraction(prior.pano_confidence, conf_threshold),
        "confident_after": _confident_fraction(conf, conf_threshold),
    }
    diag = dataclasses.replace(prior.diagnostics, extra=extra)
    return dataclasses.replace(prior, charts=geos, diagnostics=diag, pano_depth=depth, pano_confidence=conf,
                               pano_triangulated_depth=tri)


def _confident_fraction(conf: Sequence[np.ndarray], threshold: float) -> float:
    return round(float(np.mean([np.mean(c >= threshold) for c in conf])), 4)
