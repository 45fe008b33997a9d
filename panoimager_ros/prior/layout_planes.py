"""The floor and the ceiling of a scan in place, swept as whole planes (the pose pass's warm start).

A scan the prior declares a pure rotation has no measured depth: its largest baseline is a few
per cent of the scene depth, so a per-pixel sweep (``prior/planesweep.py``) cannot tell one depth
from the next, and the fit starts from a median-depth shell. The floor and the ceiling are the
nearest surfaces of a room and the ones a shell gets most wrong (a panorama a few cm from the
others sees them doubled, BENCHMARKS §8.7). Each is one plane, normal to the scan's "up", so its
whole cap of directions can vote for one distance: thousands of pixels resolve a parallax that
is a pixel or two, where one pixel's window cannot.

:func:`sweep_layout_planes`, for each of the floor and the ceiling: every candidate distance
(log-spaced around ``reference_distance``, then refined around the best) gives a plane; each
panorama's cap directions (steeper than ``min_elevation_deg``) are intersected with it and looked
up in every other panorama; the score is the mean windowed ZNCC of those warps against the
panorama. A plane is accepted only when its score is high (``min_zncc``) and stands out from the
median candidate (``min_contrast``): without a baseline every candidate warps alike, and a sky or a
textureless ceiling scores low, so such a scan gets no plane, and a reason. ROS-free; numpy and cv2.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np

from panoimager_ros.core.errors import ConfigError, InputError
from panoimager_ros.geometry.erp import dir_to_pixel, erp_directions
from panoimager_ros.prior.planesweep import to_gray


class PlaneSide(enum.Enum):
    """Which cap a plane bounds: below (the floor) or above (the ceiling) the panoramas' centre."""

    FLOOR = "floor"
    CEILING = "ceiling"

    @property
    def sign(self) -> float:
        """+1 for the ceiling (along "up"), -1 for the floor."""
        return 1.0 if self is PlaneSide.CEILING else -1.0


@dataclass
class LayoutPlanesConfig:
    """``splat.pose_refine.pre_pass.layout_planes``: the floor / ceiling sweep of a warm-started fit."""

    enabled: bool = True  # sweep the floor and ceiling, and move the pass's map onto them (pure rotation only)
    min_elevation_deg: float = 50.0  # directions this far below / above the horizon belong to the floor / ceiling
    height: int = 256  # ERP height the panoramas are swept at (W = 2 H)
    num_planes: int = 24  # coarse candidates, log-spaced in [near, far] x the reference distance
    refine_planes: int = 9  # candidates between the best coarse one's neighbours
    near: float = 0.05  # nearest candidate, as a fraction of the reference distance
    far: float = 3.0  # farthest candidate, as a multiple of the reference distance
    zncc_window: int = 7  # ZNCC window (pixels, odd)
    min_zncc: float = 0.5  # the best plane's mean ZNCC must reach this ...
    min_contrast: float = 0.2  # ... and exceed the median candidate's by this (else: no parallax to measure)
    min_parallax_px: float = 0.5  # no sweep when the largest baseline, seen from half the reference distance
    #   (about a camera's height above the floor), spans fewer sweep pixels than this (an exact rotation)

    def __post_init__(self) -> None:  # validated on construction (and by config_tree.revalidate)
        self.validate()

    def validate(self) -> None:
        """Raise ConfigError naming the first bad field (full dotted key)."""
        key = "splat.pose_refine.pre_pass.layout_planes."
        validate_sweep(self, key, {"height": 3, "num_planes": 3, "refine_planes": 3, "zncc_window": 3},
                       ("min_elevation_deg", "min_zncc", "min_contrast"))
        if not 10.0 <= self.min_elevation_deg < 90.0:
            raise ConfigError(key + "min_elevation_deg", f"expected a number in [10, 90), got {self.min_elevation_deg}")


