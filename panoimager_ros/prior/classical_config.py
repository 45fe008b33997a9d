"""The classical prior's settings (``prior.classical.*``): features, pairs, learned fallback, sweep.

Kept below the modules that use them (:mod:`.classical`, :mod:`.pairs`, :mod:`.learned_pairs`), so
those import their configuration from here rather than from each other.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np

from panoimager_ros.core.errors import ConfigError
from panoimager_ros.core.threads import resolve_workers
from panoimager_ros.prior import learned as lf
from panoimager_ros.prior import relpose as rp
from panoimager_ros.prior.feature_charts import FeatureParams
from panoimager_ros.prior.features import Detector
from panoimager_ros.prior.planesweep import SweepParams


class Matcher(enum.Enum):
    """Which features the classical prior's pairs use (module doc)."""

    SIFT = "sift"
    AUTO = "auto"
    XFEAT = lf.XFEAT
    ALIKED = lf.ALIKED


@dataclass
class LearnedConfig:
    """Extraction and acceptance rule of the learned pairs (``prior.classical.learned.*``)."""

    max_keypoints: int = 2048  # keypoints per cube face (5 faces: the nadir is dropped)
    face_px: int = 768  # cube faces are at most this wide (and no wider than the panorama's resolution gives)
    threshold_deg: float = 1.0  # angular inlier threshold of the bearing RANSAC (deg)
    ransac_iterations: int = 10000  # most hypotheses per model (the chance fits use the same budget)
    min_inliers: int = 50  # inliers below which a learned pair is not used
    chance_ratio: float = 4.0  # inliers must reach this multiple of the chance level
    chance_shuffles: int = 3  # shuffles of the correspondences that measure the chance level
    min_cells: int = 10  # inliers must cover this many cells of cell_deg in both panoramas
    cell_deg: float = 15.0  # cell size (deg) of the spread test
    max_tilt_deg: float = 3.0  # the pair rotation may tilt the vertical by at most this (deg)
    runs: int = 4  # RANSAC runs per pair (seeds apart): the model with most inliers is kept, and at least two runs
    #   must agree with it to loop_tolerance_deg (ZInD 4-6: one run in two lands 3-5 deg of yaw off, 5 fewer inliers)
    min_parallax_deg: float = 2.0  # an essential model needs this median parallax (deg; 0: no floor): below it the
    #   rotation and the side of the translation trade off at threshold_deg; ZInD 4-6's right model has 2.2-2.6

    def __post_init__(self) -> None:
        for key in ("max_keypoints", "face_px", "ransac_iterations", "min_inliers", "min_cells"):
            if int(getattr(self, key)) < 8:
                raise ConfigError(f"classical.learned.{key}", f"must be >= 8, got {getattr(self, key)}")
        for key in ("threshold_deg", "chance_ratio", "cell_deg", "max_tilt_deg"):
            if not float(getattr(self, key)) > 0.0:
                raise ConfigError(f"classical.learned.{key}", f"must be > 0, got {getattr(self, key)}")
        if not float(self.min_parallax_deg) >= 0.0:
            raise ConfigError("classical.learned.min_parallax_deg", f"must be >= 0, got {self.min_parallax_deg}")
        if int(self.runs) < 1:
            raise ConfigError("classical.learned.runs", f"must be >= 1, got {self.runs}")
        if int(self.chance_shuffles) < 1:
            raise ConfigError("classical.learned.chance_shuffles", f"must be >= 1, got {self.chance_shuffles}")


