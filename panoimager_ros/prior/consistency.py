"""Multi-view free-space check of the prior's chart depth (a reliability gate for the anchors).

A depth pixel of chart i is a claim "there is a surface at X". Another panorama's chart j that
sees X's direction either

* **supports** it: some depth within 3×3 pixels of X's projection agrees with X's z in j to
  ``rel_tol`` (relative);
* **contradicts** it: X lies in front of *every* surface j sees within those 3×3 pixels (by more
  than ``rel_tol``), i.e. j looks through X at something farther, so X is free space;
* or says nothing (X is occluded in j, outside j, or j has no confident depth there).

A pixel loses its confidence (set to 0) when more panoramas contradict it than support it, and,
with ``min_support`` > 0, when fewer other panoramas support it: it is then neither used to
initialise Gaussians nor as a depth anchor (L_d, L_a) nor as an L_g source. With 360° inputs
every point lies in some chart of every panorama, so a true surface is unsupported only where
all the others are occluded, while a patch of wrong depth often finds no other panorama that
agrees (BENCHMARKS.md §4.3).
This removes the patches of wrong-but-confident depth a prior can produce (a plane sweep locking
onto the wrong depth, a feed-forward predictor's flying pixels) that otherwise become floaters.
Panoramas are counted, not charts, since charts of one panorama overlap and share its errors.
Poses are OpenCV ``cam_from_world``; depth is z-depth.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Protocol

import numpy as np
from scipy.ndimage import maximum_filter, minimum_filter

from panoimager_ros.core.errors import ConfigError, InputError
from panoimager_ros.core.types import ChartGeometry, PriorResult
from panoimager_ros.geometry.pinhole import backproject, project
from panoimager_ros.geometry.se3 import invert_pose, transform_points


@dataclass
class ConsistencyConfig:
    """Options of the free-space check."""

    enabled: bool = True  # run the check after the prior (a no-op for exact depth, see BENCHMARKS.md)
    rel_tol: float = 0.05  # relative z agreement that counts as support; contradiction needs X this much in front
    conf_threshold: float = 0.5  # pixels below this confidence neither vote nor are checked
    min_support: int = 0  # a pixel also needs this many other panoramas that agree with it (0: only contradictions
    #   drop). 1 removed the classical line's wrong patches too, but then L_g hurt (BENCHMARKS.md §4.3)

    def __post_init__(self) -> None:  # config_tree.revalidate calls this after overrides
        self.validate()

    def validate(self) -> None:
        """Raise ConfigError (full dotted key) on an out-of-range setting."""
        if not 0.0 < self.rel_tol < 1.0:
            raise ConfigError("prior.consistency.rel_tol", f"must lie in (0, 1), got {self.rel_tol}")
        if not 0.0 <= self.conf_threshold <= 1.0:
            raise ConfigError("prior.consistency.conf_threshold", f"must lie in [0, 1], got {self.conf_threshold}")
        if not isinstance(self.min_support, int) or self.min_support < 0:
            raise ConfigError("prior.consistency.min_support", f"must be an integer >= 0, got {self.min_support!r}")


def _confident(g: ChartGeometry, thr: float) -> np.ndarray:  # -> (h, w) z-depth, 0 where not confident
    d = np.nan_to_num(np.asarray(g.depth, np.float64))
    ok = (d > 0) & (np.asarray(g.confidence, np.float64) >= thr)
    return np.where(ok, d, 0.0)


def _lift(g: ChartGeometry, depth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Confident pixels -> (flat pixel indices (M,), world points (M, 3))."""
    ok = depth > 0
    cam = backproject(depth, np.asarray(g.K, np.float64))[ok]
    return np.flatnonzero(ok), transform_points(invert_pose(np.asarray(g.cam_from_world, np.float64)), cam)


def _votes(pts: np.ndarray, g: ChartGeometry, depth: np.ndarray, near: np.ndarray, far: np.ndarray,
           tol: float) -> tuple[np.ndarray, np.ndarray]:
    """(supports (M,) bool, contradicts (M,) bool) of chart g for world points pts (M, 3)."""
    u, v, z = project(transform_points(np.asarray(g.cam_from_world, np.float64), pts), np.asarray(g.K, np.float64))
    u, v = np.round(u), np.round(v)  # nan behind the camera: the comparisons below are then False
    h, w = depth.shape
    inside = (z > 1e-6) & (u >= 0) & (u < w) & (v >= 0) & (v < h)
    sup, con = np.zeros(len(pts), bool), np.zeros(len(pts), bool)
    idx = np.nonzero(inside)[0]
    ui, vi, zi = u[idx].astype(np.int64), v[idx].astype(np.int64), z[idx]
    lo, hi = near[vi, ui], far[vi, ui]  # nearest / farthest confident depth in the 3x3 window (0: none)
    has = hi > 0
    sup[idx] = has & (zi >= lo * (1 - tol)) & (zi <= hi * (1 + tol))
    con[idx] = has & (lo > 0) & (zi < lo * (1 - tol))
    return sup, con


