"""Pairwise stage of the classical prior: match, fit, re-match under the model, and record why.

For every pair ``(i, j)`` with ``0 < j - i <= max_pair_gap``: descriptor matches (ratio test,
mutual check), the pair model of :func:`.relpose.estimate_pair` with an inlier threshold of
``inlier_threshold_px`` feature-chart pixels, then (``guided_matching``) a second round of matching
under that model and a refit when it keeps more inliers. Each pair leaves a :class:`PairRecord`
(matches, inliers, model, residual and, when it was not used, why), which goes into report.json.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from panoimager_ros.core.threads import ordered_map
from panoimager_ros.prior import relpose as rp
from panoimager_ros.prior.features import PanoFeatures, match_features
from panoimager_ros.prior.guided import guided_matches

if TYPE_CHECKING:
    from panoimager_ros.prior.classical import ClassicalConfig

_MODELS = 3  # models tried per pair (rotation, upright, general): each is a test of the a-contrario count


@dataclass
class PairRecord:
    """What happened to one pair (report.json ``prior.pairs``)."""

    i: int  # first panorama (input position)
    j: int  # second panorama
    matches: int  # descriptor matches (after guided matching when it ran)
    inliers: int  # inliers of the selected model (0 when none was fitted)
    model: str | None  # "rotation" | "essential" | None
    upright: bool  # the essential model is the upright one
    residual_deg: float | None  # median angular residual of the inliers (deg)
    parallax_deg: float | None  # median rotation-compensated parallax (deg)
    threshold_deg: float  # inlier threshold used (deg)
    first_inliers: int = 0  # inliers among the descriptor matches, before guided matching
    log10_nfa: float | None = None  # significance of those (log10 of the chance models; see log10_nfa)
    rejected: str | None = None  # why the pair model is not used (None: used)

    def to_json(self) -> dict[str, Any]:
        """The record as JSON-ready data."""
        return asdict(self)


def _fit(fa: PanoFeatures, fb: PanoFeatures, m: np.ndarray, p: rp.RansacParams,
         hint: rp.PairPose | None = None) -> rp.PairPose:
    return rp.estimate_pair(fa.bearings[m[:, 0]], fb.bearings[m[:, 1]], p, hint)


def estimate_one(fa: PanoFeatures, fb: PanoFeatures, i: int, j: int, cfg: ClassicalConfig,
                 num_pairs: int = 1) -> tuple[rp.PairEdge | None, PairRecord]:
    """One pair: (edge or None, record). ``cfg`` is a ClassicalConfig; ``num_pairs`` pairs are tested in all."""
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
    rec.first_inliers = k = int(pose.inliers.sum())
    sample = 2 if pose.model is rp.PairModel.ROTATION else (5 if pose.upright else 8)
    tests = p.iterations * _MODELS * max(num_pairs, 1)  # every hypothesis of every model of every pair
    rec.log10_nfa = log10_nfa(len(m), k, sample, np.radians(p.threshold_deg), tests,
                              pose.model is rp.PairModel.ROTATION)
    if k >= cfg.min_inliers and rec.log10_nfa > cfg.max_log10_nfa:
        rec.matches, rec.inliers, rec.model = len(m), k, pose.model.value
        rec.rejected = (f"not significant: {k} {pose.model.value} inliers of {len(m)} matches could be chance "
                        f"(log10 NFA {rec.log10_nfa:.1f} > max_log10_nfa {cfg.max_log10_nfa:g})")
        return None, rec
    if cfg.guided_matching and int(pose.inliers.sum()) >= cfg.min_inliers:
        m2 = guided_matches(fa, fb, pose, np.radians(p.threshold_deg), cfg.ratio_test)
        if len(m2) > int(pose.inliers.sum()):
            pose2 = _fit(fa, fb, m2, p, pose)
            if int(pose2.inliers.sum()) > int(pose.inliers.sum()):
                m, pose, general_done = m2, pose2, True
    if not general_done:  # model selection against the general model on the final matches
        pose = _fit(fa, fb, m, p, pose)
    rec.matches, rec.inliers, rec.model = len(m), int(pose.inliers.sum()), pose.model.value
    rec.upright = bool(pose.upright)
    rec.residual_deg, rec.parallax_deg = float(pose.residual_deg), float(pose.parallax_deg)
    if rec.inliers < cfg.min_inliers:
        rec.rejected = (f"only {rec.inliers} {pose.model.value} inliers of {len(m)} matches "
                        f"(< min_inliers {cfg.min_inliers})")
        return None, rec
    return rp.PairEdge(i, j, pose, m, float(rec.log10_nfa)), rec


def estimate_pairs(features: list[PanoFeatures], cfg: ClassicalConfig,
                   usable: list[bool]) -> tuple[list[rp.PairEdge], list[PairRecord]]:
    """Every pair within ``cfg.max_pair_gap`` of panoramas that are ``usable`` (enough features)."""
    edges, records = [], []
    n = len(features)
    pairs = [(i, j) for i in range(n) for j in range(i + 1, min(n, i + cfg.max_pair_gap + 1))
             if usable[i] and usable[j]]
    def one(ij: tuple[int, int]) -> tuple[rp.PairEdge | None, PairRecord]:
        return estimate_one(features[ij[0]], features[ij[1]], ij[0], ij[1], cfg, len(pairs))

    for e, rec in ordered_map(one, pairs, cfg.workers):  # each pair seeds its own RANSAC: same result any count
        records.append(rec)
        if e is not None:
            edges.append(e)
    return edges, records


def log10_nfa(n: int, k: int, sample: int, threshold_rad: float, hypotheses: int, rotation: bool) -> float:
    """log10 of the expected number of models with >= k inliers among n matches by chance (a-contrario).

    A random bearing pair agrees with a given essential model with probability ``sin(thr)`` (the
    band of a great circle), with a rotation model ``(1 - cos thr) / 2`` (a cap). The ``sample``
    points of a minimal set are inliers by construction, so only the other ``k - sample`` count;
    ``hypotheses`` models were tried (all hypotheses of all models of all pairs). Below 0 (fewer
    than one chance model over the whole search), the pair is significant.
    """
    from math import lgamma, log, log10

    if k <= sample:
        return float("inf")
    p = (1.0 - np.cos(threshold_rad)) / 2.0 if rotation else float(np.sin(threshold_rad))
    m, j = n - sample, k - sample
    if j > m:
        return float("inf")
    if p <= 0.0:
        return log10(max(hypotheses, 1)) - 300.0  # the old floor: no chance agreement at all
    if p >= 1.0:
        return log10(max(hypotheses, 1))
    # the binomial tail P(X >= j), X ~ B(m, p), in log space: the terms overflow a float (and
    # comb() an int-to-float conversion) once m reaches a few thousand matches
    lp, lq, lm = log(p), log(1.0 - p), lgamma(m + 1)
    logs = np.array([lm - lgamma(x + 1) - lgamma(m - x + 1) + x * lp + (m - x) * lq for x in range(j, m + 1)])
    top = float(logs.max())
    log_tail = top + log(float(np.exp(logs - top).sum()))
    return log10(max(hypotheses, 1)) + log_tail / log(10.0)
