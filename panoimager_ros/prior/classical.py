"""The embedded ``classical`` geometry prior: no weights, CPU only.

Pipeline: keypoints on dedicated cube-face charts of the input-resolution panorama
(:mod:`.feature_charts`) -> pairwise rotation / upright / general essential models with model
selection, significance test and guided matching (:mod:`.pairs`, :mod:`.relpose`) -> triplet
loop checks, the largest consistent component and robust rotation averaging
(:mod:`.registration`) -> relative baseline scales from shared triangulated features, linear
centre solve (:mod:`.relpose`) -> spherical plane sweep depth (:mod:`.planesweep`) -> per-chart
:class:`ChartGeometry`.

Only the registered component gets poses: every other panorama keeps a NaN pose, is listed in
``diagnostics.extra["unregistered"]`` with its reason in the warnings, and the pipeline drops it
(no placeholder pose is ever output). ``diagnostics.extra["registration"]`` holds the per
panorama / per pair diagnostics of report.json.

World frame = optical frame of the first registered panorama (identity pose). Scale: the
first non-zero baseline (from it to the nearest later panorama along the solve) is 1
(``ScaleKind.UP_TO_SCALE``) unless ``metric_scale`` (metres of that baseline) or
``camera_height`` (metres above the floor, measured on the nadir depth of that panorama; the
floor is assumed to lie along its +y) is set.

Degenerate inputs never crash and never invent numbers: no features, no
matches or pure rotation give ``diagnostics.degenerate`` with a reason, depth
0 (unknown) and confidence 0 everywhere; translations stay 0 under rotation.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from panoimager_ros.core.errors import InputError
from panoimager_ros.core.threads import ordered_map
from panoimager_ros.core.types import Chart, ChartGeometry, Panorama, PriorDiagnostics, PriorResult, ScaleKind
from panoimager_ros.geometry.charts import Interp, erp_ray_depth_to_pinhole_z, resample_erp_to_pinhole
from panoimager_ros.geometry.erp import check_erp_shape, erp_directions
from panoimager_ros.geometry.se3 import invert_pose, make_pose
from panoimager_ros.prior import relpose as rp
from panoimager_ros.prior.classical_config import ClassicalConfig
from panoimager_ros.prior.feature_charts import FeatureStats, detect_erp_features
from panoimager_ros.prior.features import PanoFeatures
from panoimager_ros.prior.learned_pairs import add_learned_pairs, bridge_edges, bridge_pairs, fallback_pairs
from panoimager_ros.prior.mask import MaskConfig, ignore_mask
from panoimager_ros.prior.pairs import PairRecord, estimate_pairs
from panoimager_ros.prior.planesweep import sweep_depths
from panoimager_ros.prior.registration import Registration, register, registration_report
from panoimager_ros.prior.supplied_depth import scale_from_overlap, supplied_depths


@dataclass(eq=False)  # holds arrays: == is identity
class _State:
    """Intermediate results of one :meth:`ClassicalPrior.estimate` call."""

    features: list[PanoFeatures] = field(default_factory=list)
    feature_stats: list[FeatureStats] = field(default_factory=list)  # per panorama, for report.json
    records: list[PairRecord] = field(default_factory=list)  # per estimated pair, for report.json
    reg: Registration | None = None  # the registered component
    ignore: np.ndarray | None = None  # (H, W) bool ERP ignore mask at the panorama size, or None
    world_from_cam: list[np.ndarray] = field(default_factory=list)
    sparse_depths: np.ndarray = field(default_factory=lambda: np.zeros(0))
    triangulated: list[np.ndarray] | None = None  # per position: the sweep's triangulated depth (0 elsewhere)
    learned_bearings: dict[int, np.ndarray] = field(default_factory=dict)  # panorama -> learned keypoints' bearings
    learned_features: dict[int, Any] = field(default_factory=dict)  # panorama -> learned.LearnedFeatures
    diag: PriorDiagnostics = field(default_factory=PriorDiagnostics)
    times: dict[str, float] = field(default_factory=dict)


def check_inputs(panoramas: list[Panorama], charts: list[Chart]) -> list[list[Chart]]:
    """Validate the panoramas and group the charts per panorama position (raises InputError)."""
    if len(panoramas) < 2:
        raise InputError("panoramas", f"expected at least 2 panoramas for the classical prior, got {len(panoramas)}")
    shape = None
    for k, p in enumerate(panoramas):
        hw = check_erp_shape(np.asarray(p.image), f"panorama {k}")
        if shape is not None and hw != shape:
            raise InputError(f"panorama {k}", f"expected the size of panorama 0 ({shape[1]}x{shape[0]}), "
                                              f"got {hw[1]}x{hw[0]}")
        shape = hw
    indices = [p.index for p in panoramas]
    pos = {ix: k for k, ix in enumerate(indices)} if len(set(indices)) == len(indices) else {}
    if not all(c.pano_index in pos for c in charts):
        pos = {k: k for k in range(len(panoramas))}
    groups: list[list[Chart]] = [[] for _ in panoramas]
    for c in charts:
        if c.pano_index not in pos:
            raise InputError(f"chart {c.chart_index}", f"pano_index {c.pano_index} names no panorama")
        groups[pos[c.pano_index]].append(c)
    for k, g in enumerate(groups):
        if not g:
            raise InputError("charts", f"expected the charts of every panorama, none for panorama {k}")
    return groups


class ClassicalPrior:
    """Feature matching + pose graph + spherical plane sweep (see module doc)."""

    name = "classical"

    def __init__(self, config: ClassicalConfig | None = None, mask: MaskConfig | None = None) -> None:
        self.config = config or ClassicalConfig()
        self.mask = mask or MaskConfig()

    def estimate(self, panoramas: list[Panorama], charts: list[Chart]) -> PriorResult:
        """Poses and depth of the panoramas from features and a plane sweep (see the module docstring)."""
        groups = check_inputs(panoramas, charts)
        cfg, st, n = self.config, _State(), len(panoramas)
        st.world_from_cam = [np.full((4, 4), np.nan) for _ in range(n)]
        t0 = time.perf_counter()
        self._features(panoramas, st)
        st.times["features"] = time.perf_counter() - t0
        usable = [len(f) >= cfg.min_matches for f in st.features]
        t0 = time.perf_counter()
        edges, st.records = estimate_pairs(st.features, cfg, usable)
        notes = {(r.i, r.j): r.rejected for r in st.records if r.rejected}
        st.reg = register(n, edges, cfg.loop_tolerance_deg, notes)
        st.times["relpose"] = time.perf_counter() - t0
        extra = fallback_pairs(cfg, n, edges, usable, st.reg.registered)
        if extra:  # SIFT left panoramas unregistered (or a learned matcher is asked for): learned_pairs.py
            add_learned_pairs(st, [np.asarray(p.image if p.feature_image is None else p.feature_image)
                                   for p in panoramas], edges, extra, notes, cfg)
        self._registration_diagnostics(st, usable)
        sub = st.reg.registered
        depth = conf = None
        if st.diag.degenerate is None:
            self._poses(st, sub)
        if st.diag.degenerate is None:
            t0 = time.perf_counter()
            depth, conf = self._depth([panoramas[k] for k in sub], st, sub)
            st.times["planesweep"] = time.perf_counter() - t0
        return self._result(panoramas, charts, groups, st, depth, conf)

    def _features(self, panoramas: list[Panorama], st: _State) -> None:
        """Features of every panorama from its input-resolution image (feature_charts.py)."""
        params = self.config.features()

        def detect(p: Panorama) -> tuple[PanoFeatures, FeatureStats]:
            img = p.image if getattr(p, "feature_image", None) is None else p.feature_image
            return detect_erp_features(np.asarray(img), params, ignore_mask(self.mask, *np.asarray(img).shape[:2]))

        for f, stats in ordered_map(detect, panoramas, self.config.workers):
            st.features.append(f)
            st.feature_stats.append(stats)
        st.ignore = ignore_mask(self.mask, *np.asarray(panoramas[0].image).shape[:2])

    def _bearings(self, st: _State, a: int) -> np.ndarray:
        """Panorama a's SIFT bearings, followed by its learned ones (the learned edges' match indices)."""
        extra = st.learned_bearings.get(a)
        return st.features[a].bearings if extra is None else np.concatenate([st.features[a].bearings, extra])

    def _registration_diagnostics(self, st: _State, usable: list[bool]) -> None:
        """Legacy per-edge lists, the dropped panoramas with reasons, and the degeneracy flag."""
        cfg, reg, n = self.config, st.reg, len(st.features)
        assert reg is not None  # set by register() before the diagnostics
        for k, ok in enumerate(usable):
            if not ok and k in reg.dropped:
                reg.dropped[k] = (f"only {len(st.features[k])} features (< min_matches {cfg.min_matches}): "
                                  "constant, black or textureless image, or masked out?")
        for r in st.records:
            if r.rejected is None and (r.i, r.j) in reg.rejected:
                r.rejected = reg.rejected[(r.i, r.j)]
            elif r.rejected is None and not any((e.i, e.j) == (r.i, r.j) for e in reg.edges):
                r.rejected = "not in the registered component"
        for e in reg.edges:
            st.diag.inlier_counts.append(int(e.pose.inliers.sum()))
            st.diag.residuals.append(float(e.pose.residual_deg))
            st.diag.model_selection.append(e.pose.model.value)
        st.diag.extra["pairs"] = [(e.i, e.j) for e in reg.edges]
        st.diag.extra["parallax_deg"] = [e.pose.parallax_deg for e in reg.edges]
        st.diag.extra["registration"] = registration_report(st)
        if reg.dropped:
            st.diag.extra["unregistered"] = sorted(reg.dropped)
            for k, why in sorted(reg.dropped.items()):
                st.diag.warnings.append(f"panorama {k} not registered: {why}")
        if sum(usable) < 2:
            st.diag.degenerate = (f"no features: panorama(s) {[k for k, ok in enumerate(usable) if not ok]} have "
                                  f"fewer than {cfg.min_matches} keypoints (constant, black or textureless image?)")
        elif len(reg.registered) < 2:
            st.diag.degenerate = (f"no matches: no pair of panoramas has a usable, consistent model (>= "
                                  f"{cfg.min_matches} matches, >= {cfg.min_inliers} inliers, loop check); "
                                  "their poses are unknown")
        if st.diag.degenerate is not None:
            st.world_from_cam[reg.registered[0]] = np.eye(4)
            st.diag.extra["unregistered"] = [k for k in range(n) if k != reg.registered[0]]

    def _use_supplied(self, panoramas: Sequence[Panorama], st: _State, depth: list[np.ndarray] | None,
                      conf: list[np.ndarray] | None) -> tuple[list[np.ndarray], list[np.ndarray], float] | None:
        """(depth in solver units, conf, metric factor) from Panorama.depth, or None (see supplied_depth.py)."""
        sup = supplied_depths(panoramas, self.config.depth_height) if self.config.use_supplied_depth else None
        if sup is None:
            return None
        moving = any(np.linalg.norm(m[:3, 3]) > 0 for m in st.world_from_cam)
        s = scale_from_overlap(sup, depth, conf) if (moving and depth is not None and conf is not None) else None
        if moving and s is None:
            st.diag.warnings.append("supplied depth: too little overlap with the swept depth to fix the pose scale")
            s = 1.0
        s = 1.0 if s is None else s
        st.diag.extra["supplied_depth_scale"] = s
        if st.diag.degenerate and st.diag.degenerate.startswith("pure rotation"):
            st.diag.degenerate += "; depth taken from the supplied depth panoramas"
        return [d / s for d in sup], [(d > 0).astype(np.float32) for d in sup], s

    # -------------------------------------------------------------- stages

    def _poses(self, st: _State, sub: list[int]) -> None:
        """Poses of the registered panoramas ``sub`` (sub[0] = world frame); the others stay NaN."""
        pos = {a: k for k, a in enumerate(sub)}
        assert st.reg is not None  # poses are solved after register()
        edges = [rp.PairEdge(pos[e.i], pos[e.j], e.pose, e.matches) for e in st.reg.edges]
        rots = [st.reg.rotations[a] for a in sub]
        poses = self._solve_centres(st, edges, rots, [self._bearings(st, a) for a in sub], sub)
        for a, m in zip(sub, poses):
            st.world_from_cam[a] = m

    def _solve_centres(self, st: _State, edges: list[rp.PairEdge], rots: list[np.ndarray],
                       f: list[np.ndarray], names: list[int]) -> list[np.ndarray]:
        """world_from_cam (4, 4) of one registered component (re-indexed 0..m-1; ``names``: their panorama indices,
        for the warnings), or rotations alone.
        """
        n = len(rots)
        rotation_only = [make_pose(r, np.zeros(3)) for r in rots]
        if all(e.pose.model is rp.PairModel.ROTATION for e in edges):
            par = max((e.pose.parallax_deg for e in edges), default=0.0)
            st.diag.degenerate = (f"pure rotation: every pair is explained by a rotation (max median parallax "
                                  f"{par:.2f} deg < {self.config.min_parallax_deg} deg); translation and depth "
                                  "are unobservable")
            return rotation_only
        depths = [rp.edge_depths(e, f[e.i], f[e.j]) for e in edges]
        scales = rp.relative_scales(edges, depths, bearings=f)
        if bridges := self._bridges(st, edges, scales, names):  # a loose learned edge: relate it to SIFT's
            both = [*edges, *bridges]
            scales = rp.relative_scales(both, depths + [rp.edge_depths(e, f[e.i], f[e.j]) for e in bridges],
                                        bearings=f)[:len(edges)]
        centres = rp.global_centres(n, edges, rots, scales)
        for k in rp.loose_centres(n, edges, scales):
            st.diag.warnings.append(f"panorama {names[k]}: its centre is known only along one pair's direction (the "
                                    "pair's baseline scale is unknown): placed at the median measured baseline; its "
                                    "distance is not measured")
        norm = next((float(np.linalg.norm(c)) for c in centres[1:] if np.linalg.norm(c) > 1e-9), 0.0)
        if norm <= 0.0:
            st.diag.degenerate = "pure rotation: all camera centres coincide after the centre solve"
            return rotation_only
        centres = centres / norm
        sparse = [np.array(list(d[0].values()) + list(d[1].values())) * s / norm
                  for d, s in zip(depths, scales) if np.isfinite(s)]
        st.sparse_depths = np.concatenate(sparse) if sparse else np.zeros(0)
        st.diag.extra["pair_scales"] = (scales / norm).tolist()
        positive = st.sparse_depths[st.sparse_depths > 0]
        if len(positive):
            ratio = max(np.linalg.norm(a - b) for a in centres for b in centres) / float(np.median(positive))
            st.diag.extra["baseline_ratio"] = float(ratio)
            if ratio < self.config.min_baseline_ratio:
                st.diag.degenerate = (f"pure rotation: largest baseline is {ratio:.3f} of the median scene depth "
                                      f"(< {self.config.min_baseline_ratio}); translation and depth are unobservable")
                st.diag.warnings.append("measured translations discarded (rotation-only poses)")
                return rotation_only
        return [make_pose(r, c) for r, c in zip(rots, centres)]

    def _bridges(self, st: _State, edges: list[rp.PairEdge], scales: np.ndarray, names: list[int]) -> list[rp.PairEdge]:
        """Learned models of the known-scale SIFT pairs beside each learned edge whose unknown scale leaves a
        centre loose (:func:`~panoimager_ros.prior.learned_pairs.bridge_edges`), re-indexed like ``edges``.
        """
        sizes = [len(f) for f in st.features]
        learned = [len(e.matches) > 0 and int(e.matches[:, 0].min()) >= sizes[names[e.i]] for e in edges]
        pairs = [(names[i], names[j]) for i, j in bridge_pairs(len(names), edges, scales, learned)]
        if not pairs or not st.learned_features:
            return []
        pos = {a: k for k, a in enumerate(names)}
        found = bridge_edges(st.learned_features, pairs, sizes, self.config, st.diag.warnings)
        st.diag.extra["scale_bridges"] = [[e.i, e.j] for e in found]
        return [rp.PairEdge(pos[e.i], pos[e.j], e.pose, e.matches) for e in found]

    def _depth(self, panoramas: list[Panorama], st: _State,
               sub: list[int]) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """Plane-sweep depth of the registered panoramas, scattered to every position (0 elsewhere)."""
        cfg = self.config
        poses = [st.world_from_cam[a] for a in sub]
        d = st.sparse_depths[np.isfinite(st.sparse_depths) & (st.sparse_depths > 0)]
        if len(d) < 10:
            baseline = max(float(np.linalg.norm(m[:3, 3])) for m in poses)
            lo, hi = 0.5 * baseline, 100.0 * baseline
            st.diag.warnings.append("few triangulated points: default depth range used")
        else:
            lo, hi = np.percentile(d, 2) / cfg.depth_range_margin, np.percentile(d, 98) * cfg.depth_range_margin
        st.diag.extra["depth_range"] = (float(lo), float(hi))
        dep, con, tri = sweep_depths([p.image for p in panoramas], poses, float(lo), float(hi), cfg.sweep(),
                                     cfg.workers)
        h = cfg.depth_height
        depth = [np.zeros((h, 2 * h), np.float32) for _ in st.features]
        conf = [np.zeros((h, 2 * h), np.float32) for _ in st.features]
        st.triangulated = [np.zeros((h, 2 * h), np.float32) for _ in st.features]
        for a, dd, cc, tt in zip(sub, dep, con, tri):
            depth[a], conf[a], st.triangulated[a] = dd, cc, tt
        return depth, conf

    def _metric_factor(self, st: _State, depth: list[np.ndarray] | None,
                       conf: list[np.ndarray] | None) -> tuple[float, ScaleKind]:
        cfg = self.config
        if cfg.metric_scale is not None:
            return float(cfg.metric_scale), ScaleKind.METRIC
        if cfg.camera_height is not None and depth is not None and conf is not None:
            a = st.reg.registered[0] if st.reg is not None else 0
            h = _nadir_height(depth[a], conf[a])
            if h is not None:
                return float(cfg.camera_height) / h, ScaleKind.METRIC
            st.diag.warnings.append("camera_height given but no confident floor depth below panorama 0")
        return 1.0, ScaleKind.UP_TO_SCALE

    def _result(self, panoramas: Sequence[Panorama], charts: Sequence[Chart], groups: list[list[Chart]], st: _State,
                depth: list[np.ndarray] | None, conf: list[np.ndarray] | None) -> PriorResult:
        supplied = self._use_supplied(panoramas, st, depth, conf)
        if supplied is not None:
            depth, conf, s = supplied
            kind = ScaleKind.METRIC
            st.triangulated = None  # the supplied depth is measured everywhere it is given
        else:
            s, kind = self._metric_factor(st, depth, conf)
        poses = [make_pose(m[:3, :3], s * m[:3, 3]) for m in st.world_from_cam]
        h = self.config.depth_height
        if depth is None:
            depth = [np.zeros((h, 2 * h), np.float32) for _ in panoramas]
            conf = [np.zeros((h, 2 * h), np.float32) for _ in panoramas]
        assert conf is not None  # depth and conf are None together
        depth = [(d * s).astype(np.float32) for d in depth]
        pos = {id(c): k for k, g in enumerate(groups) for c in g}
        out = [chart_geometry(c, poses[pos[id(c)]], depth[pos[id(c)]], conf[pos[id(c)]]) for c in charts]
        st.diag.extra["times_s"] = st.times
        st.diag.extra["num_features"] = [len(f) for f in st.features]
        if st.ignore is not None:
            st.diag.extra["ignore_mask"] = st.ignore
        tri = None if st.triangulated is None else [(t * s).astype(np.float32) for t in st.triangulated]
        return PriorResult(out, poses, kind, st.diag, depth, conf, tri)


def _nadir_height(depth: np.ndarray, conf: np.ndarray, cone_deg: float = 25.0) -> float | None:
    """Median vertical distance (+y of the panorama) of confident points within ``cone_deg`` of the nadir."""
    dirs = erp_directions(*depth.shape)
    near = (dirs[..., 1] > np.cos(np.radians(cone_deg))) & (conf >= 0.5) & (depth > 0)
    if near.sum() < 10:
        return None
    return float(np.median(depth[near] * dirs[..., 1][near]))


def chart_geometry(c: Chart, world_from_pano: np.ndarray, depth: np.ndarray, conf: np.ndarray) -> ChartGeometry:
    """The chart's pose, K, z-depth and confidence from its panorama's pose, ERP ray depth and confidence."""
    h, w = np.asarray(c.image).shape[:2]
    rot = np.asarray(c.pano_from_chart, dtype=np.float64)
    cam_from_world = invert_pose(world_from_pano @ make_pose(rot, np.zeros(3)))
    z = erp_ray_depth_to_pinhole_z(depth, c.K, rot, h, w).astype(np.float32)
    cf = resample_erp_to_pinhole(conf, c.K, rot, h, w, Interp.NEAREST).astype(np.float32)
    return ChartGeometry(cam_from_world, np.asarray(c.K, dtype=np.float64).copy(), z, np.where(z > 0, cf, 0.0))
