"""Pairwise stage of the classical prior: match, fit, re-match under the model, and record why.

For every pair ``(i, j)`` with ``0 < j - i <= max_pair_gap``: descriptor matches (ratio test,
mutual check), the pair model of :func:`.relpose.estimate_pair` with an inlier threshold of
``inlier_threshold_px`` feature-chart pixels, then (``guided_matching``) a second round of matching
under that model and a refit when it keeps more inliers. Each pair leaves a :class:`PairRecord`
(matches, inliers, model, residual and, when it was not used, why), which goes into report.json.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from typing import Any, Optional

import numpy as np

from panoimager_ros.prior import relpose as rp
from panoimager_ros.prior.features import PanoFeatures, match_features
from panoimager_ros.prior.guided import guided_matches


@dataclass
class PairRecord:
    """What happened to one pair (report.json ``prior.pairs``)."""

    i: int  # first panorama (input position)
    j: int  # second panorama
    matches: int  # descriptor matches (after guided matching when it ran)
    inliers: int  # inliers of the selected model (0 when none was fitted)
    model: Optional[str]  # "rotation" | "essential" | None
    upright: bool  # the essential model is the upright one
    residual_deg: Optional[float]  # median angular residual of the inliers (deg)
    parallax_deg: Optional[float]  # median rotation-compensated parallax (deg)
    threshold_deg: float  # inlier threshold used (deg)
    rejected: Optional[str] = None  # why the pair model is not used (None: used)

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


def _fit(fa: PanoFeatures, fb: PanoFeatures, m: np.ndarray, p: rp.RansacParams,
         hint: Optional[rp.PairPose] = None) -> rp.PairPose:
    return rp.estimate_pair(fa.bearings[m[:, 0]], fb.bearings[m[:, 1]], p, hint)


def estimate_one(fa: PanoFeatures, fb: PanoFeatures, i: int, j: int, cfg) -> tuple[Optional[rp.PairEdge], PairRecord]:  # noqa: ANN001
    """One pair: (edge or None, record). ``cfg`` is a ClassicalConfig."""
    p = cfg.ransac(max(fa.pixel_angle_rad, fb.pixel_angle_rad) or np.radians(0.2))
    m = match_features(fa, fb, cfg.ratio_test, cfg.mutual_check)
    rec = PairRecord(i, j, len(m), 0, None, False, None, None, float(p.threshold_deg))
    if len(m) < cfg.min_matches:
        rec.rejected = f"only {len(m)} matches (< min_matches {cfg.min_matches})"
        return None, rec
    pose, general_done = None, not (p.upright and cfg.guided_matching)
    if not general_done:  # cheap first pass: the upright model only; the general one after guiding
        pose = _fit(fa, fb, m, replace(p, general=False))
    if pose is None or int(pose.inliers.sum()) < cfg.min_inliers:
        pose, general_done = _fit(fa, fb, m, p if pose is None else replace(p, upright=False)), True
    if cfg.guided_matching and int(pose.inliers.sum()) >= cfg.min_inliers:
        m2 = guided_matches(fa, fb, pose, np.radians(p.threshold_deg), cfg.ratio_test)
        if len(m2) > int(pose.inliers.sum()):
            pose2 = _fit(fa, fb, m2, p, pose)
            if int(pose2.inliers.sum()) > int(pose.inliers.sum()):
                m, pose, general_done = m2, pose2, True
    if not general_done:  # model selection against the general model on the final matches
        pose = _fit(fa, fb, m, p, pose)
    rec.matches, rec.inliers, rec.model = len(m), int(pose.inliers.sum()), pose.model.value
    rec.upright, rec.residual_deg, rec.parallax_deg = bool(pose.upright), float(pose.residual_deg), float(pose.parallax_deg)
    if rec.inliers < cfg.min_inliers:
        rec.rejected = f"only {rec.inliers} {pose.model.value} inliers of {len(m)} matches (< min_inliers {cfg.min_inliers})"
        return None, rec
    return rp.PairEdge(i, j, pose, m), rec


def estimate_pairs(features: list[PanoFeatures], cfg, usable: list[bool]) -> tuple[list[rp.PairEdge], list[PairRecord]]:  # noqa: ANN001
    """Every pair within ``cfg.max_pair_gap`` of panoramas that are ``usable`` (enough features)."""
    edges, records = [], []
    n = len(features)
    for i in range(n):
        for j in range(i + 1, min(n, i + cfg.max_pair_gap + 1)):
            if not (usable[i] and usable[j]):
                continue
            e, rec = estimate_one(features[i], features[j], i, j, cfg)
            records.append(rec)
            if e is not None:
                edges.append(e)
    return edges, records