def validate_sweep(cfg: Any, key: str, ints: dict[str, int], numbers: Sequence[str]) -> None:
    """The checks a layout sweep's config shares (``key``: its dotted prefix): ``enabled`` a bool, each of
    ``ints`` an integer >= its minimum, ``zncc_window`` odd, ``numbers`` and ``near`` / ``far`` /
    ``min_parallax_px`` finite, ``min_parallax_px`` >= 0 and 0 < near < 1 < far. Raises ConfigError.
    """
    if not isinstance(cfg.enabled, bool):
        raise ConfigError(key + "enabled", f"expected true|false, got {cfg.enabled!r}")
    for name, low in ints.items():
        val = getattr(cfg, name)
        if isinstance(val, bool) or not isinstance(val, int) or val < low:
            raise ConfigError(key + name, f"expected an integer >= {low}, got {val!r}")
    if cfg.zncc_window % 2 == 0:
        raise ConfigError(key + "zncc_window", f"expected an odd number, got {cfg.zncc_window}")
    for name in (*numbers, "near", "far", "min_parallax_px"):
        val = getattr(cfg, name)
        if isinstance(val, bool) or not isinstance(val, (int, float)) or not math.isfinite(val):
            raise ConfigError(key + name, f"expected a finite number, got {val!r}")
    if cfg.min_parallax_px < 0:
        raise ConfigError(key + "min_parallax_px", f"expected a number >= 0, got {cfg.min_parallax_px}")
    if not 0.0 < cfg.near < 1.0 < cfg.far:
        raise ConfigError(key + "near", f"expected 0 < near < 1 < far, got near={cfg.near}, far={cfg.far}")


@dataclass
class LayoutPlane:
    """One swept plane: ``distance`` from the centre along -up (floor) or +up (ceiling), or None and why."""

    side: PlaneSide
    distance: float | None  # in the poses' units; None = not accepted
    score: float  # mean ZNCC of the best candidate
    contrast: float  # best score - median candidate score
    why: str | None = None  # why no plane was accepted

    def as_dict(self) -> dict[str, Any]:
        """The plane as report.json gives it (``splat.pose_pass.layout_planes``)."""
        return {"distance": None if self.distance is None else round(self.distance, 5),
                "score": round(self.score, 4), "contrast": round(self.contrast, 4), "why": self.why}


@dataclass(eq=False)  # holds arrays: == is identity
class LayoutPlanes:
    """The scan's up (3,), the panoramas' mean centre (3,) and its floor and ceiling."""

    up: np.ndarray
    centre: np.ndarray
    planes: list[LayoutPlane] = field(default_factory=list)

    def accepted(self) -> list[LayoutPlane]:
        """The planes with a distance (the ones a map may be moved onto)."""
        return [p for p in self.planes if p.distance is not None]

    def as_dict(self) -> dict[str, Any]:
        """Each side's plane as a dict, keyed ``floor`` / ``ceiling``."""
        return {p.side.value: p.as_dict() for p in self.planes}

    def depth_maps(self, world_from_cams: Sequence[np.ndarray], height: int,
                   min_elevation_deg: float) -> list[np.ndarray]:
        """Per panorama, (height, 2 height) ERP ray depth to the accepted planes in their caps (steeper than
        ``min_elevation_deg`` towards them), 0 elsewhere: the depth the sweep measured.
        """
        low = math.sin(math.radians(min_elevation_deg))
        out = []
        for pose in world_from_cams:
            p = np.asarray(pose, np.float64)
            dirs = erp_directions(height, 2 * height).astype(np.float64) @ p[:3, :3].T  # (h, 2h, 3) world
            el = dirs @ self.up
            depth = np.zeros(el.shape)
            for plane in self.accepted():
                assert plane.distance is not None
                cap = plane.side.sign * el > low
                h = float(self.up @ self.centre) + plane.side.sign * plane.distance - float(self.up @ p[:3, 3])
                t = h / np.where(cap, el, 1.0)
                depth = np.where(cap & (t > 0), t, depth)
            out.append(depth)
        return out


def scan_up(world_from_cams: Sequence[np.ndarray]) -> np.ndarray:
    """The unit mean of the panoramas' optical -y axes (the optical frame's y points down)."""
    m = np.mean([-np.asarray(p, np.float64)[:3, 1] for p in world_from_cams], axis=0)
    n = float(np.linalg.norm(m))
    if n < 1e-6:
        raise InputError("layout planes", "panoramas whose 'up' axes do not cancel out")
    return m / n


