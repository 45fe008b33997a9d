"""Which panoramas the classical prior registers: loop checks, components, robust rotation averaging.

Pair models come from :mod:`.relpose` (``cam_j_from_cam_i``). A pair model is only trusted when
it agrees with the others:

* **Triplet loops.** For panoramas ``i < j < k`` with all three pairs estimated, the loop
  ``R_ik^T R_jk R_ij`` must be the identity to ``loop_tol_deg``. Each pair counts the loops it
  closes and the loops it breaks; of the pairs that break more loops than they close, the one
  with the weakest evidence (highest ``log10_nfa`` of its unguided inliers; ties: fewer inliers)
  is dropped, and the count is repeated until no pair breaks more loops than it closes.
* **Components.** The registered set is the largest connected component of the remaining pairs
  (ties: more inliers), whichever panorama anchors it: its lowest index becomes the world frame.
* **Rotation averaging.** Robust (soft-L1) averaging over the component; of the pairs whose
  residual then exceeds ``loop_tol_deg``, the weakest (as above) is dropped and the components
  are recomputed.

Every panorama outside the registered component is dropped with a reason, never given a
placeholder pose: the prior outputs only poses it estimated.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.optimize import least_squares

from panoimager_ros.geometry.se3 import axis_angle_to_matrix, matrix_to_axis_angle
from panoimager_ros.prior.relpose import PairEdge


@dataclass(eq=False)  # holds arrays: == is identity
class Registration:
    """The registered component and why everything else is out."""

    registered: list[int]  # sorted panorama indices with an estimated pose; registered[0] is the world frame
    edges: list[PairEdge]  # the pair models kept, inside the component (original panorama indices)
    rotations: dict[int, np.ndarray] = field(default_factory=dict)  # panorama -> world_from_cam (3, 3) rotation
    dropped: dict[int, str] = field(default_factory=dict)  # panorama -> why it has no pose
    rejected: dict[tuple[int, int], str] = field(default_factory=dict)  # pair -> why its model was dropped
    loops: list[dict] = field(default_factory=list)  # every triplet checked: panoramas, error (deg), ok


def rotation_angle_deg(r: np.ndarray) -> float:
    """Angle (deg) of a rotation matrix (3, 3)."""
    return float(np.degrees(np.arccos(np.clip((np.trace(r) - 1.0) / 2.0, -1.0, 1.0))))


def _inliers(e: PairEdge) -> int:
    return int(e.pose.inliers.sum())


def loop_errors(edges: list[PairEdge]) -> list[tuple[tuple[int, int, int], float]]:
    """((i, j, k), loop error deg) of every triplet i < j < k whose three pairs are all estimated."""
    by_pair = {(e.i, e.j): e for e in edges}
    nodes = sorted({e.i for e in edges} | {e.j for e in edges})
    out = []
    for i, j, k in itertools.combinations(nodes, 3):
        if (i, j) in by_pair and (j, k) in by_pair and (i, k) in by_pair:
            loop = by_pair[(i, k)].pose.R.T @ by_pair[(j, k)].pose.R @ by_pair[(i, j)].pose.R
            out.append(((i, j, k), rotation_angle_deg(loop)))
    return out


def loop_filter(edges: list[PairEdge], tol_deg: float) -> tuple[list[PairEdge], dict, list[dict]]:
    """Drop the pair models that break more triplet loops than they close (see module doc)."""
    kept = list(edges)
    rejected: dict[tuple[int, int], str] = {}
    first = loop_errors(kept)
    loops = [{"panoramas": list(t), "error_deg": err, "ok": bool(err <= tol_deg)} for t, err in first]
    while True:
        score: dict[tuple[int, int], list[int]] = {(e.i, e.j): [0, 0] for e in kept}  # [closed, broken]
        for (i, j, k), err in loop_errors(kept):
            for p in ((i, j), (j, k), (i, k)):
                score[p][int(err > tol_deg)] += 1
        bad = [e for e in kept if score[(e.i, e.j)][1] > score[(e.i, e.j)][0]]
        if not bad:
            return kept, rejected, loops
        worst = max(bad, key=lambda e: (e.log10_nfa, -_inliers(e)))  # the weakest evidence goes first
        closed, broken = score[(worst.i, worst.j)]
        rejected[(worst.i, worst.j)] = (f"loop check: breaks {broken} rotation loop(s) by more than {tol_deg:g} deg "
                                        f"and closes {closed}")
        kept = [e for e in kept if e is not worst]


def components(n: int, edges: list[PairEdge]) -> list[list[int]]:
    """Connected components (sorted lists) of n panoramas under the pairs, largest first (ties: more inliers)."""
    parent = list(range(n))

    def find(a: int) -> int:
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for e in edges:
        parent[find(e.i)] = find(e.j)
    groups: dict[int, list[int]] = {}
    for a in range(n):
        groups.setdefault(find(a), []).append(a)
    weight = {r: sum(_inliers(e) for e in edges if find(e.i) == r) for r in groups}
    return [g for r, g in sorted(groups.items(), key=lambda kv: (-len(kv[1]), -weight[kv[0]], kv[1][0]))]


def average_rotations(nodes: list[int], edges: list[PairEdge]) -> dict[int, np.ndarray]:
    """Robust world_from_cam rotations of ``nodes`` (nodes[0] = identity) from pairs ``R = W_j^T W_i``."""
    pos = {a: k for k, a in enumerate(nodes)}
    init: list = [np.eye(3)] + [None] * (len(nodes) - 1)
    for e in sorted(edges, key=lambda e: -_inliers(e)) * len(nodes):  # max-inlier spanning tree
        a, b = pos[e.i], pos[e.j]
        if init[a] is not None and init[b] is None:
            init[b] = init[a] @ e.pose.R.T
        elif init[b] is not None and init[a] is None:
            init[a] = init[b] @ e.pose.R
    init = [np.eye(3) if r is None else r for r in init]
    if len(nodes) < 3 or len(edges) < len(nodes):
        return {a: init[pos[a]] for a in nodes}

    def unpack(x: np.ndarray) -> list[np.ndarray]:
        return [np.eye(3)] + [axis_angle_to_matrix(x[3 * k:3 * k + 3]) for k in range(len(nodes) - 1)]

    def res(x: np.ndarray) -> np.ndarray:
        w = unpack(x)
        return np.concatenate([np.sqrt(max(_inliers(e), 1)) * matrix_to_axis_angle(
            e.pose.R.T @ w[pos[e.j]].T @ w[pos[e.i]]) for e in edges])

    x0 = np.concatenate([matrix_to_axis_angle(r) for r in init[1:]])
    sol = least_squares(res, x0, loss="soft_l1", f_scale=np.radians(1.0))
    return dict(zip(nodes, unpack(sol.x)))


def global_rotations(n: int, edges: list[PairEdge]) -> list[np.ndarray]:
    """world_from_cam rotations (3, 3) of n panoramas from pairwise ``R = W_j^T W_i`` (W_0 = I).

    Robust averaging over a max-inlier spanning tree start (:func:`average_rotations`).
    """
    rots = average_rotations(list(range(n)), edges)
    return [rots[k] for k in range(n)]


def edge_residual_deg(e: PairEdge, rots: dict[int, np.ndarray]) -> float:
    """Angle (deg) between a pair model and the averaged rotations."""
    return rotation_angle_deg(e.pose.R.T @ rots[e.j].T @ rots[e.i])


def register(n: int, edges: list[PairEdge], tol_deg: float, pair_notes: dict[tuple[int, int], str]) -> Registration:
    """Loop-filter the pairs, keep the largest consistent component, average its rotations (module doc).

    ``pair_notes`` says why the pairs that never got a model failed (for the drop reasons).
    """
    kept, rejected, loops = loop_filter(edges, tol_deg)
    while True:
        comp = components(n, kept)[0]
        inside = [e for e in kept if e.i in comp and e.j in comp]
        rots = average_rotations(comp, inside)
        res = {(e.i, e.j): edge_residual_deg(e, rots) for e in inside}
        off = [e for e in inside if res[(e.i, e.j)] > tol_deg]
        if not off:
            break
        worst = max(off, key=lambda e: (e.log10_nfa, res[(e.i, e.j)]))  # the weakest evidence goes first
        rejected[(worst.i, worst.j)] = (f"rotation averaging: {res[(worst.i, worst.j)]:.1f} deg from the averaged "
                                        f"rotations (> {tol_deg:g} deg)")
        kept = [e for e in kept if e is not worst]
    reg = Registration(comp, inside, rots, {}, rejected, loops)
    for a in range(n):
        if a not in comp:
            reg.dropped[a] = _drop_reason(a, comp, kept, rejected, pair_notes)
    return reg


def _drop_reason(a: int, comp: list[int], kept: list[PairEdge], rejected: dict, notes: dict) -> str:
    mine = [e for e in kept if a in (e.i, e.j)]
    if mine:
        group = sorted({e.i for e in kept if a in (e.i, e.j)} | {e.j for e in kept if a in (e.i, e.j)})
        return (f"linked only to panoramas {group}, a group smaller than the registered panoramas {comp}; "
                "the two groups share no consistent pair")
    why = [f"({i}, {j}): {r}" for (i, j), r in {**notes, **rejected}.items() if a in (i, j)]
    return "no consistent pair with any other panorama" + (" - " + "; ".join(why) if why else "")


# ------------------------------------------------------------ diagnostics

def registration_report(st: Any) -> dict[str, Any]:  # st: classical._State (registration, pairs, features)
    """JSON-ready registration diagnostics: per panorama features, per pair what happened, loops."""
    reg = st.reg
    pans = []
    for k, (f, s) in enumerate(zip(st.features, st.feature_stats)):
        pans.append({"index": k, "features": len(f), "detected": s.detected, "response_cut": s.response_cut,
                     "pixel_angle_deg": s.pixel_angle_deg, "masked_frac": s.masked_frac,
                     "registered": k in reg.registered, "reason": reg.dropped.get(k)})
    return {"registered": list(reg.registered), "world_frame": reg.registered[0] if reg.registered else None,
            "dropped": {str(k): v for k, v in sorted(reg.dropped.items())}, "panoramas": pans,
            "pairs": [{**r.to_json(), "loops_closed": _closed(reg.loops, r.i, r.j)} for r in st.records],
            "loops": reg.loops}


def _closed(loops: list[dict], i: int, j: int) -> list[list[int]]:
    """The triplets through pair (i, j) whose rotation loop closed."""
    return [lp["panoramas"] for lp in loops if lp["ok"] and i in lp["panoramas"] and j in lp["panoramas"]]


def first_thing_to_try(report: dict) -> str:
    """The most likely fix, from why the pairs failed."""
    why = [p.get("rejected") or "" for p in report.get("pairs", []) if p.get("rejected")]
    few_feat = [p for p in report.get("panoramas", []) if p.get("features", 0) < 100]
    if few_feat:
        return ("check panoramas " + str([p["index"] for p in few_feat]) + " (few features: dark, blurred or masked?)")
    if sum(w.startswith(("ambiguous", "not reproduced")) for w in why) >= max(1, len(why) // 2):
        return ("the pair models are ambiguous (repetitive texture, or too little overlap for the features): "
                "panoramas taken closer together, or more of them between these")
    if sum("matches" in w and "inliers" not in w for w in why) >= max(1, len(why) // 2):
        return ("more features and a looser ratio test: --set prior.classical.feature_budget=8000 "
                "--set prior.classical.ratio_test=0.9, or panoramas taken closer together")
    if any("inliers" in w for w in why):
        return "a looser inlier threshold: --set prior.classical.inlier_threshold_px=2.5 (or min_inliers lower)"
    if any("loop" in w or "averaging" in w for w in why):
        return ("the pair models disagree: a moving object or a repeated pattern? try "
                "--set prior.classical.loop_tolerance_deg=5, or mask the capture rig (prior.mask.nadir_deg)")
    return "panoramas with more overlap (closer together), or more of them"


def failure_message(report: dict, n: int) -> str:
    """One line: how many registered, which pairs failed and why (first 6), the first thing to try."""
    failed = [p for p in report.get("pairs", []) if p.get("rejected")]
    parts = [f"({p['i']}, {p['j']}) {p['rejected']}" for p in failed[:6]]
    more = f" and {len(failed) - 6} more" if len(failed) > 6 else ""
    return (f"only {len(report.get('registered', []))} of {n} could be registered; failed pairs: "
            f"{'; '.join(parts) or 'none estimated'}{more}. First thing to try: {first_thing_to_try(report)}")