class PanoVotes(Protocol):
    """The votes of one panorama's charts (all of one size) for world points, OR-ed over its charts:
    what :func:`_votes` gives chart by chart. pts (M, 3); cam_from_world (J, 4, 4); K (J, 3, 3); near, far
    (J, h, w) the 3x3 nearest / farthest confident depth (0: none). Returns (supports (M,), contradicts (M,)).
    """

    def __call__(self, pts: np.ndarray, cam_from_world: np.ndarray, k: np.ndarray, near: np.ndarray,
                 far: np.ndarray, tol: float) -> tuple[np.ndarray, np.ndarray]:
        """(supports (M,) bool, contradicts (M,) bool)."""


def _pano_votes(pts: np.ndarray, charts: Sequence[ChartGeometry], depths: Sequence[np.ndarray],
                nears: Sequence[np.ndarray], fars: Sequence[np.ndarray], tol: float) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_votes` of each chart of one panorama, OR-ed (the oracle of a :class:`PanoVotes` kernel)."""
    sup, con = np.zeros(len(pts), bool), np.zeros(len(pts), bool)
    for g, d, n, f in zip(charts, depths, nears, fars):
        s, c = _votes(pts, g, d, n, f, tol)
        sup |= s
        con |= c
    return sup, con


@dataclass(frozen=True, eq=False)  # holds arrays: == is identity
class _Stacked:
    """One panorama's charts as a :class:`PanoVotes` kernel reads them."""

    cam_from_world: np.ndarray  # (J, 4, 4)
    k: np.ndarray  # (J, 3, 3)
    near: np.ndarray  # (J, h, w)
    far: np.ndarray  # (J, h, w)


def _stacked(charts: Sequence[ChartGeometry], nears: Sequence[np.ndarray], fars: Sequence[np.ndarray]) -> _Stacked:
    def stack(arrays: Sequence[np.ndarray]) -> np.ndarray:
        return np.ascontiguousarray(np.stack([np.asarray(a, np.float64) for a in arrays]))

    return _Stacked(stack([g.cam_from_world for g in charts]), stack([g.K for g in charts]), stack(nears), stack(fars))


def free_space_check(prior: PriorResult, pano_index: Sequence[int], cfg: ConsistencyConfig | None = None,
                     votes: PanoVotes | None = None) -> tuple[PriorResult, dict[str, float]]:
    """Zero the confidence of chart depth pixels that other panoramas contradict or fail to support.

    pano_index[i] is the panorama of chart i. ``votes``: a kernel that gives a panorama's votes at once
    (the pipeline passes the C++ one, splat/csrc/freespace.cpp); None, or charts of several sizes in
    one panorama: :func:`_votes` chart by chart. Returns the new PriorResult (charts replaced; the
    rest shared) and stats: ``checked`` pixels, ``dropped`` pixels and their fraction.
    """
    cfg = cfg or ConsistencyConfig()
    cfg.validate()
    if len(pano_index) != len(prior.charts):
        raise InputError("pano_index", f"one panorama index per chart ({len(prior.charts)}), got {len(pano_index)}")
    depths = [_confident(g, cfg.conf_threshold) for g in prior.charts]
    # 3x3 nearest (min over confident) and farthest depth of every chart, for the tolerant lookups
    nears = [minimum_filter(np.where(d > 0, d, np.inf), size=3, mode="nearest") for d in depths]
    nears = [np.where(np.isfinite(n), n, 0.0) for n in nears]
    fars = [maximum_filter(d, size=3, mode="nearest") for d in depths]
    panos = sorted(set(pano_index))
    charts_of = {p: [j for j, q in enumerate(pano_index) if q == p] for p in panos}
    stacks = {} if votes is None else {
        p: _stacked([prior.charts[j] for j in js], [nears[j] for j in js], [fars[j] for j in js])
        for p, js in charts_of.items() if len({depths[j].shape for j in js}) == 1}
    new_charts, checked, dropped = [], 0, 0
    for i, g in enumerate(prior.charts):
        flat, pts = _lift(g, depths[i])
        support = np.zeros(len(pts), np.int64)
        contra = np.zeros(len(pts), np.int64)
        for p in panos:
            if p == pano_index[i]:
                continue
            if votes is not None and p in stacks:
                st = stacks[p]
                sup_p, con_p = votes(pts, st.cam_from_world, st.k, st.near, st.far, cfg.rel_tol)
            else:
                js = charts_of[p]
                sup_p, con_p = _pano_votes(pts, [prior.charts[j] for j in js], [depths[j] for j in js],
                                           [nears[j] for j in js], [fars[j] for j in js], cfg.rel_tol)
            support += sup_p
            contra += con_p & ~sup_p
        bad = (contra > support) | (support < min(cfg.min_support, len(panos) - 1))
        checked += len(pts)
        dropped += int(bad.sum())
        conf = np.array(g.confidence, dtype=np.float32, copy=True)
        conf.reshape(-1)[flat[bad]] = 0.0
        new_charts.append(replace(g, confidence=conf))
    stats = {"checked": float(checked), "dropped": float(dropped), "dropped_frac": dropped / max(checked, 1)}
    return replace(prior, charts=new_charts), stats
