"""Relative pose of two panoramas from matched unit bearings, and global pose averaging.

Convention for a pair ``(i, j)``: bearings ``f_i`` (panorama i optical frame),
``f_j`` (panorama j), and the relative pose ``cam_j_from_cam_i``:
``X_j = R @ X_i + t``. Under pure rotation ``f_j = R f_i`` and ``t`` is
unobservable; under translation ``f_j^T E f_i = 0`` with ``E = [t]_x R``.

Two models are fitted with RANSAC on angular errors: a rotation (Kabsch on
2-point minimal sets) and an essential matrix (8-point on bearings, valid for
any central camera, decomposed with a cheirality test on bearings). The
rotation model wins when it explains (nearly) as many matches, or when the
rotation-compensated parallax is too small: a translation is never invented.
"""

from __future__ import annotations

import enum
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from panoimager_ros.geometry.se3 import axis_angle_to_matrix, matrix_to_axis_angle
from panoimager_ros.prior.epipolar import epipolar_error, null_vectors, skew
from panoimager_ros.prior.scale_links import MIN_NEAR, nearby_log_ratios


class PairModel(enum.Enum):
    """Motion model of a pair of panoramas."""

    ROTATION = "rotation"  # pure rotation, translation unobservable (t = 0)
    ESSENTIAL = "essential"  # rotation + unit translation direction


@dataclass
class RansacParams:
    """Settings of the relative-pose RANSAC."""

    threshold_deg: float = 0.3  # angular inlier threshold on bearings (deg)
    iterations: int = 1000  # most RANSAC hypotheses per model (adaptive: fewer once the confidence is reached)
    min_parallax_deg: float = 1.0  # median rotation-compensated parallax below which motion is rotation
    rotation_inlier_ratio: float = 0.9  # rotation wins if its inliers >= ratio * essential inliers
    seed: int = 0  # RNG seed
    confidence: float = 0.999  # adaptive RANSAC stops once an all-inlier sample was drawn with this probability
    upright: bool = False  # also fit the upright (yaw + translation) model and select between the two
    upright_ratio: float = 0.95  # the upright model wins with >= this fraction of the general inliers
    general: bool = True  # fit the general (8-point) model; False with upright: the upright model alone


@dataclass(eq=False)  # holds arrays: == is identity
class PairPose:
    """Result of :func:`estimate_pair` for ``cam_j_from_cam_i``."""

    model: PairModel  # selected model
    R: np.ndarray  # (3, 3) rotation j_from_i
    t: np.ndarray  # (3,) unit translation j_from_i (zeros under ROTATION)
    inliers: np.ndarray  # (M,) bool over the matches, for the selected model
    residual_deg: float  # median angular residual of the inliers (deg)
    parallax_deg: float  # median rotation-compensated parallax of the essential inliers (deg)
    num_rotation_inliers: int  # inliers of the rotation model
    num_essential_inliers: int  # inliers of the essential model
    upright: bool = False  # the essential model is the upright one (yaw about the vertical + translation)


def angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle (deg) between unit vectors ``a``, ``b`` of shape (..., 3), stable near 0."""
    return np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), np.sum(a * b, axis=-1)))


def _svd_rotation(m: np.ndarray) -> np.ndarray:
    """Nearest rotation(s) to (..., 3, 3)."""
    u, _, vt = np.linalg.svd(m)
    d = np.sign(np.linalg.det(u @ vt))
    u = u.copy()
    u[..., :, 2] *= d[..., None]
    return u @ vt


def kabsch_rotation(src: np.ndarray, dst: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """Rotation R (3, 3) minimising ``sum w |dst - R src|^2`` for bearings (N, 3)."""
    w = np.ones(len(src)) if weights is None else np.asarray(weights, dtype=np.float64)
    return _svd_rotation(np.einsum("n,ni,nj->ij", w, dst, src))


def _needed_iterations(inlier_frac: float, sample: int, cap: int, confidence: float = 0.999) -> int:
    """Hypotheses needed to draw one all-inlier minimal set with ``confidence``."""
    good = inlier_frac ** sample
    if good <= 1e-12:
        return cap
    if good >= 1.0 - 1e-12:
        return 1
    return min(cap, int(np.ceil(np.log(1.0 - confidence) / np.log(1.0 - good))))


def ransac_rotation(f_i: np.ndarray, f_j: np.ndarray, p: RansacParams) -> tuple[np.ndarray, np.ndarray]:
    """Robust ``f_j ~= R f_i``: returns (R (3, 3), inliers (N,) bool). Needs N >= 2.

    Adaptive RANSAC over 2-point Kabsch hypotheses, capped at a twentieth of ``p.iterations``
    (2-point sets need far fewer draws than 8-point ones), then Kabsch refits on the inliers.
    """
    rng = np.random.default_rng(p.seed)
    n = len(f_i)
    cos_thr = np.cos(np.radians(p.threshold_deg))
    best_r, best_in = np.eye(3), np.zeros(n, bool)
    done, chunk = 0, 64
    while done < _needed_iterations(best_in.mean(), 2, max(chunk, p.iterations // 20), p.confidence):
        idx = rng.integers(0, n, (chunk, 2))
        hyp = _svd_rotation(np.einsum("bki,bkj->bij", f_j[idx], f_i[idx]))  # (B, 3, 3)
        inl = (np.matmul(hyp, f_i.T) * f_j.T).sum(1) > cos_thr  # (B, N): angle(R f_i, f_j) < thr
        k = int(np.argmax(inl.sum(1)))
        if inl[k].sum() > best_in.sum():
            best_r, best_in = hyp[k], inl[k]
        done += chunk
    for _ in range(3):  # least-squares refit on inliers, re-threshold
        if best_in.sum() < 2:
            break
        best_r = kabsch_rotation(f_i[best_in], f_j[best_in])
        best_in = angle_deg(f_i @ best_r.T, f_j) < p.threshold_deg
    return best_r, best_in


def eight_point(f_i: np.ndarray, f_j: np.ndarray) -> np.ndarray:
    """Linear E from (..., K >= 8, 3) bearings with ``f_j^T E f_i = 0``: (..., 3, 3).

    The null vector of the K x 9 design matrix is the eigenvector of its 9 x 9 normal matrix
    with the smallest eigenvalue (bearings are unit vectors, so no normalisation is needed).
    """
    a = np.einsum("...ka,...kb->...kab", f_j, f_i).reshape(*f_i.shape[:-2], f_i.shape[-2], 9)
    return null_vectors(np.swapaxes(a, -1, -2) @ a).reshape(*f_i.shape[:-2], 3, 3)


def triangulate_depths(f_i: np.ndarray, f_j: np.ndarray, R: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Midpoint ray depths (d_i, d_j), each (N,), with ``d_j f_j ~= R d_i f_i + t``."""
    a = f_i @ R.T
    c = np.sum(a * f_j, -1)
    at, bt = a @ t, f_j @ t
    den = np.maximum(1.0 - c * c, 1e-12)
    return (-at + c * bt) / den, (bt - c * at) / den