@dataclass
class ClassicalConfig:
    """Settings of the classical (feature + plane-sweep) prior."""

    detector: Detector = Detector.SIFT  # keypoint detector / descriptor
    feature_max_height: int = 512  # features come from the input panorama, area-downscaled to at most this height
    feature_budget: int = 6000  # keypoints kept per panorama (the strongest: an adaptive contrast threshold)
    feature_min_contrast: float = 0.004  # SIFT contrast threshold of the detection pass (floor of the adaptive one)
    root_sift: bool = True  # RootSIFT descriptors (Hellinger distance), SIFT only
    feature_fov_deg: float = 100.0  # field of view of the 6 cube-face feature charts (deg, > 90)
    ratio_test: float = 0.8  # Lowe ratio of nearest / second-nearest descriptor distance
    mutual_check: bool = True  # keep only mutual nearest-neighbour matches
    guided_matching: bool = True  # re-match under each accepted pair model (epipolar / rotation constraint)
    pair_candidates: int = 4  # RANSAC runs per pair (seeds apart); each distinct model is re-matched under itself
    #   and the one with the most guided inliers is kept (pairs.estimate_one); 1 = one run, no choice
    candidate_min_ratio: float = 0.8  # a candidate takes part with >= this fraction of the best one's descriptor
    #   inliers (and significant on its own)
    min_matches: int = 20  # a pair with fewer matches is not used
    min_inliers: int = 15  # a pair whose selected model keeps fewer inliers is not used
    max_log10_nfa: float = 0.0  # a pair model is used only if fewer than 10^this chance models would have as many
    #   unguided inliers over the whole search (a-contrario, pairs.log10_nfa); guided matches never count
    max_pair_gap: int = 5  # pairs (i, j) with 0 < j - i <= gap are estimated (5: every pair of <= 6 panoramas)
    inlier_threshold_px: float = 1.5  # inlier threshold in pixels of the feature charts' angular resolution
    ransac_iterations: int = 100000  # most RANSAC hypotheses per model and pair (adaptive, usually far fewer)
    ransac_confidence: float = 0.999  # adaptive RANSAC stops at this probability of an all-inlier sample
    upright: bool = True  # also fit the level-camera model (yaw + translation); model selection picks one
    upright_ratio: float = 0.95  # the upright model wins with >= this fraction of the general model's inliers
    loop_tolerance_deg: float = 3.0  # rotation-loop error (triplets, averaging residual) above which a pair is dropped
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
    metric_scale: float | None = None  # known first baseline (m) -> METRIC; else first baseline = 1
    camera_height: float | None = None  # camera height above the floor (m), alternative metric scale
    use_supplied_depth: bool = True  # use Panorama.depth (metric ERP ray depth) when every panorama has one
    seed: int = 0  # RANSAC seed
    workers: int = 0  # threads for the per-panorama features and the pairs (0 = one per CPU core, at most 4);
    #   the result is the same for any count (core/threads.py)
    matcher: Matcher = Matcher.AUTO  # sift | auto (learned features where SIFT leaves panoramas unregistered)
    #   | xfeat_lighterglue | aliked_lightglue (learned_pairs.py)
    learned: LearnedConfig = field(default_factory=LearnedConfig)  # the learned pairs' extraction and acceptance

    def __post_init__(self) -> None:
        if not isinstance(self.detector, Detector):
            raise ConfigError("classical.detector", f"expected a Detector, got {self.detector!r}")
        if not isinstance(self.matcher, Matcher) or not isinstance(self.learned, LearnedConfig):
            raise ConfigError("classical.matcher", f"expected one of {', '.join(m.value for m in Matcher)}, "
                                                   f"got {self.matcher!r}")
        for key in ("feature_budget", "ransac_iterations", "depth_height", "num_depth_planes", "min_matches",
                    "feature_max_height"):
            if int(getattr(self, key)) < (8 if key != "num_depth_planes" else 3):
                raise ConfigError(f"classical.{key}", f"too small: {getattr(self, key)}")
        if not 0.0 < self.ratio_test <= 1.0:
            raise ConfigError("classical.ratio_test", f"must lie in (0, 1], got {self.ratio_test}")
        for key in ("inlier_threshold_px", "loop_tolerance_deg", "feature_min_contrast"):
            if not float(getattr(self, key)) > 0.0:
                raise ConfigError(f"classical.{key}", f"must be > 0, got {getattr(self, key)}")
        self._check_ranges()

    def _check_ranges(self) -> None:
        if not 0.0 < self.ransac_confidence < 1.0:
            raise ConfigError("classical.ransac_confidence", f"must lie in (0, 1), got {self.ransac_confidence}")
        if not 90.0 < self.feature_fov_deg < 150.0:
            raise ConfigError("classical.feature_fov_deg", f"must lie in (90, 150), got {self.feature_fov_deg}")
        if self.zncc_window % 2 == 0 or self.aggregation_window % 2 == 0:
            raise ConfigError("classical.zncc_window", "zncc_window and aggregation_window must be odd")
        for key in ("metric_scale", "camera_height"):
            v = getattr(self, key)
            if v is not None and not float(v) > 0.0:
                raise ConfigError(f"classical.{key}", f"must be > 0 metres or None, got {v}")
        resolve_workers(self.workers)
        if int(self.max_pair_gap) < 1:
            raise ConfigError("classical.max_pair_gap", f"must be >= 1, got {self.max_pair_gap}")
        if int(self.pair_candidates) < 1:
            raise ConfigError("classical.pair_candidates", f"must be >= 1, got {self.pair_candidates}")
        if not 0.0 < self.candidate_min_ratio <= 1.0:
            raise ConfigError("classical.candidate_min_ratio", f"must lie in (0, 1], got {self.candidate_min_ratio}")

    def ransac(self, pixel_angle_rad: float) -> rp.RansacParams:
        """RANSAC settings for features whose chart pixel subtends ``pixel_angle_rad``."""
        thr = self.inlier_threshold_px * float(np.degrees(pixel_angle_rad))
        return rp.RansacParams(thr, self.ransac_iterations, self.min_parallax_deg, self.rotation_inlier_ratio,
                               self.seed, self.ransac_confidence, self.upright, self.upright_ratio)

    def features(self) -> FeatureParams:
        """Feature detection settings of this config."""
        return FeatureParams(self.detector, self.feature_max_height, self.feature_budget, self.feature_min_contrast,
                             self.root_sift, self.feature_fov_deg)

    def sweep(self) -> SweepParams:
        """Plane-sweep settings of this config."""
        return SweepParams(height=self.depth_height, num_planes=self.num_depth_planes, zncc_window=self.zncc_window,
                           aggregation_window=self.aggregation_window, min_zncc=self.min_zncc,
                           min_triangulation_deg=self.min_triangulation_deg, consistency_tol=self.consistency_tol,
                           fill_confidence=self.fill_confidence)
