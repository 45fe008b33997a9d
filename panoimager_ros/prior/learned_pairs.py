"""The classical prior's learned-feature pair stage: a fallback where SIFT leaves panoramas unregistered.

``ClassicalConfig.matcher``: ``sift`` (SIFT alone), ``auto`` (SIFT first; when it leaves a
panorama unregistered, the pairs without an accepted SIFT model are matched again with the
first learned backend that runs here), or a learned backend by name (every pair without an
accepted SIFT model is matched again with it). Learned matchers find confident wrong pairs on
repeated structure (lamps, pergola bays), so a learned pair model is used only when it passes
every test of :class:`LearnedConfig`:

* at least ``min_inliers`` inliers of the bearing essential / rotation model
  (:func:`.relpose.estimate_pair`, ``threshold_deg``);
* at least ``chance_ratio`` times the chance level: the most inliers the same fit finds on the
  same matches with panorama j's side shuffled (``chance_shuffles`` shuffles);
* the model with most inliers of ``runs`` RANSAC runs, found again (to ``loop_tolerance_deg``)
  by at least one other run: on weak parallax one run in two can land in a basin a few degrees
  of yaw off, with slightly fewer inliers;
* an essential model with a median parallax of at least ``min_parallax_deg``: with less, a yaw
  error trades off against the translation at the inlier threshold, and the model may place the
  panorama on the wrong side of its partner (a rotation model needs no parallax);
* inliers spread over at least ``min_cells`` cells of ``cell_deg`` (azimuth x elevation) in both
  panoramas (a repeated object in one face pair covers few);
* a relative rotation that tilts the vertical by at most ``max_tilt_deg`` (level panoramas).

Then the triplet loop checks and the rotation averaging of :mod:`.registration` run over SIFT
and learned pairs together; a learned pair counts as weaker evidence than any SIFT pair (its
``log10_nfa`` is ``1 / (inliers / chance)`` > 0), so a loop that breaks drops it first.
Missing packages or weights: one warning line, and the SIFT result stands.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import replace
from typing import Any

import numpy as np

from panoimager_ros.core.errors import BackendUnavailableError
from panoimager_ros.core.threads import ordered_map, resolve_workers
from panoimager_ros.geometry.se3 import rotation_error_deg
from panoimager_ros.prior import learned as lf
from panoimager_ros.prior import relpose as rp
from panoimager_ros.prior.classical_config import ClassicalConfig, LearnedConfig, Matcher
from panoimager_ros.prior.pairs import SEED_STRIDE, PairRecord, not_reproduced
from panoimager_ros.prior.registration import register


def cells_covered(bearings: np.ndarray, cell_deg: float) -> int:
    """Distinct (azimuth, elevation) cells of ``cell_deg`` that the bearings (N, 3) fall in."""
    if len(bearings) == 0:
        return 0
    az = np.degrees(np.arctan2(bearings[:, 0], bearings[:, 2])) + 180.0
    el = np.degrees(np.arcsin(np.clip(-bearings[:, 1], -1.0, 1.0))) + 90.0
    return len({(int(a // cell_deg), int(e // cell_deg)) for a, e in zip(az, el)})


def tilt_deg(r: np.ndarray) -> float:
    """Angle (deg) by which a rotation tilts the vertical (optical y)."""
    y = np.array([0.0, 1.0, 0.0])
    return float(np.degrees(np.arccos(np.clip(float((r @ y) @ y), -1.0, 1.0))))


def _params(lc: LearnedConfig, cfg: ClassicalConfig, seed: int) -> rp.RansacParams:
    return rp.RansacParams(lc.threshold_deg, lc.ransac_iterations, cfg.min_parallax_deg, cfg.rotation_inlier_ratio,
                           seed, cfg.ransac_confidence, cfg.upright, cfg.upright_ratio)


def chance_inliers(ba: np.ndarray, bb: np.ndarray, p: rp.RansacParams, shuffles: int, seed: int) -> int:
    """Most inliers of the same fit on the matches with one side shuffled (``shuffles`` times)."""
    rng = np.random.default_rng(seed)
    best = 0
    for s in range(shuffles):
        perm = rng.permutation(len(bb))
        pose = rp.estimate_pair(ba, bb[perm], rp.RansacParams(**{**p.__dict__, "seed": p.seed + 1 + s}))
        best = max(best, int(pose.inliers.sum()))
    return best


def judge(pose: rp.PairPose, ba: np.ndarray, bb: np.ndarray, chance: int, lc: LearnedConfig) -> str | None:
    """Why a learned pair model is not used (the module doc's rule), or None."""
    k = int(pose.inliers.sum())
    if k < lc.min_inliers:
        return f"only {k} inliers (< learned.min_inliers {lc.min_inliers})"
    if k < lc.chance_ratio * max(chance, 1):
        return f"{k} inliers, only {k / max(chance, 1):.1f}x the chance level {chance} (< {lc.chance_ratio:g}x)"
    if pose.model is rp.PairModel.ESSENTIAL and pose.parallax_deg < lc.min_parallax_deg:
        return (f"median parallax {pose.parallax_deg:.1f} deg (< learned.min_parallax_deg {lc.min_parallax_deg:g}): "
                "the rotation and the translation's side are not separable")
    ca, cb = cells_covered(ba[pose.inliers], lc.cell_deg), cells_covered(bb[pose.inliers], lc.cell_deg)
    if min(ca, cb) < lc.min_cells:
        return (f"inliers cover {ca} and {cb} cells of {lc.cell_deg:g} deg (< learned.min_cells {lc.min_cells}): "
                "one repeated object?")
    if tilt_deg(pose.R) > lc.max_tilt_deg:
        return (f"the rotation tilts the vertical by {tilt_deg(pose.R):.1f} deg "
                f"(> learned.max_tilt_deg {lc.max_tilt_deg:g})")
    return None


def best_of_runs(ba: np.ndarray, bb: np.ndarray, p: rp.RansacParams, runs: int, tolerance_deg: float
                 ) -> tuple[rp.PairPose, int]:
    """The model with most inliers of ``runs`` RANSAC runs (seeds ``SEED_STRIDE`` apart; the first of ties) and how
    many runs found a rotation within ``tolerance_deg`` of it (itself included).
    """
    poses = [rp.estimate_pair(ba, bb, replace(p, seed=p.seed + SEED_STRIDE * r)) for r in range(runs)]
    best = max(poses, key=lambda q: int(q.inliers.sum()))
    agree = sum(1 for q in poses if rotation_error_deg(q.R, best.R) <= tolerance_deg)
    return best, agree


def learned_pair(la: lf.LearnedFeatures, lb: lf.LearnedFeatures, i: int, j: int, offsets: tuple[int, int],
                 cfg: ClassicalConfig) -> tuple[rp.PairEdge | None, PairRecord]:
    """One pair from learned matches: (edge or None, record). Edge matches index SIFT + learned bearings."""
    lc = cfg.learned
    m = lf.match(la, lb, _extract_params(cfg, la.backend))
    p = _params(lc, cfg, cfg.seed + 1000 * i + j)
    rec = PairRecord(i, j, len(m), 0, None, False, None, None, float(lc.threshold_deg), features=la.backend)
    if len(m) < max(lc.min_inliers, 8):
        rec.rejected = f"only {len(m)} {la.backend} matches (< learned.min_inliers {lc.min_inliers})"
        return None, rec
    ba, bb = la.bearings[m[:, 0]], lb.bearings[m[:, 1]]
    pose, rec.candidate_runs_agree = best_of_runs(ba, bb, p, lc.runs, cfg.loop_tolerance_deg)
    chance = chance_inliers(ba, bb, p, lc.chance_shuffles, p.seed)
    k = int(pose.inliers.sum())
    rec.inliers, rec.first_inliers, rec.model, rec.upright = k, k, pose.model.value, bool(pose.upright)
    rec.residual_deg, rec.parallax_deg, rec.chance_inliers = float(pose.residual_deg), float(pose.parallax_deg), chance
    rec.log10_nfa = float(max(chance, 1) / max(k, 1))  # > 0: weaker than any significant SIFT pair
    rec.rejected = judge(pose, ba, bb, chance, lc)
    if rec.rejected is None:
        rec.rejected = not_reproduced(rec.candidate_runs_agree, lc.runs, cfg.loop_tolerance_deg)
    if rec.rejected is not None:
        return None, rec
    return rp.PairEdge(i, j, pose, m + np.array(offsets), rec.log10_nfa), rec


def _extract_params(cfg: ClassicalConfig, backend: str) -> lf.LearnedParams:
    return lf.LearnedParams(backend, cfg.learned.max_keypoints, cfg.learned.face_px, cfg.feature_fov_deg)


def fallback_pairs(cfg: ClassicalConfig, n: int, edges: list[rp.PairEdge], usable: list[bool],
                   registered: list[int]) -> list[tuple[int, int]]:
    """The pairs the learned matcher estimates (the pairs without an accepted SIFT model).

    None under ``sift``, and under ``auto`` none unless SIFT leaves a usable panorama unregistered.
    """
    if cfg.matcher is Matcher.SIFT:
        return []
    if cfg.matcher is Matcher.AUTO and all(k in registered for k in range(n) if usable[k]):
        return []
    have = {(e.i, e.j) for e in edges}
    return [(i, j) for i in range(n) for j in range(i + 1, min(n, i + cfg.max_pair_gap + 1))
            if usable[i] and usable[j] and (i, j) not in have]


def _backend(cfg: ClassicalConfig, warnings: list[str]) -> str | None:
    names = lf.LEARNED if cfg.matcher is Matcher.AUTO else (cfg.matcher.value,)
    why = []
    for name in names:
        reason = lf.unavailable(name)
        if reason is None:
            return name
        why.append(reason)
    warnings.append("learned features not used, the SIFT pairs stand: " + "; ".join(why))
    return None


def learned_edges(images: list[np.ndarray], sift_sizes: list[int], pairs: list[tuple[int, int]],
                  cfg: ClassicalConfig, warnings: list[str],
                  ) -> tuple[list[rp.PairEdge], list[PairRecord], dict[int, lf.LearnedFeatures], dict[str, Any]]:
    """(edges, records, learned features per panorama, stats) of ``pairs`` (see fallback_pairs).

    Edge matches index panorama k's SIFT bearings followed by its learned bearings (offset
    ``sift_sizes[k]``).
    """
    backend = _backend(cfg, warnings) if pairs else None
    if backend is None:
        return [], [], {}, {}
    need = sorted({k for ij in pairs for k in ij})
    params = _extract_params(cfg, backend)

    def one(ij: tuple[int, int]) -> tuple[rp.PairEdge | None, PairRecord]:
        i, j = ij
        return learned_pair(feats[i], feats[j], i, j, (sift_sizes[i], sift_sizes[j]), cfg)

    try:
        with lf.threads_per_worker(resolve_workers(cfg.workers)):
            feats = dict(zip(need, ordered_map(lambda k: lf.extract(images[k], params), need, cfg.workers)))
            results = list(ordered_map(one, pairs, cfg.workers))
    except (BackendUnavailableError, RuntimeError) as exc:
        warnings.append(f"learned features ({backend}) failed, the SIFT pairs stand: {str(exc).splitlines()[0]}")
        return [], [], {}, {}
    edges = [e for e, _ in results if e is not None]
    stats = {"backend": backend, "pairs": [list(ij) for ij in pairs],
             "keypoints": {str(k): len(f) for k, f in feats.items()}}
    return edges, [r for _, r in results], feats, stats


def bridge_pairs(n: int, edges: Sequence[rp.PairEdge], scales: np.ndarray, learned: Sequence[bool]
                 ) -> list[tuple[int, int]]:
    """The known-scale essential SIFT pairs to match again with the learned matcher (:func:`bridge_edges`): those
    beside a fixed end of an essential learned edge whose unknown scale leaves its other end loose
    (:func:`~panoimager_ros.prior.relpose.loose_centres`; ``learned[k]``: edge k came from learned matches).
    """
    loose = set(rp.loose_centres(n, list(edges), scales))
    ends = {p for e, s, lrn in zip(edges, scales, learned) if lrn and loose & {e.i, e.j} and not np.isfinite(s)
            and e.pose.model is rp.PairModel.ESSENTIAL for p in (e.i, e.j) if p not in loose}
    return sorted({(e.i, e.j) for e, s, lrn in zip(edges, scales, learned) if np.isfinite(s) and not lrn
                   and e.pose.model is rp.PairModel.ESSENTIAL and {e.i, e.j} & ends})


def bridge_edges(feats: dict[int, lf.LearnedFeatures], pairs: Sequence[tuple[int, int]], sift_sizes: Sequence[int],
                 cfg: ClassicalConfig, warnings: list[str]) -> list[rp.PairEdge]:
    """Learned models of SIFT pairs (i, j), for a learned pair's scale only: such a model shares the learned
    pair's keypoints in their common panorama, and its baseline is the SIFT pair's own
    (:func:`~panoimager_ros.prior.relpose.relative_scales` ties two models of one pair). A pair whose
    panoramas have no learned features, or whose model fails :func:`judge`, gives none.
    """
    todo = [(i, j) for i, j in pairs if i in feats and j in feats]
    try:
        with lf.threads_per_worker(resolve_workers(cfg.workers)):
            out = list(ordered_map(lambda ij: learned_pair(feats[ij[0]], feats[ij[1]], ij[0], ij[1],
                                                           (sift_sizes[ij[0]], sift_sizes[ij[1]]), cfg)[0],
                                   todo, cfg.workers))
    except (BackendUnavailableError, RuntimeError) as exc:
        warnings.append(f"learned scale bridges failed: {str(exc).splitlines()[0]}")
        return []
    return [e for e in out if e is not None]


def add_learned_pairs(st: Any, images: list[np.ndarray], edges: list[rp.PairEdge], pairs: list[tuple[int, int]],
                      notes: dict[tuple[int, int], str], cfg: ClassicalConfig) -> None:
    """The learned pairs added to the SIFT ones and the registration redone (st: classical._State).

    Their records join ``st.records`` (report.json says which features found each pair), their
    rejections the drop reasons ``notes``, their features ``st.learned_features`` (and bearings
    ``st.learned_bearings``), which :func:`bridge_edges` reuses.
    """
    t0 = time.perf_counter()
    more, recs, st.learned_features, stats = learned_edges(images, [len(f) for f in st.features], pairs, cfg,
                                                           st.diag.warnings)
    st.learned_bearings = {k: f.bearings for k, f in st.learned_features.items()}
    st.times["learned"] = time.perf_counter() - t0
    if stats:
        st.diag.extra["learned"] = stats
    st.records += recs
    for r in recs:
        if r.rejected:
            notes[(r.i, r.j)] = (notes[(r.i, r.j)] + f"; {r.features}: " if (r.i, r.j) in notes else "") + r.rejected
    if more:
        st.reg = register(len(images), edges + more, cfg.loop_tolerance_deg, notes)