def decompose_essential(e: np.ndarray, f_i: np.ndarray, f_j: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """E -> (R, unit t) of the 4 candidates with most points in front of both cameras."""
    u, _, vt = np.linalg.svd(e)
    u = u * np.sign(np.linalg.det(u))
    vt = vt * np.sign(np.linalg.det(vt))
    w = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    best, best_count = (np.eye(3), u[:, 2]), -1
    for r in (u @ w @ vt, u @ w.T @ vt):
        for t in (u[:, 2], -u[:, 2]):
            d_i, d_j = triangulate_depths(f_i, f_j, r, t)
            count = int(np.sum((d_i > 0) & (d_j > 0)))
            if count > best_count:
                best, best_count = (r, t), count
    return best


def epipolar_inliers(e: np.ndarray, f_i: np.ndarray, f_j: np.ndarray, thr_rad: float) -> np.ndarray:
    """Fast RANSAC scoring: (B, N) bool, mean of the sines of the two epipolar angles < sin(thr).

    ``e`` (B, 3, 3), bearings (N, 3). The sine and the angle agree to 1e-4 relative below 1 deg.
    """
    n_j = np.matmul(e, f_i.T)  # (B, 3, N) epipolar plane normals in j
    n_i = np.matmul(np.swapaxes(e, -1, -2), f_j.T)  # (B, 3, N) in i
    s_j = np.abs((n_j * f_j.T).sum(1)) / np.maximum(np.sqrt((n_j * n_j).sum(1)), 1e-12)
    s_i = np.abs((n_i * f_i.T).sum(1)) / np.maximum(np.sqrt((n_i * n_i).sum(1)), 1e-12)
    return s_j + s_i < 2.0 * np.sin(thr_rad)


def ransac_essential(f_i: np.ndarray, f_j: np.ndarray, p: RansacParams, upright: bool = False,
                     init: tuple[np.ndarray, np.ndarray] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Robust E (3, 3) and inliers (N,) bool: adaptive LO-RANSAC (a least-squares refit on the
    inliers of every new best hypothesis). General 8-point model, or the upright 5-point one.

    ``init`` (E, inliers), e.g. the upright model when fitting the general one: its inliers are a
    lower bound on the general model's, so the adaptive stop counts from them.
    """
    from panoimager_ros.prior.upright import UPRIGHT_SAMPLE, upright_essential

    solver, sample = (upright_essential, UPRIGHT_SAMPLE) if upright else (eight_point, 8)
    rng = np.random.default_rng(p.seed + (2 if upright else 1))
    n = len(f_i)
    thr = np.radians(p.threshold_deg)
    best_e, best_in = (np.eye(3), np.zeros(n, bool)) if init is None else (init[0], init[1].copy())
    done, chunk = 0, 128
    while done < _needed_iterations(best_in.mean(), sample, p.iterations, p.confidence):
        idx = rng.integers(0, n, (chunk, sample))
        hyp = solver(f_i[idx], f_j[idx])  # (B, 3, 3)
        inl = epipolar_inliers(hyp, f_i, f_j, thr)
        k = int(np.argmax(inl.sum(1)))
        if inl[k].sum() > best_in.sum():
            best_e, best_in = hyp[k], inl[k]
            for _ in range(2):  # local optimisation: refit on the inliers while that gains inliers
                if best_in.sum() < sample:
                    break
                e_lo = solver(f_i[best_in], f_j[best_in])
                in_lo = epipolar_inliers(e_lo[None], f_i, f_j, thr)[0]
                if in_lo.sum() <= best_in.sum():
                    break
                best_e, best_in = e_lo, in_lo
        done += chunk
    return best_e, best_in


def refine_relpose(R: np.ndarray, t: np.ndarray, f_i: np.ndarray, f_j: np.ndarray,
                   threshold_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """Nonlinear (rotation vector, unit t) refinement of the epipolar angular error (robust loss)."""
    def res(x: np.ndarray) -> np.ndarray:
        e = skew(x[3:] / np.linalg.norm(x[3:])) @ axis_angle_to_matrix(x[:3])
        return np.concatenate([epipolar_error(e, f_i, f_j), [np.linalg.norm(x[3:]) - 1.0]])

    x0 = np.concatenate([matrix_to_axis_angle(R), t / np.linalg.norm(t)])
    sol = least_squares(res, x0, loss="soft_l1", f_scale=np.radians(threshold_deg), max_nfev=50)
    return axis_angle_to_matrix(sol.x[:3]), sol.x[3:] / np.linalg.norm(sol.x[3:])


def _rotation_pose(r: np.ndarray, inl: np.ndarray, f_i: np.ndarray, f_j: np.ndarray, n_e: int,
                   parallax: float) -> PairPose:
    res = float(np.median(angle_deg(f_i[inl] @ r.T, f_j[inl]))) if inl.any() else float("nan")
    return PairPose(PairModel.ROTATION, r, np.zeros(3), inl, res, parallax, int(inl.sum()), n_e)


def _hint_init(hint: PairPose | None, f_i: np.ndarray, f_j: np.ndarray,
               p: RansacParams) -> tuple[tuple[np.ndarray, np.ndarray] | None, bool, float]:
    """(E, inliers) of a previous model on these bearings, its upright flag and tilt (deg), or Nones."""
    if hint is None or hint.model is not PairModel.ESSENTIAL:
        return None, False, 0.0
    e = skew(hint.t) @ hint.R
    inl = epipolar_inliers(e[None], f_i, f_j, np.radians(p.threshold_deg))[0]
    tilt = float(angle_deg(hint.R @ np.array([0.0, 1.0, 0.0]), np.array([0.0, 1.0, 0.0])))
    return (e, inl), bool(hint.upright), tilt


def _tilt_deg(e: np.ndarray, f_i: np.ndarray, f_j: np.ndarray) -> float:
    """Angle (deg) by which the rotation of E tilts the vertical (optical y): 0 for level cameras."""
    if len(f_i) < 8:
        return 0.0
    r, _ = decompose_essential(e, f_i, f_j)
    return float(angle_deg(r @ np.array([0.0, 1.0, 0.0]), np.array([0.0, 1.0, 0.0])))


def estimate_pair(f_i: np.ndarray, f_j: np.ndarray, p: RansacParams, hint: PairPose | None = None) -> PairPose:
    """Fit both models on matched bearings (M, 3) and select one (see module doc).

    The parallax is measured against a Kabsch rotation fitted on all essential inliers: over a
    full sphere of bearings the translation flow (curl-free) barely biases a rotation fit, so the
    remaining angle is the translation-induced parallax, whichever model is true. The upright
    model wins when it keeps ``upright_ratio`` of the general inliers and the general model tilts
    the vertical by at most 2 thresholds (tilted cameras: the general one). ``hint``, a
    model of the same pair (e.g. before guided matching), starts RANSAC from its inliers; a
    general hint tilted by more than 2 thresholds skips the upright model (it cannot fit).
    """
    if len(f_i) < 8:
        r, inl = ransac_rotation(f_i, f_j, p) if len(f_i) >= 2 else (np.eye(3), np.zeros(len(f_i), bool))
        return _rotation_pose(r, inl, f_i, f_j, 0, 0.0)
    r_rot, in_rot = ransac_rotation(f_i, f_j, p)
    h_init, h_up, tilt = _hint_init(hint, f_i, f_j, p)
    upright, init = False, None
    if p.upright and (h_init is None or h_up or tilt <= 2.0 * p.threshold_deg):
        e_u, in_u = ransac_essential(f_i, f_j, p, upright=True, init=h_init if h_up else None)
        init = (e_u, in_u) if in_u.sum() >= 8 else None
    g_init: tuple[np.ndarray, np.ndarray] | None
    if h_init is not None and (init is None or h_init[1].sum() > init[1].sum()):
        g_init = h_init
    else:
        g_init = init
    if p.general or init is None:
        e, in_e = ransac_essential(f_i, f_j, p, init=g_init)
    else:
        e, in_e = e_u, in_u
    if init is not None and in_u.sum() >= p.upright_ratio * in_e.sum() and (
            e is e_u or _tilt_deg(e, f_i[in_e], f_j[in_e]) <= 2.0 * p.threshold_deg):
        e, in_e, upright = e_u, in_u, True
    n_r, n_e = int(in_rot.sum()), int(in_e.sum())
    if n_e < 8:
        return _rotation_pose(r_rot, in_rot, f_i, f_j, n_e, 0.0)
    r_k = kabsch_rotation(f_i[in_e], f_j[in_e])
    parallax = float(np.median(angle_deg(f_i[in_e] @ r_k.T, f_j[in_e])))
    if n_r >= p.rotation_inlier_ratio * n_e:
        return _rotation_pose(r_rot, in_rot, f_i, f_j, n_e, parallax)
    if parallax < p.min_parallax_deg:
        return _rotation_pose(r_k, in_e, f_i, f_j, n_e, parallax)
    return _essential_pose(e, in_e, f_i, f_j, p, upright, n_r, parallax)


def _essential_pose(e: np.ndarray, in_e: np.ndarray, f_i: np.ndarray, f_j: np.ndarray, p: RansacParams, upright: bool,
                    n_r: int, parallax: float) -> PairPose:
    """Decompose E, refine (R, t) on the inlier bearings, re-threshold with cheirality."""
    from panoimager_ros.prior.upright import refine_upright

    r_e, t_e = decompose_essential(e, f_i[in_e], f_j[in_e])
    refine = refine_upright if upright else refine_relpose
    for _ in range(2):  # refine, re-collect the inliers of the refined model, refine again
        r_e, t_e = refine(r_e, t_e, f_i[in_e], f_j[in_e], p.threshold_deg)
        err = epipolar_error(skew(t_e) @ r_e, f_i, f_j)
        d_i, d_j = triangulate_depths(f_i, f_j, r_e, t_e)
        new_in = (err < np.radians(p.threshold_deg)) & (d_i > 0) & (d_j > 0)
        if new_in.sum() < 8:
            break
        in_e = new_in
    err = epipolar_error(skew(t_e) @ r_e, f_i, f_j)
    res = float(np.degrees(np.median(err[in_e]))) if in_e.any() else float("nan")
    return PairPose(PairModel.ESSENTIAL, r_e, t_e, in_e, res, parallax, n_r, int(in_e.sum()), upright)


# ------------------------------------------------------------ global poses

@dataclass(eq=False)  # holds arrays: == is identity
class PairEdge:
    """One estimated pair of the pose graph."""

    i: int  # first panorama
    j: int  # second panorama
    pose: PairPose  # cam_j_from_cam_i
    matches: np.ndarray  # (M, 2) feature indices (in pano i, in pano j)
    log10_nfa: float = -np.inf  # evidence of the model before guided matching (lower = stronger; pairs.log10_nfa)


def _edge_weight(e: PairEdge) -> float:
    return float(np.sqrt(max(int(e.pose.inliers.sum()), 1)))


def edge_depths(e: PairEdge, f_i: np.ndarray, f_j: np.ndarray) -> tuple[dict[int, float], dict[int, float]]:
    """Unit-baseline ray depths of the inlier features: ({feature in i: d_i}, {feature in j: d_j})."""
    m = e.matches[e.pose.inliers]
    d_i, d_j = triangulate_depths(f_i[m[:, 0]], f_j[m[:, 1]], e.pose.R, e.pose.t)
    return dict(zip(m[:, 0].tolist(), d_i.tolist())), dict(zip(m[:, 1].tolist(), d_j.tolist()))


SAME_PAIR_WEIGHT = 100.0  # two models of one pair share their baseline exactly (sqrt(#features) weighs the others)


def relative_scales(edges: list[PairEdge], depths: list[tuple[dict, dict]], min_common: int = 5,
                    bearings: Sequence[np.ndarray] | None = None) -> np.ndarray:
    """Per-edge baseline scale (nan = unknown) so that shared features get equal depths.

    ``depths[k]`` is :func:`edge_depths` of ``edges[k]``. The first essential edge has scale 1;
    ``log s_a - log s_b = median(log d_b - log d_a)`` over features of a panorama both edges see.
    Two edges that share fewer than ``min_common`` features there (a learned edge beside SIFT ones)
    are related by features along nearly the same ray instead, given each panorama's ``bearings``
    (N_p, 3) (:func:`~panoimager_ros.prior.scale_links.nearby_log_ratios`, at least ``MIN_NEAR`` of them).
    Two essential edges of the same pair (a SIFT model and a learned one) measure one baseline: equal scales.
    """
    ess = [k for k, e in enumerate(edges) if e.pose.model is PairModel.ESSENTIAL]
    scales = np.full(len(edges), np.nan)
    if not ess:
        return scales
    rows, rhs = [], []

    def per_pano(k: int, p: int) -> dict[int, float]:
        return depths[k][0] if edges[k].i == p else depths[k][1]

    for ia, a in enumerate(ess):
        for b in ess[ia + 1:]:
            if {edges[a].i, edges[a].j} == {edges[b].i, edges[b].j}:
                rows.append((a, b, SAME_PAIR_WEIGHT))
                rhs.append(0.0)
                continue
            for p in {edges[a].i, edges[a].j} & {edges[b].i, edges[b].j}:
                da, db = per_pano(a, p), per_pano(b, p)
                common = [f for f in da if f in db and da[f] > 0 and db[f] > 0]
                if len(common) >= min_common:
                    rows.append((a, b, np.sqrt(len(common))))
                    rhs.append(float(np.median([np.log(db[f] / da[f]) for f in common])))
                elif bearings is not None and len(near := nearby_log_ratios(da, db, bearings[p])) >= MIN_NEAR:
                    rows.append((a, b, np.sqrt(len(near))))
                    rhs.append(float(np.median(near)))
    col = {k: c for c, k in enumerate(ess)}
    a_mat = np.zeros((len(rows) + 1, len(ess)))
    b_vec = np.zeros(len(rows) + 1)
    for r, ((a, b, w), y) in enumerate(zip(rows, rhs)):
        a_mat[r, col[a]], a_mat[r, col[b]], b_vec[r] = w, -w, w * y
    a_mat[-1, 0] = 1e3  # anchor: first essential edge has log-scale 0
    log_s = np.linalg.lstsq(a_mat, b_vec, rcond=None)[0]
    known = connected_to_first(len(ess), [(col[a], col[b]) for a, b, _ in rows])
    for c, k in enumerate(ess):
        scales[k] = np.exp(log_s[c]) if known[c] else np.nan
    return scales


def connected_to_first(n: int, links: list[tuple[int, int]]) -> np.ndarray:
    """Which of ``n`` nodes the undirected ``links`` connect to node 0, (n,) bool."""
    seen = np.zeros(n, bool)
    seen[0] = True
    for _ in range(n):
        for a, b in links:
            if seen[a] or seen[b]:
                seen[a] = seen[b] = True
    return seen


def loose_centres(n: int, edges: list[PairEdge], scales: np.ndarray) -> list[int]:
    """The panoramas whose centre :func:`global_centres` cannot fix: reached from panorama 0 by no chain of
    rotation or known-scale edges, and meeting fewer than two fixed panoramas by direction-only edges
    (unknown scale). One direction fixes a line, not a point: :func:`global_centres` places the centre on
    it at the median measured baseline from its partner, on the side the pair's translation points to.
    """
    fixed = {0}
    changed = True
    while changed:
        changed = False
        for k in range(n):
            if k in fixed:
                continue
            exact = [e for e, s in zip(edges, scales) if k in (e.i, e.j)
                     and (e.pose.model is PairModel.ROTATION or np.isfinite(s))]
            lines = [e for e, s in zip(edges, scales) if k in (e.i, e.j)
                     and e.pose.model is not PairModel.ROTATION and not np.isfinite(s)]
            if any(e.i + e.j - k in fixed for e in exact) or sum(e.i + e.j - k in fixed for e in lines) >= 2:
                fixed.add(k)
                changed = True
    return [k for k in range(n) if k not in fixed]


def global_centres(n: int, edges: list[PairEdge], rotations: list[np.ndarray], scales: np.ndarray) -> np.ndarray:
    """Camera centres (n, 3), c_0 = 0, from ``c_i - c_j = s W_j t`` (known scale), the direction
    alone (unknown scale) or ``c_i = c_j`` (rotation pairs). Not normalised. A :func:`loose_centres`
    panorama's direction-only edges also take the median known scale as their baseline: one line and no
    distance would otherwise leave the centre at the line's point nearest the origin, which may be its
    partner's own centre (a zero baseline).
    """
    rows, rhs = [], []
    loose = set(loose_centres(n, edges, scales))
    known = scales[np.isfinite(scales)]
    guess = float(np.median(known)) if len(known) else float("nan")
    for e, s in zip(edges, scales):
        if np.isfinite(guess) and not np.isfinite(s) and e.pose.model is not PairModel.ROTATION \
                and loose & {e.i, e.j}:
            s = guess
        sel = np.zeros((3, 3 * n))
        sel[:, 3 * e.i:3 * e.i + 3], sel[:, 3 * e.j:3 * e.j + 3] = np.eye(3), -np.eye(3)
        w = _edge_weight(e)
        if e.pose.model is PairModel.ROTATION:
            rows.append(w * sel)
            rhs.append(np.zeros(3))
        elif np.isfinite(s):
            rows.append(w * sel)
            rhs.append(w * s * rotations[e.j] @ e.pose.t)
        else:
            rows.append(w * skew(rotations[e.j] @ e.pose.t) @ sel)
            rhs.append(np.zeros(3))
    a_mat = np.concatenate(rows)[:, 3:]  # c_0 = 0 is fixed
    sol = np.linalg.lstsq(a_mat, np.concatenate(rhs), rcond=None)[0]
    return np.concatenate([np.zeros(3), sol]).reshape(n, 3)
