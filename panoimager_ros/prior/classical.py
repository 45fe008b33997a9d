"""The embedded ``classical`` geometry prior: no weights, CPU only.

Pipeline: chart keypoints -> panorama bearings (:mod:`.features`) -> pairwise
rotation / essential models with model selection (:mod:`.relpose`) -> rotation
averaging, relative baseline scales from shared triangulated features, linear
centre solve (:mod:`.relpose`) -> spherical plane sweep depth (:mod:`.planesweep`)
-> per-chart :class:`ChartGeometry`.

World frame = optical frame of the first panorama (identity pose). Scale: the
first non-zero baseline (pano 0 to the nearest later panorama along the
solve) is 1 (``ScaleKind.UP_TO_SCALE``) unless ``metric_scale`` (metres of that
baseline) or ``camera_height`` (metres above the floor, measured on the nadir
depth of panorama 0; the floor is assumed to lie along +y of panorama 0) is set.

Degenerate inputs never crash and never invent numbers: no features, no
matches or pure rotation give ``diagnostics.degenerate`` with a reason, depth
0 (unknown) and confidence 0 everywhere; translations stay 0 under rotation.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from panoimager_ros.errors import ConfigError, InputError
from panoimager_ros.geometry.charts import Interp, erp_ray_depth_to_pinhole_z, resample_erp_to_pinhole
from panoimager_ros.geometry.erp import check_erp_shape, erp_directions
from panoimager_ros.geometry.se3 import invert_pose, make_pose
from panoimager_ros.prior import relpose as rp
from panoimager_ros.prior.features import Detector, PanoFeatures, detect_pano_features, match_features
from panoimager_ros.prior.planesweep import SweepParams, sweep_depths
from panoimager_ros.prior.supplied_depth import scale_from_overlap, supplied_depths
from panoimager_ros.types import Chart, ChartGeometry, Panorama, PriorDiagnostics, PriorResult, ScaleKind


@dataclass
class ClassicalConfig:
    """Settings of the classical (feature + plane-sweep) prior."""

    detector: Detector = Detector.SIFT  # keypoint detector / descriptor
    max_features_per_chart: int = 800  # detector budget per chart (before deduplication)
    ratio_test: float = 0.8  # Lowe ratio of nearest / second-nearest descriptor distance
    mutual_check: bool = True  # keep only mutual nearest-neighbour matches
    min_matches: int = 20  # a pair with fewer matches is not used
    min_inliers: int = 15  # a pair whose selected model keeps fewer inliers is not used
    max_pair_gap: int = 3  # pairs (i, j) with 0 < j - i <= gap are estimated
    ransac_threshold_deg: float = 0.3  # angular inlier threshold on bearings (deg)
    ransac_iterations: int = 1000  # RANSAC hypotheses per model and pair
    min_parallax_deg: float = 1.0  # median rotation-compensated parallax below which a pair is rotation-only
    rotation_inlier_ratio: float = 0.9  # rotation model wins with >= this fraction of the essential inliers
    min_baseline_ratio: float = 0.03  # largest baseline / median scene depth below which depth is unobservable
    depth_height: int = 128  # plane-sweep ERP height (W = 2 H)
    num_depth_planes: int = 64  # depth hypotheses, uniform in inverse depth between min/max depth
    zncc_window: int = 5  # ZNCC window (pixels, odd)
    aggregation_window: int = 5  # box aggregation of each cost slice (pixels, odd; 1 = off)
    min_zncc: float = 0.5  # ZNCC at the cost minimum below which a pixel is not confident
    consistency_tol: float = 0.05  # relative depth disagreement allowed by the multi-view cross-check
    min_triangulation_deg: float = 2.0  # ray angle at the point below which depth is not confident
    fill_confidence: float = 0.1  # confidence of depth filled in from confident neighbours
    depth_range_margin: float = 1.5  # sweep range = sparse-depth percentiles widened by this factor
    metric_scale: Optional[float] = None  # known first baseline (m) -> METRIC; else first baseline = 1
    camera_height: Optional[float] = None  # camera height above the floor (m), alternative metric scale
    use_supplied_depth: bool = True  # use Panorama.depth (metric ERP ray depth) when every panorama has one
    seed: int = 0  # RANSAC seed

    def __post_init__(self) -> None:
        if not isinstance(self.detector, Detector):
            raise ConfigError("classical.detector", f"expected a Detector, got {self.detector!r}")
        for key in ("max_features_per_chart", "ransac_iterations", "depth_height", "num_depth_planes", "min_matches"):
            if int(getattr(self, key)) < (8 if key != "num_depth_planes" else 3):
                raise ConfigError(f"classical.{key}", f"too small: {getattr(self, key)}")
        if not 0.0 < self.ratio_test <= 1.0:
            raise ConfigError("classical.ratio_test", f"must lie in (0, 1], got {self.ratio_test}")
        if not self.ransac_threshold_deg > 0.0:
            raise ConfigError("classical.ransac_threshold_deg", f"must be > 0, got {self.ransac_threshold_deg}")
        if self.zncc_window % 2 == 0 or self.aggregation_window % 2 == 0:
            raise ConfigError("classical.zncc_window", "zncc_window and aggregation_window must be odd")
        for key in ("metric_scale", "camera_height"):
            v = getattr(self, key)
            if v is not None and not float(v) > 0.0:
                raise ConfigError(f"classical.{key}", f"must be > 0 metres or None, got {v}")
        if int(self.max_pair_gap) < 1:
            raise ConfigError("classical.max_pair_gap", f"must be >= 1, got {self.max_pair_gap}")

    def ransac(self) -> rp.RansacParams:
        return rp.RansacParams(self.ransac_threshold_deg, self.ransac_iterations, self.min_parallax_deg,
                               self.rotation_inlier_ratio, self.seed)

    def sweep(self) -> SweepParams:
        return SweepParams(height=self.depth_height, num_planes=self.num_depth_planes, zncc_window=self.zncc_window,
                           aggregation_window=self.aggregation_window, min_zncc=self.min_zncc,
                           min_triangulation_deg=self.min_triangulation_deg, consistency_tol=self.consistency_tol,
                           fill_confidence=self.fill_confidence)


@dataclass
class _State:
    """Intermediate results of one :meth:`ClassicalPrior.estimate` call."""

    features: list[PanoFeatures] = field(default_factory=list)
    edges: list[rp.PairEdge] = field(default_factory=list)
    world_from_cam: list[np.ndarray] = field(default_factory=list)
    sparse_depths: np.ndarray = field(default_factory=lambda: np.zeros(0))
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

    def __init__(self, config: ClassicalConfig | None = None) -> None:
        self.config = config or ClassicalConfig()

    def estimate(self, panoramas: list[Panorama], charts: list[Chart]) -> PriorResult:
        groups = check_inputs(panoramas, charts)
        cfg, st, n = self.config, _State(), len(panoramas)
        st.world_from_cam = [np.eye(4) for _ in range(n)]
        t0 = time.perf_counter()
        st.features = [detect_pano_features(g, cfg.detector, cfg.max_features_per_chart) for g in groups]
        st.times["features"] = time.perf_counter() - t0
        few = [k for k, f in enumerate(st.features) if len(f) < cfg.min_matches]
        if few:
            st.diag.degenerate = (f"no features: panorama(s) {few} have fewer than {cfg.min_matches} keypoints "
                                  "(constant, black or textureless image?)")
            return self._result(panoramas, charts, groups, st, None, None)
        t0 = time.perf_counter()
        self._pairs(st)
        st.times["relpose"] = time.perf_counter() - t0
        if st.diag.degenerate is None:
            self._poses(st, n)
        depth = conf = None
        if st.diag.degenerate is None:
            t0 = time.perf_counter()
            depth, conf = self._depth(panoramas, st)
            st.times["planesweep"] = time.perf_counter() - t0
        return self._result(panoramas, charts, groups, st, depth, conf)

    def _use_supplied(self, panoramas: list[Panorama], st: _State, depth, conf):  # noqa: ANN001, ANN202
        """(depth in solver units, conf, metric factor) from Panorama.depth, or None (see supplied_depth.py)."""
        sup = supplied_depths(panoramas, self.config.depth_height) if self.config.use_supplied_depth else None
        if sup is None:
            return None
        moving = any(np.linalg.norm(m[:3, 3]) > 0 for m in st.world_from_cam)
        s = scale_from_overlap(sup, depth, conf) if (moving and depth is not None) else None
        if moving and s is None:
            st.diag.warnings.append("supplied depth: too little overlap with the swept depth to fix the pose scale")
            s = 1.0
        s = 1.0 if s is None else s
        st.diag.extra["supplied_depth_scale"] = s
        if st.diag.degenerate and st.diag.degenerate.startswith("pure rotation"):
            st.diag.degenerate += "; depth taken from the supplied depth panoramas"
        return [d / s for d in sup], [(d > 0).astype(np.float32) for d in sup], s

    # -------------------------------------------------------------- stages

    def _pairs(self, st: _State) -> None:
        cfg, n = self.config, len(st.features)
        for i in range(n):
            for j in range(i + 1, min(n, i + cfg.max_pair_gap + 1)):
                m = match_features(st.features[i], st.features[j], cfg.ratio_test, cfg.mutual_check)
                if len(m) < cfg.min_matches:
                    st.diag.warnings.append(f"pair ({i}, {j}): only {len(m)} matches, not used")
                    continue
                pose = rp.estimate_pair(st.features[i].bearings[m[:, 0]], st.features[j].bearings[m[:, 1]],
                                        cfg.ransac())
                if int(pose.inliers.sum()) < cfg.min_inliers:
                    st.diag.warnings.append(f"pair ({i}, {j}): only {int(pose.inliers.sum())} {pose.model.value} "
                                            f"inliers of {len(m)} matches, not used")
                    continue
                st.edges.append(rp.PairEdge(i, j, pose, m))
                st.diag.inlier_counts.append(int(pose.inliers.sum()))
                st.diag.residuals.append(pose.residual_deg)
                st.diag.model_selection.append(pose.model.value)
        st.diag.extra["pairs"] = [(e.i, e.j) for e in st.edges]
        st.diag.extra["parallax_deg"] = [e.pose.parallax_deg for e in st.edges]
        linked = rp.connected_to_first(n, [(e.i, e.j) for e in st.edges])
        if not linked.all():
            st.diag.extra["unregistered"] = np.nonzero(~linked)[0].tolist()
            st.diag.degenerate = (f"no matches: panorama(s) {np.nonzero(~linked)[0].tolist()} share no usable pair "
                                  f"(>= {cfg.min_matches} matches and >= {cfg.min_inliers} model inliers) with "
                                  "panorama 0; their poses are unknown")

    def _poses(self, st: _State, n: int) -> None:
        rots = rp.global_rotations(n, st.edges)
        st.world_from_cam = [make_pose(r, np.zeros(3)) for r in rots]
        if all(e.pose.model is rp.PairModel.ROTATION for e in st.edges):
            par = max((e.pose.parallax_deg for e in st.edges), default=0.0)
            st.diag.degenerate = (f"pure rotation: every pair is explained by a rotation (max median parallax "
                                  f"{par:.2f} deg < {self.config.min_parallax_deg} deg); translation and depth "
                                  "are unobservable")
            return
        f = [x.bearings for x in st.features]
        depths = [rp.edge_depths(e, f[e.i], f[e.j]) for e in st.edges]
        scales = rp.relative_scales(st.edges, depths)
        centres = rp.global_centres(n, st.edges, rots, scales)
        norm = next((float(np.linalg.norm(c)) for c in centres[1:] if np.linalg.norm(c) > 1e-9), 0.0)
        if norm <= 0.0:
            st.diag.degenerate = "pure rotation: all camera centres coincide after the centre solve"
            return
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
                return
        st.world_from_cam = [make_pose(r, c) for r, c in zip(rots, centres)]

    def _depth(self, panoramas: list[Panorama], st: _State) -> tuple[list[np.ndarray], list[np.ndarray]]:
        cfg = self.config
        d = st.sparse_depths[np.isfinite(st.sparse_depths) & (st.sparse_depths > 0)]
        if len(d) < 10:
            baseline = max(float(np.linalg.norm(m[:3, 3])) for m in st.world_from_cam)
            lo, hi = 0.5 * baseline, 100.0 * baseline
            st.diag.warnings.append("few triangulated points: default depth range used")
        else:
            lo, hi = np.percentile(d, 2) / cfg.depth_range_margin, np.percentile(d, 98) * cfg.depth_range_margin
        st.diag.extra["depth_range"] = (float(lo), float(hi))
        return sweep_depths([p.image for p in panoramas], st.world_from_cam, float(lo), float(hi), cfg.sweep())

    def _metric_factor(self, st: _State, depth: Optional[list[np.ndarray]], conf) -> tuple[float, ScaleKind]:
        cfg = self.config
        if cfg.metric_scale is not None:
            return float(cfg.metric_scale), ScaleKind.METRIC
        if cfg.camera_height is not None and depth is not None:
            h = _nadir_height(depth[0], conf[0])
            if h is not None:
                return float(cfg.camera_height) / h, ScaleKind.METRIC
            st.diag.warnings.append("camera_height given but no confident floor depth below panorama 0")
        return 1.0, ScaleKind.UP_TO_SCALE

    def _result(self, panoramas, charts, groups, st: _State, depth, conf) -> PriorResult:
        supplied = self._use_supplied(panoramas, st, depth, conf)
        if supplied is not None:
            depth, conf, s = supplied
            kind = ScaleKind.METRIC
        else:
            s, kind = self._metric_factor(st, depth, conf)
        poses = [make_pose(m[:3, :3], s * m[:3, 3]) for m in st.world_from_cam]
        h = self.config.depth_height
        if depth is None:
            depth = [np.zeros((h, 2 * h), np.float32) for _ in panoramas]
            conf = [np.zeros((h, 2 * h), np.float32) for _ in panoramas]
        depth = [(d * s).astype(np.float32) for d in depth]
        pos = {id(c): k for k, g in enumerate(groups) for c in g}
        out = [_chart_geometry(c, poses[pos[id(c)]], depth[pos[id(c)]], conf[pos[id(c)]]) for c in charts]
        st.diag.extra["times_s"] = st.times
        st.diag.extra["num_features"] = [len(f) for f in st.features]
        return PriorResult(out, poses, kind, st.diag, depth, conf)


def _nadir_height(depth: np.ndarray, conf: np.ndarray, cone_deg: float = 25.0) -> Optional[float]:
    """Median vertical distance (+y of the panorama) of confident points within ``cone_deg`` of the nadir."""
    dirs = erp_directions(*depth.shape)
    near = (dirs[..., 1] > np.cos(np.radians(cone_deg))) & (conf >= 0.5) & (depth > 0)
    if near.sum() < 10:
        return None
    return float(np.median(depth[near] * dirs[..., 1][near]))


def _chart_geometry(c: Chart, world_from_pano: np.ndarray, depth: np.ndarray, conf: np.ndarray) -> ChartGeometry:
    h, w = np.asarray(c.image).shape[:2]
    rot = np.asarray(c.pano_from_chart, dtype=np.float64)
    cam_from_world = invert_pose(world_from_pano @ make_pose(rot, np.zeros(3)))
    z = erp_ray_depth_to_pinhole_z(depth, c.K, rot, h, w).astype(np.float32)
    cf = resample_erp_to_pinhole(conf, c.K, rot, h, w, Interp.NEAREST).astype(np.float32)
    return ChartGeometry(cam_from_world, np.asarray(c.K, dtype=np.float64).copy(), z, np.where(z > 0, cf, 0.0))