def sweep_layout_planes(images: Sequence[np.ndarray], world_from_cams: Sequence[np.ndarray],
                        reference_distance: float, cfg: LayoutPlanesConfig) -> LayoutPlanes:
    """The floor and the ceiling of uint8 ERP ``images[i]`` taken at ``world_from_cams[i]`` (4, 4).

    Swept over ``[near, far] x reference_distance`` (the poses' units); see the module docstring.
    """
    poses = sweep_poses("layout planes", images, world_from_cams, reference_distance)
    out = LayoutPlanes(scan_up(poses), np.mean([p[:3, 3] for p in poses], axis=0))
    short = no_parallax_reason(poses, reference_distance, cfg.height, cfg.min_parallax_px)
    if short is not None:
        out.planes = [LayoutPlane(side, None, 0.0, 0.0, short) for side in PlaneSide]
        return out
    grays = [to_gray(im, cfg.height) / np.float32(255.0) for im in images]  # (H, 2H) in [0, 1]
    coarse = reference_distance * np.exp(np.linspace(math.log(cfg.near), math.log(cfg.far), cfg.num_planes))
    out.planes = [_sweep_side(grays, poses, out.up, out.centre, side, coarse, cfg) for side in PlaneSide]
    return out


def sweep_poses(what: str, images: Sequence[np.ndarray], world_from_cams: Sequence[np.ndarray],
                reference_distance: float) -> list[np.ndarray]:
    """The poses as float64 (4, 4) after the checks a layout sweep's inputs share; InputError naming ``what``."""
    if len(images) != len(world_from_cams) or len(images) < 2:
        raise InputError(what, f"two or more panoramas with one pose each, got {len(images)} "
                               f"images and {len(world_from_cams)} poses")
    if not (math.isfinite(reference_distance) and reference_distance > 0):
        raise InputError(what, f"a reference distance > 0, got {reference_distance}")
    return [np.asarray(p, np.float64) for p in world_from_cams]


def no_parallax_reason(poses: Sequence[np.ndarray], reference_distance: float, height: int,
                       min_parallax_px: float) -> str | None:
    """Why a sweep at ERP ``height`` is skipped (the baselines move a plane by under ``min_parallax_px``), or None."""
    baseline = max(float(np.linalg.norm(a[:3, 3] - b[:3, 3])) for a in poses for b in poses)
    parallax_px = baseline / (0.5 * reference_distance) / (math.pi / height)
    if parallax_px >= min_parallax_px:
        return None
    return (f"largest baseline {baseline:.3g} spans {parallax_px:.2f} sweep pixels from half the reference "
            f"distance (< min_parallax_px {min_parallax_px:g}): no parallax to sweep")


def _sweep_side(grays: list[np.ndarray], poses: list[np.ndarray], up: np.ndarray, centre: np.ndarray,
                side: PlaneSide, coarse: np.ndarray, cfg: LayoutPlanesConfig) -> LayoutPlane:
    """The best plane of one side over the ``coarse`` distances, refined around the best; accepted or why not."""
    caps = [_cap(p, up, side, cfg) for p in poses]
    scores = np.array([_score(grays, poses, caps, up, centre, side, float(s), cfg) for s in coarse])
    pick = judge_sweep(coarse, scores, int(np.argmax(scores)),
                       lambda s: _score(grays, poses, caps, up, centre, side, s, cfg), cfg.refine_planes, cfg, "plane")
    return LayoutPlane(side, *pick)


def judge_sweep(coarse: np.ndarray, scores: np.ndarray, k: int, score_at: Callable[[float], float], refine: int,
                cfg: Any, what: str) -> tuple[float | None, float, float, str | None]:
    """(distance or None, best score, contrast, why not) of a sweep whose best coarse distance is ``coarse[k]``.

    ``scores``: every coarse candidate's score (any shape; its median is the contrast's base);
    ``score_at``: the score of a distance, evaluated at ``refine`` distances between ``coarse[k]``'s
    neighbours. Accepted when the best reaches ``cfg.min_zncc``, stands ``cfg.min_contrast`` above the
    median, and ``k`` is not at an end of the range.
    """
    fine = np.exp(np.linspace(math.log(coarse[max(k - 1, 0)]), math.log(coarse[min(k + 1, len(coarse) - 1)]),
                              refine))
    fine_scores = np.array([score_at(float(s)) for s in fine])
    best = float(fine_scores.max())
    contrast = best - float(np.median(scores))
    why: str | None = None
    if best < cfg.min_zncc:
        why = f"best mean ZNCC {best:.2f} < min_zncc {cfg.min_zncc:g} (no texture, or no surface)"
    elif contrast < cfg.min_contrast:
        why = f"best {what} stands {contrast:.2f} above the median candidate (< {cfg.min_contrast:g}): no parallax"
    elif k in (0, len(coarse) - 1):
        why = f"best {what} at the end of the swept range"
    return (float(fine[int(np.argmax(fine_scores))]) if why is None else None), best, contrast, why


