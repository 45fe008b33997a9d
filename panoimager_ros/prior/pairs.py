"""Pairwise stage of the classical prior: match, fit, re-match under the model, and record why.

For every pair ``(i, j)`` with ``0 < j - i <= max_pair_gap``: descriptor matches (ratio test,
mutual check), the pair model of :func:`.relpose.estimate_pair` with an inlier threshold of
``inlier_threshold_px`` feature-chart pixels, then (``guided_matching``) a second round of matching
under that model and a refit when it keeps more inliers. Each pair leaves a :class:`PairRecord`
(matches, inliers, model, residual and, when it was not used, why), which goes into report.json.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from typing import Any

import numpy as np

from panoimager_ros.core.threads import ordered_map
from panoimager_ros.geometry.se3 import rotation_error_deg
from panoimager_ros.prior import relpose as rp
from panoimager_ros.prior.classical_config import ClassicalConfig
from panoimager_ros.prior.features import PanoFeatures, match_features
from panoimager_ros.prior.guided import guided_matches

_MODELS = 3  # models tried per pair (rotation, upright, general): each is a test of the a-contrario count
SEED_STRIDE = 7919  # RANSAC seed offset between the candidate runs of one pair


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
    candidates: int = 1  # distinct candidate models re-matched under their own model (the kept one had most inliers)
    candidate_spread_deg: float = 0.0  # largest rotation between the kept model and a candidate of comparable support
    candidate_runs_agree: int = 0  # RANSAC runs whose model lies within loop_tolerance_deg of the kept one
    rejected: str | None = None  # why the pair model is not used (None: used)
    features: str = "sift"  # which features found the matches: sift, or a learned backend (learned_pairs.py)
    chance_inliers: int | None = None  # learned pairs: most inliers on shuffled correspondences (the chance level)

    def to_json(self) -> dict[str, Any]:
        """The record as JSON-ready data."""
        return asdict(self)


def _fit(fa: PanoFeatures, fb: PanoFeatures, m: np.ndarray, p: rp.RansacParams,
         hint: rp.PairPose | None = None) -> rp.PairPose:
    return rp.estimate_pair(fa.bearings[m[:, 0]], fb.bearings[m[:, 1]], p, hint)


@dataclass(eq=False)  # holds arrays: equality is identity (a field-wise == of arrays raises)
class _Candidate:
    """One model of a pair from the descriptor matches, before and after guided matching."""

    pose: rp.PairPose  # the model (after guided matching once that ran)
    matches: np.ndarray  # (M, 2) the matches it was fitted on
    first_inliers: int  # its inliers among the descriptor matches
    log10_nfa: float  # significance of those (log10_nfa)
    general_done: bool  # the general model was already fitted (no model selection left to do)
    first_R: np.ndarray  # (3, 3) cam_j_from_cam_i of the model from the descriptor matches (before guiding)
    runs: int = 1  # RANSAC runs that returned this model (the same inliers)


def _first_model(fa: PanoFeatures, fb: PanoFeatures, m: np.ndarray, p: rp.RansacParams, cfg: ClassicalConfig,
                 num_pairs: int) -> _Candidate:
    """The model of one RANSAC run on the descriptor matches ``m`` (upright first when guiding follows)."""
    pose, general_done = None, not (p.upright and cfg.guided_matching)
    if not general_done:  # cheap first pass: the upright model only; the general one after guiding
        pose = _fit(fa, fb, m, replace(p, general=False))
    if pose is None or int(pose.inliers.sum()) < cfg.min_inliers:
        pose, general_done = _fit(fa, fb, m, p if pose is None else replace(p, upright=False)), True
    k = int(pose.inliers.sum())
    sample = 2 if pose.model is rp.PairModel.ROTATION else (5 if pose.upright else 8)
    tests = cfg.ransac_iterations * _MODELS * max(num_pairs, 1)  # every hypothesis of every model of every pair
    nfa = log10_nfa(len(m), k, sample, np.radians(p.threshold_deg), tests, pose.model is rp.PairModel.ROTATION)
    return _Candidate(pose, m, k, nfa, general_done, pose.R)


def _same_model(a: rp.PairPose, b: rp.PairPose, threshold_deg: float) -> bool:
    """The two models agree to the inlier threshold (rotation, and translation direction to 3x): one candidate."""
    if np.array_equal(a.inliers, b.inliers):
        return True
    if a.model is not b.model or rotation_error_deg(a.R, b.R) > threshold_deg:
        return False
    return a.model is rp.PairModel.ROTATION or float(rp.angle_deg(a.t, b.t)) <= 3.0 * threshold_deg


def _candidates(fa: PanoFeatures, fb: PanoFeatures, m: np.ndarray, p: rp.RansacParams, cfg: ClassicalConfig,
                num_pairs: int) -> list[_Candidate]:
    """Distinct models of ``cfg.pair_candidates`` RANSAC runs (seeds apart), most descriptor inliers first.

    Models that agree to the inlier threshold (:func:`_same_model`) are one candidate: the runs
    are counted, and the fit with more descriptor inliers stands for them.

    The runs share the pair's hypothesis budget (``ransac_iterations``), so a pair that reaches
    it costs what one run did. Run 0 uses the configured seed: one candidate is the single-run
    behaviour. Only guided matching can tell close candidates apart (:func:`estimate_one`);
    without it one run is made.
    """
    runs = cfg.pair_candidates if cfg.guided_matching else 1
    cap = max(p.iterations // runs, 1)
    out: list[_Candidate] = []
    for r in range(runs):
        c = _first_model(fa, fb, m, replace(p, seed=p.seed + SEED_STRIDE * r, iterations=cap), cfg, num_pairs)
        k = next((n for n, o in enumerate(out) if _same_model(c.pose, o.pose, p.threshold_deg)), None)
        if k is None:  # by position, never list.index: a candidate's arrays have no meaningful ==
            out.append(c)
        elif c.first_inliers > out[k].first_inliers:  # the better-supported fit of the same model stands for both
            out[k] = replace(c, runs=out[k].runs + 1)
        else:
            out[k].runs += 1
    return sorted(out, key=lambda c: -c.first_inliers)  # stable: ties keep the run order


def _guided(fa: PanoFeatures, fb: PanoFeatures, c: _Candidate, p: rp.RansacParams, ratio: float) -> _Candidate:
    """The candidate re-matched under its own model and refitted, when that keeps more inliers."""
    m2 = guided_matches(fa, fb, c.pose, np.radians(p.threshold_deg), ratio)
    if len(m2) > int(c.pose.inliers.sum()):
        pose2 = _fit(fa, fb, m2, p, c.pose)
        if int(pose2.inliers.sum()) > int(c.pose.inliers.sum()):
            return replace(c, pose=pose2, matches=m2, general_done=True)
    return c


def _spread_deg(best: _Candidate, guided: list[_Candidate], ratio: float) -> float:
    """Largest rotation angle (deg) between ``best`` and the candidates with ``ratio`` of its guided inliers."""
    support = ratio * int(best.pose.inliers.sum())
    return max((float(rotation_error_deg(c.pose.R, best.pose.R)) for c in guided
                if c is not best and int(c.pose.inliers.sum()) >= support), default=0.0)


def not_reproduced(agree: int, runs: int, tolerance_deg: float) -> str | None:
    """Why a pair model that no other of ``runs`` RANSAC runs found (``agree`` runs within ``tolerance_deg`` of
    it, itself included) is not used, or None.
    """
    if runs >= 2 and agree < 2:
        return (f"not reproduced: only 1 of {runs} RANSAC runs found this model (the others disagree "
                f"by > loop_tolerance_deg {tolerance_deg:g}): chance agreement?")
    return None


def _select(fa: PanoFeatures, fb: PanoFeatures, cands: list[_Candidate], p: rp.RansacParams, cfg: ClassicalConfig,
            rec: PairRecord) -> tuple[_Candidate, str | None]:
    """The kept candidate after guided matching and, when the pair is not to be used, why (see estimate_one).

    Fills ``rec``'s candidate fields (count, spread, agreeing runs, and the kept one's significance).
    """
    top = cands[0].first_inliers
    ok = [c for c in cands if c.first_inliers >= cfg.candidate_min_ratio * top
          and c.first_inliers >= cfg.min_inliers and c.log10_nfa <= cfg.max_log10_nfa]
    rec.candidates = len(ok)
    guided = [_guided(fa, fb, c, p, cfg.ratio_test) for c in ok]
    best = max(guided, key=lambda c: int(c.pose.inliers.sum()))  # first of the ties: more descriptor inliers
    rec.first_inliers, rec.log10_nfa = best.first_inliers, float(best.log10_nfa)
    rec.candidate_spread_deg = _spread_deg(best, guided, cfg.candidate_min_ratio)
    rec.candidate_runs_agree = sum(c.runs for c in cands
                                   if rotation_error_deg(c.first_R, best.first_R) <= cfg.loop_tolerance_deg)
    runs, tol = sum(c.runs for c in cands), cfg.loop_tolerance_deg
    why = not_reproduced(rec.candidate_runs_agree, runs, tol)
    if why is not None:
        return best, why
    if rec.candidate_spread_deg > tol:
        return best, (f"ambiguous: {len(guided)} candidate models with comparable support disagree by "
                      f"{rec.candidate_spread_deg:.1f} deg (> loop_tolerance_deg {tol:g})")
    return best, None


def estimate_one(fa: PanoFeatures, fb: PanoFeatures, i: int, j: int, cfg: ClassicalConfig,
                 num_pairs: int = 1) -> tuple[rp.PairEdge | None, PairRecord]:
    """One pair: (edge or None, record). ``cfg`` is a ClassicalConfig; ``num_pairs`` pairs are tested in all.

    The candidates (:func:`_candidates`) that keep ``candidate_min_ratio`` of the best descriptor
    inlier count and are significant on their own are each re-matched under their model; the one
    with the most inliers after that is kept. Close wide-baseline models (a rotation a degree or
    two apart, traded against the translation) each gather their own guided support, and the
    true one gathers more. When a candidate with ``candidate_min_ratio`` of the kept one's guided
    inliers disagrees with it by more than ``loop_tolerance_deg``, the pair is ambiguous and not
    used; so is a model that no second run reproduces (to ``loop_tolerance_deg``). Guided
    matching gathers a few hundred matches under any model on repetitive texture, so only a
    model that the runs reproduce, with no rival, is trusted.
    """
    p = cfg.ransac(max(fa.pixel_angle_rad, fb.pixel_angle_rad) or np.radians(0.2))
    m = match_features(fa, fb, cfg.ratio_test, cfg.mutual_check)
    rec = PairRecord(i, j, len(m), 0, None, False, None, None, float(p.threshold_deg))
    if len(m) < cfg.min_matches:
        rec.rejected = f"only {len(m)} matches (< min_matches {cfg.min_matches})"
        return None, rec
    cands = _candidates(fa, fb, m, p, cfg, num_pairs)
    best = cands[0]
    rec.first_inliers, rec.log10_nfa = best.first_inliers, float(best.log10_nfa)
    if best.first_inliers >= cfg.min_inliers and best.log10_nfa > cfg.max_log10_nfa:
        rec.matches, rec.inliers, rec.model = len(m), best.first_inliers, best.pose.model.value
        rec.rejected = (f"not significant: {best.first_inliers} {best.pose.model.value} inliers of {len(m)} matches "
                        f"could be chance (log10 NFA {best.log10_nfa:.1f} > max_log10_nfa {cfg.max_log10_nfa:g})")
        return None, rec
    if cfg.guided_matching and best.first_inliers >= cfg.min_inliers:
        best, why = _select(fa, fb, cands, p, cfg, rec)
        if why is not None:
            rec.matches, rec.inliers, rec.model = len(best.matches), int(best.pose.inliers.sum()), best.pose.model.value
            rec.rejected = why
            return None, rec
    pose, m = best.pose, best.matches
    if not best.general_done:  # model selection against the general model on the final matches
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