@dataclass(eq=False)  # holds arrays: == is identity
class _Cap:
    rows: slice  # the ERP rows holding the cap (a crop keeps the sweep cheap)
    dirs: np.ndarray  # (h, W, 3) world directions of those rows
    mask: np.ndarray  # (h, W) bool: steeper than min_elevation_deg towards the side


def _cap(pose: np.ndarray, up: np.ndarray, side: PlaneSide, cfg: LayoutPlanesConfig) -> _Cap:
    dirs = erp_directions(cfg.height, 2 * cfg.height).astype(np.float64) @ pose[:3, :3].T  # (H, W, 3) world
    mask = side.sign * (dirs @ up) > math.sin(math.radians(cfg.min_elevation_deg))
    rows = np.flatnonzero(mask.any(axis=1))
    pad = cfg.zncc_window // 2
    sl = slice(0, 0) if rows.size == 0 else slice(max(int(rows[0]) - pad, 0), min(int(rows[-1]) + pad + 1, cfg.height))
    return _Cap(sl, dirs[sl], mask[sl])


def _score(grays: list[np.ndarray], poses: list[np.ndarray], caps: list[_Cap], up: np.ndarray,
           centre: np.ndarray, side: PlaneSide, distance: float, cfg: LayoutPlanesConfig) -> float:
    """Mean windowed ZNCC of every ordered pair's warp through the plane ``side`` at ``distance``."""
    offset = float(up @ centre) + side.sign * distance  # the plane: up . X = offset
    total, count = 0.0, 0
    for i, cap in enumerate(caps):
        if not cap.mask.any():
            continue
        c = poses[i][:3, 3]
        den = cap.dirs @ up
        t = (offset - float(up @ c)) / np.where(np.abs(den) > 1e-9, den, 1e-9)
        valid = cap.mask & (t > 0)
        pts = c + t[..., None] * cap.dirs  # (h, W, 3)
        ref = grays[i][cap.rows]
        for j, other in enumerate(poses):
            if j == i:
                continue
            local = (pts - other[:3, 3]) @ other[:3, :3]
            local /= np.maximum(np.linalg.norm(local, axis=-1, keepdims=True), 1e-12)
            u, v = dir_to_pixel(local, 2 * cfg.height, cfg.height)
            warped = cv2.remap(grays[j], u.astype(np.float32), v.astype(np.float32), cv2.INTER_LINEAR,
                               borderMode=cv2.BORDER_WRAP)
            z, ok = zncc_masked(ref, warped, valid, cfg.zncc_window)
            total += float(z[ok].sum())
            count += int(ok.sum())
    return total / count if count else -1.0


def zncc_masked(a: np.ndarray, b: np.ndarray, valid: np.ndarray, window: int) -> tuple[np.ndarray, np.ndarray]:
    """(ZNCC (h, w) of a and b over each ``window`` square of ``valid`` pixels, where it is defined (h, w) bool).

    Defined where at least 80 % of the window is valid and both images vary in it. Unlike
    :func:`panoimager_ros.prior.planesweep.zncc` (whole images), only the valid pixels enter a window:
    a cap's edge must not mix in directions that miss the plane.
    """
    m = valid.astype(np.float32)
    k = (window, window)

    def box(x: np.ndarray) -> np.ndarray:
        return np.asarray(cv2.boxFilter(x, -1, k, normalize=False, borderType=cv2.BORDER_CONSTANT))

    n = box(m) + 1e-6
    sa, sb = box(a * m), box(b * m)
    var_a = box(a * a * m) / n - (sa / n) ** 2
    var_b = box(b * b * m) / n - (sb / n) ** 2
    cov = box(a * b * m) / n - sa * sb / n ** 2
    z = cov / np.sqrt(np.maximum(var_a * var_b, 1e-12))
    ok = valid & (n > 0.8 * window * window) & (var_a > 1e-4) & (var_b > 1e-4)
    return z, ok
